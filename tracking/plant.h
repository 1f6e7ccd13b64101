// The simulated catheter of `cathplan track` (calibration.md § cathplan track): the TRUE
// model stepped quasistatically, each equilibrium warm-started from the previous one.
//
// One small class so that the step can switch to the friction branch's sequence solver
// (stick/slip along the sequence, solver/sequence.h) in a few lines: Step() is the only
// place that solves. Until then the step is the frictionless equilibrium of eq. (3) from
// the previous one (the model's friction coefficients are read but not yet simulated:
// README § Closed-loop tracking, limitations).
#pragma once

#include <string>

#include "kkt/newton.h"
#include "solver/equilibrium.h"

namespace cathplan {

class QuasistaticPlant {
 public:
  explicit QuasistaticPlant(const Model& truth);

  /// The equilibrium at u0 from the rest shape (theta = 0). False with *why when it fails.
  bool Start(const VectorXd& u0, std::string* why);
  /// From the previous equilibrium to the one under the new currents u. False with *why
  /// when the re-solve fails (the state is then unchanged).
  bool Step(const VectorXd& u, std::string* why);

  const EquilibriumResult& state() const { return eq_; }
  const Model& model() const { return model_; }
  /// The true tip read in a chart (the nominal one: calibration.md).
  Eigen::Vector2d SurfaceCoordinates(const SurfaceChart& chart) const {
    return chart.Coordinates(eq_.tip);
  }

 private:
  bool Solve(const VectorXd& u, const VectorXd& start, const VectorXd& lambda, std::string* why);

  const Model& model_;
  EquilibriumOptions options_;
  NewtonWorkspace ws_;
  EquilibriumResult eq_;
};

}  // namespace cathplan
