// The simulated catheter of `cathplan track` (calibration.md § cathplan track): the TRUE
// model stepped quasistatically as a sequence (kkt/sequence.h): each equilibrium from the
// previous one, with every contact's stick/slip state carried from step to step (contact.md
// § Friction: stick while |f_t| <= mu_s f_n, slip with f_t = -mu_k f_n t). A frictionless
// model's steps are the frictionless equilibria of eq. (3), warm-started.
#pragma once

#include <string>

#include "kkt/sequence.h"
#include "solver/equilibrium.h"

namespace cathplan {

class QuasistaticPlant {
 public:
  explicit QuasistaticPlant(const Model& truth, const SequenceOptions& options = DefaultOptions());

  /// The equilibrium at u0 from the rest shape (theta = 0; frictionless: nothing has touched
  /// before). False with *why when it fails.
  bool Start(const VectorXd& u0, std::string* why);
  /// From the previous equilibrium to the one under the new currents u (stick or slip at
  /// every contact that touched). False with *why when the re-solve fails (the state is
  /// then unchanged).
  bool Step(const VectorXd& u, std::string* why);

  const EquilibriumResult& state() const { return eq_; }
  const Model& model() const { return sequence_.model(); }
  /// The tip's friction in words ("tip sticks (ratio 0.12)"), for messages.
  std::string DescribeTip() const { return DescribeFriction(sequence_.model(), eq_); }
  /// The true tip read in a chart (the nominal one: calibration.md).
  Eigen::Vector2d SurfaceCoordinates(const SurfaceChart& chart) const {
    return chart.Coordinates(eq_.tip);
  }
  /// The plant's equilibria check stability (a fold is a snap, not a solution).
  static SequenceOptions DefaultOptions();

 private:
  SequenceSolver sequence_;
  EquilibriumResult eq_;
};

}  // namespace cathplan
