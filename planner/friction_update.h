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
#include "kkt/sequence.h"

namespace cathplan {

/// The pinned reaction is pushed this share of the cone past it (mu_s f_n (1 + margin)) in
/// a slip step, so that the re-solved stick test fails with the first-order error.
inline constexpr double kConeMargin = 0.05;
/// The attempts of an update before the planner loads instead of slipping.
inline constexpr int kLoadAfter = 3;
/// A step reshapes the catheter first (the tip held) where the shortest slip along the path
/// is longer than this many planner steps sigma (or none exists), and reshapes until it is
/// shorter ...
inline constexpr double kReshapeLength = 1.0;
/// ... or where the wedge index along it is above kWedgeMax (the slip's first-order model
/// is off by 1 / (1 - w)); it lowers the index to kWedgeTarget ...
inline constexpr double kWedgeMax = 0.75;
inline constexpr double kWedgeTarget = 0.5;
/// ... by no more than this change of the wedge index per step (its first-order reach).
inline constexpr double kReshapeRate = 0.15;
/// Where it cannot shorten the slip in this many steps running, a long slip is taken (a
/// wedged contact keeps reshaping until the planner's stall count ends it).
inline constexpr int kReshapeRun = 4;
/// A reshaping step holds the pinned reaction within this share of the cone, and the stuck
/// normal force (lowered to no less than this share of f_n where the slip is long).
inline constexpr double kReshapeShare = 0.5;
inline constexpr double kReshapeForce = 0.5;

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
  /// A reshaping step (ReshapeRows): the tip held, the wedge index along the path lowered.
  bool reshape = false;
  VectorXd reshape_rhs;                                // the right side of its 3 task rows
  /// Bounds on the dead-load dlambda/du du that keep the stuck normal force within
  /// its target (N): equal bounds, an equality row.
  double dlambda_min = 0.0, dlambda_max = 0.0;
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

  /// The wedge index along the chart direction dy: w = (1 + kConeMargin) mu_s (-n_F . K t) /
  /// |K t|, the rate at which loading the pin towards a slip along t raises the cone's
  /// radius, per unit of the tangential load it adds. w >= 1: no slip along t exists (the
  /// contact wedges), whatever the currents; it depends on the catheter's shape only.
  double WedgeIndex(const Eigen::Vector2d& dy) const;

  /// Whether the step along dy should reshape the catheter first (the tip held): the
  /// contact wedges, the shortest slip is longer than kReshapeLength sigma, or the wedge
  /// index is above kWedgeMax (a slip there is too sensitive to its first-order model).
  bool ReshapeWanted(const FrictionRows& rows, const Eigen::Vector2d& dy, double sigma) const;

  /// dw/du of WedgeIndex(dy) with every touching contact held, by forward differences of
  /// re-solved stuck steps from eq (the tip stays; the shape, so K and n_F, changes): the
  /// reshaping step's row. False with *why when a perturbed step does not stick.
  bool WedgeGradient(const Model& model, SequenceSolver* sequence, const VectorXd& u,
                     const EquilibriumResult& eq, const Eigen::Vector2d& dy, VectorXd* grad,
                     std::string* why) const;

  /// The rows of a reshaping step (attempt k halves it k times) along dy: the tip stuck
  /// (its pinned reaction brought within kReshapeShare of the cone at the lowest normal
  /// force allowed, S du = F_safe - F0), the wedge index lowered towards kWedgeTarget by at
  /// most kReshapeRate (grad du = dw), and the stuck normal force lowered where the
  /// break-away would still be longer than kReshapeLength sigma (s_min ~ f_n / (1 - w); to
  /// kReshapeForce f_n at most), else held (first order). The currents
  /// have more dimensions than the tip's tangential motion: this is the update's spare
  /// freedom, spent on the shape where the path is jammed.
  FrictionRows ReshapeRows(const Eigen::Vector2d& dy, const VectorXd& grad, double sigma, int attempt) const;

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
