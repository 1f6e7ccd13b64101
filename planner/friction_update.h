// The planner on a frictional surface (contact.md § Friction, issue 11 item 4): the
// first-order model of one step of the stick/slip sequence at the tip, from which the
// actuation update takes its task rows in place of eq. (12)'s A du = dy.
//
// A planner step is one step of the sequence solver (kkt/sequence.h) from the state of the
// last equilibrium eq: every contact that touches there is held at its point x_prev, and
// the step sticks or slips. At du = 0 the step sticks (|f_t| <= mu_k f_n <= mu_s f_n), so
// the first-order map is the stuck one: the tip does not move and its tangential force
// (tangent coordinates T at x_prev) moves by S du, S = dz/du of the stuck contact
// (kkt/friction_jacobian.h). A stuck tip cannot be driven by S alone: the update has to
// load the contact to the cone and past it, and the slip that follows is what moves the
// tip. With the friction force held as a dead load F, the tip moves by
// d = Q_u du + K^-1 (F - F0) (Q_u the dead-load Jacobian, K the tip's tangential stiffness
// against the pin); the pin's reaction is S = -K Q_u, so that
//
//   d = K^-1 (F - F_stick(du)),   F_stick(du) = F0 + S du,
//
// the slip that relaxes the pinned reaction F_stick to the sliding force F. A slip step
// that moves the tip by d = s t (t the unit direction of the path, tangent coordinates)
// ends at F = -mu_k f_n t, so its update satisfies the two rows
//
//   S du = -mu_k f_n t - s K t - F0,
//
// and it slips when |F_stick| > mu_s f_n: s >= s_min, the break-away length at which
// |mu_k f_n t + s K t| = (1 + kConeMargin) mu_s f_n. With mu_s > mu_k a quasistatic slip
// is a jump of at least s_min ~ (mu_s - mu_k) f_n / k_t (a stick-slip cycle each step):
// shorter motions cannot be asked for. The other rows of the update (the force policy, the
// current limits, the metric W) are those of the frictionless planner, with the dead-load
// Jacobians.
//
// When the slip step does not follow its prediction (a corner turns the force around, the
// first-order model misses the cone), the planner loads instead: S du = F_load - F0 with
// F_load a fraction of the cone along the pinned reaction that slides the tip along t. The
// tip stays where it is, the force turns and grows, and the next step slips from there.
#pragma once

#include <cmath>
#include <string>

#include "kkt/friction_jacobian.h"
#include "kkt/jacobians.h"

namespace cathplan {

/// The pinned reaction is pushed this share of the cone past it (mu_s f_n (1 + margin)) in
/// a slip step, so that the re-solved stick test fails with the first-order error.
inline constexpr double kConeMargin = 0.05;
/// The attempts of an update before the planner loads instead of slipping.
inline constexpr int kLoadAfter = 3;

/// What one attempt of a frictional update asks for.
struct FrictionRows {
  MatrixXd task;                                       // 2 x M (the rows S, unit-free)
  Eigen::Vector2d rhs = Eigen::Vector2d::Zero();       // their right side (N)
  Eigen::Vector2d motion = Eigen::Vector2d::Zero();    // the predicted chart motion (m)
  bool slip = false;                                   // a slip step (else loading)
  double breakaway = 0.0;                              // s_min (m, tangent plane)
  /// No slip exists along the direction: pushing the tip that way presses it into the
  /// surface faster than it loads the cone (the contact wedges). task is empty.
  bool wedged = false;
};

class FrictionUpdate {
 public:
  /// Whether the next step from eq is frictional at the tip: friction on, and the tip
  /// touches (it has history, the next step holds it).
  static bool Applies(const Model& model, const EquilibriumResult& eq);

  /// The stuck Jacobians of the next step at eq (u) and the dead-load Jacobians, which go to
  /// *J (the metric of eq. (12), the force policy's dlambda/du, the re-solve's guess).
  /// False with *why when either system is singular or the tip's tangential stiffness is
  /// not positive (the currents cannot move the pinned force).
  bool Prepare(const Model& model, const VectorXd& u, const EquilibriumResult& eq, Jacobians* J,
               std::string* why);

  /// The rows of attempt `attempt` (0: the slip step along dy; 1, 2, ...: loading to a
  /// shrinking share of the cone) for the chart motion dy (m).
  FrictionRows Rows(const Eigen::Vector2d& dy, int attempt) const;

  /// A re-solved step from the prepared eq is accepted by the friction model: it stuck (the
  /// contact was loaded; the tip stays, the force moved), or it slid within half its
  /// predicted motion of the prediction.
  bool Follows(const EquilibriumResult& eq, const EquilibriumResult& next, const FrictionRows& rows) const;

  /// The break-away length along the chart direction dy (m): the shortest slip there.
  double Breakaway(const Eigen::Vector2d& dy) const;

  const Eigen::Matrix2d& stiffness() const { return K_; }      // K (N/m), tangent coordinates
  const MatrixXd& stuck_force_du() const { return S_; }        // S = dz/du (2 x M, N/A)
  const MatrixXd& dead_load_du() const { return Q_; }          // Q_u (2 x M, m/A)
  const Tangent& tangents() const { return T_; }               // T at the tip's x_prev
  /// The fit's relative residual |S + K Q_u| / |S| (the two systems' consistency).
  double fit_residual() const { return fit_residual_; }

 private:
  // The tangent-coordinate direction and length of a chart motion dy.
  void Direction(const Eigen::Vector2d& dy, Eigen::Vector2d* t, double* length) const;
  double SlipLength(const Eigen::Vector2d& t) const;
  // The normal force of a slip along t whose dead-load prediction changes f_n by dfn.
  double SlideForce(const Eigen::Vector2d& t, double dfn) const;

  Tangent T_ = Tangent::Zero();
  Eigen::Matrix2d B_ = Eigen::Matrix2d::Identity();  // chart motion = B (tangent motion)
  Eigen::Matrix2d K_ = Eigen::Matrix2d::Zero();
  MatrixXd S_, Q_;
  VectorXd g_s_, g_d_;                        // dlambda/du of the tip, stuck and dead load
  Eigen::Vector2d n_F_ = Eigen::Vector2d::Zero();  // dlambda/dF (tangent coordinates)
  Eigen::Vector2d F0_ = Eigen::Vector2d::Zero();
  double fn_ = 0.0, mu_s_ = 0.0, mu_k_ = 0.0, fit_residual_ = 0.0;
};

}  // namespace cathplan
