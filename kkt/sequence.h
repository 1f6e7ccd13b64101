// The sequence solver: quasistatic Coulomb stick-slip at every contact (contact.md §
// Friction). The one place that knows history: it carries each contact's state from step
// to step of a plan, a replay or a tracking run.
//
// At each step, for every contact point k that was in contact at the previous step at
// x_prev_k (and whose link can move), with the tangent basis T_k of the surface there:
//
//   stick test  the equilibrium with q_k held at x_prev_k: T_k^T (q_k - x_prev_k) = 0 on the
//               surface, its tangential reaction f_t = T_k z_k; it sticks when
//               |f_t| <= mu_s f_n (f_n = lambda_k).
//   slip step   otherwise, the minimiser of the incremental potential
//                 U(theta) + sum_k mu_k f_n,k |T_k^T (q_k - x_prev_k)|_eps
//               (|d|_eps = sqrt(|d|^2 + eps^2), eps = 1e-12 of the catheter's length: the
//               smoothing only keeps the derivative finite) subject to h_k <= 0, whose
//               stationarity says f_t = -mu_k f_n t, t the unit direction of the slip over
//               the step (maximum dissipation).
//
// How both are solved (one formulation, two backends): the friction forces F_k = T_k z_k
// are point forces at the contact points, and for fixed F the equilibrium is today's
// minimisation of U - sum_k F_k^T q_k subject to h <= 0, by Newton (kkt/newton.h) or Ipopt.
// An outer Newton iteration on z (2 unknowns a contact) drives the stick residual
// T^T (q - x_prev) or the slip residual z + mu_k f_n s_eps(d) to zero, with their exact
// derivatives from the KKT system at the inner solution (the compliance dq/dF and
// df_n/dF). The normal force f_n and the direction of slip are lagged by one outer
// iteration and iterated to agreement: at convergence the point is the minimiser above,
// with the normal force it itself produces. Contacts that lift off drop out; contacts that
// touch for the first time are frictionless for that step (they have no history).
//
// Frictionless (mu_s = 0), or with no contact in the previous state, a step is exactly the
// solve of today (the planner's warm starts), so results are identical bit for bit.
// A sequence's first state comes from Start() (frictionless: one equilibrium from nothing
// has no history) or from set_state() (an earlier answer, `--previous`).
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "kkt/jacobians.h"
#include "kkt/newton.h"
#include "solver/equilibrium.h"

namespace cathplan {

/// The inner backend of every solve of a sequence.
enum class SequenceBackend {
  kNewton,  // Newton, then Newton from the previous point, then Ipopt (the planner's order)
  kIpopt,   // Ipopt only (warm-started)
};

struct SequenceOptions {
  EquilibriumOptions equilibrium;  // of every inner solve
  SequenceBackend backend = SequenceBackend::kNewton;
  KktBackend kkt = KktBackend::kAuto;
  /// Outer (friction) iterations of one stick test or slip step.
  int max_friction_iterations = 40;
  /// Stop when the stick residual |T^T (q - x_prev)| <= this times the length (m/m), and
  /// the slip residual <= this relative to mu_k f_n.
  double friction_tolerance = 1e-12;
};

/// One contact point's history: what the next step needs.
struct ContactHistory {
  bool in_contact = false;
  Vec3 point = Vec3::Zero();       // x_prev (m): where it touched
  double force = 0.0;              // f_n (N)
  Vec3 tangential = Vec3::Zero();  // f_t (N)
  bool sticking = false;
};

/// The state a sequence carries between steps.
struct SequenceState {
  VectorXd theta;                        // the last equilibrium (3n); empty: none yet
  VectorXd lambda;                       // its contact forces, one per contact point
  std::vector<ContactHistory> contacts;  // one per model.contacts
  bool empty() const { return theta.size() == 0; }
};

/// A first-order guess of the next equilibrium (the planner's prediction).
struct StepGuess {
  VectorXd theta;
  VectorXd lambda;
};

/// What the last step cost.
struct StepStats {
  bool frictional = false;      // some contact had history and mu_s > 0
  int stick_contacts = 0;
  int slip_contacts = 0;
  int friction_iterations = 0;  // outer iterations, stick test and slip step together
  int inner_iterations = 0;     // Newton / Ipopt iterations summed
  int inner_solves = 0;
  int newton_iterations = 0;    // of the inner Newton solves alone
  int mode_rounds = 0;          // stick test -> slip step rounds
  int pinned_iterations = 0;    // Newton iterations of the pinned stick test (0: not used)
  double seconds = 0.0;
};

class SequenceSolver {
 public:
  explicit SequenceSolver(const Model& model, const SequenceOptions& options = {});
  ~SequenceSolver();
  SequenceSolver(const SequenceSolver&) = delete;
  SequenceSolver& operator=(const SequenceSolver&) = delete;

  /// The frictionless equilibrium at u from `start` (empty: the straight catheter), which
  /// becomes the state. Friction does not act: nothing has touched before.
  EquilibriumResult Start(const VectorXd& u, const VectorXd& start = {});
  /// The next equilibrium of the sequence at currents u, from the state (Start() or
  /// set_state() first; an empty state is Start()). On success the state advances; on
  /// failure it stays. Results carry every contact's force, tangential force and
  /// sticking.
  EquilibriumResult Step(const VectorXd& u, const StepGuess* guess = nullptr);

  /// The Jacobians (kkt/jacobians.h) at eq for currents u. Where eq is the last result of
  /// a frictionless Step() from a guess and u its currents, the factorisation that proved
  /// its stability is reused (one KKT factorisation a planner step instead of two); else
  /// they are computed afresh. The same numbers either way.
  bool ComputeJacobians(const VectorXd& u, const EquilibriumResult& eq, Jacobians* out,
                        std::string* why);

  const SequenceState& state() const { return state_; }
  void set_state(const SequenceState& state) { state_ = state; }
  /// The state after an earlier result (an `Equilibrium` read back, `--previous`).
  static SequenceState StateFromResult(const EquilibriumResult& result);

  const StepStats& last_stats() const { return stats_; }
  const Model& model() const { return model_; }
  const SequenceOptions& options() const { return options_; }

 private:
  struct Impl;
  const Model& model_;
  SequenceOptions options_;
  SequenceState state_;
  StepStats stats_;
  std::unique_ptr<Impl> impl_;
};

/// A tangent basis of the surface (3 x 2, orthonormal columns).
using Tangent = Eigen::Matrix<double, 3, 2>;
/// An orthonormal tangent basis [t1 t2] of the surface at x (t1 x t2 = the free normal):
/// t1 from the chart's first axis when there is one, else the coordinate axis most nearly
/// tangent. A sliding point's displacement delta is measured in the basis at x_prev.
Tangent SurfaceTangentBasis(const Model& model, const Vec3& x);
/// The basis T_prev (at x_prev) carried to the tangent plane at x by the least rotation
/// taking one normal to the other: the friction force z (in T_prev's coordinates) acts
/// along TransportTangents(T_prev, x) z.
Tangent TransportTangents(const Model& model, const Tangent& T_prev, const Vec3& x);

/// The sticking/sliding of a result in words, for messages: "tip sticks (ratio 0.12)".
std::string DescribeFriction(const Model& model, const EquilibriumResult& result);

}  // namespace cathplan
