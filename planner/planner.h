// Task-space motion planning on the surface: the actuation update of eq. (12) and the
// via-point planner of Algorithm 1 (paper § IV-C).
//
// Actuation update (eq. 12), with A = [e1 e2]^T J_k J_q the surface Jacobian (2 x 3m) and
// P = H_e^T H_e = I - J_k^+ J_k the projector onto the internal motions (the null space of
// J_k; H_e's rows are an orthonormal basis of it):
//
//   minimise    1/2 (|du|^2 + gamma |dv|^2),   dv = H_e J_q du
//   subject to  A du = dy
//
// i.e. minimise 1/2 du^T W du with W = I + gamma J_q^T P J_q, whose closed form is
// du = W^-1 A^T (A W^-1 A^T)^-1 dy. With current limits |u_i + du_i| <= u_max the bounded
// problem is solved by an active set over the same closed form.
#pragma once

#include <atomic>
#include <functional>
#include <string>
#include <vector>

#include "kkt/jacobians.h"
#include "kkt/newton.h"
#include "solver/equilibrium.h"

namespace cathplan {

struct PlanOptions {
  double step = 0.002;      // sigma (m)
  double alpha = 0.5;       // a via point is reached when |dy| <= alpha sigma
  double gamma = 1.0;       // internal-motion weight
  int max_steps = 5000;     // over the whole plan, approach included
  double max_current = 0.0; // A; 0: unbounded
  /// The contact force (N) the update keeps the tip pressing with: one more row of the
  /// constraint of eq. (12), dlambda/du du = target - lambda, so that the tip neither lifts
  /// off nor digs in as it slides. 0: eq. (12) exactly as printed.
  double contact_force = 0.002;
  /// Steps without progress towards a via point before it is declared out of reach.
  int stall_steps = 25;
  KktBackend backend = KktBackend::kAuto;

  bool IsValid(std::string* why) const;
};

struct PlanStep {
  VectorXd currents;            // u (A)
  VectorXd theta;
  Vec3 tip = Vec3::Zero();
  Eigen::Vector2d surface = Eigen::Vector2d::Zero();  // y (m)
  int via_index = -1;           // the via point being approached; -1: the approach phase
  bool in_contact = false;
  double contact_force = 0.002;   // N
  double internal_motion = 0.0; // |dv| of the update that led here (rad)
  /// Every contact point's state (model.contacts order): force, friction, sticking.
  std::vector<ContactState> contacts;
};

struct PlanProgress {
  int step = 0;
  int via_index = 0;
  int via_count = 0;
  Eigen::Vector2d surface = Eigen::Vector2d::Zero();
};

struct PlanResult {
  Status status = Status::kNotConverged;
  std::string message;
  std::vector<PlanStep> steps;  // steps[0] is the start
  int first_path_step = -1;     // the step that first reached via point 0
  double rms_error = 0.0;       // m, from first_path_step on, to the via polyline
  double max_error = 0.0;
  double solve_seconds = 0.0;
  double update_seconds = 0.0;    // total in the actuation update (Jacobians + eq. 12)
  double simulate_seconds = 0.0;  // total in the equilibrium re-solves
  int updates = 0;
  /// The model's friction and contact names: the steps' slip margins mu_s f_n - |f_t| are read with it.
  Friction friction;
  std::vector<std::string> contact_names;  // model.contacts' names

  bool is_success() const { return status == Status::kOk; }
};

/// Called after every step; return false to cancel the plan.
using PlanCallback = std::function<bool(const PlanProgress&)>;

/// The closed-form update of eq. (12) (and its bounded form). Returns false when the
/// surface motion dy cannot be produced (rank-deficient A, or the current limits): *why
/// says which. `task` is the task Jacobian (2 x 3m on the surface, 3 x 3m for the
/// approach), `dy` the desired motion.
bool ActuationUpdate(const MatrixXd& task, const Jacobians& J, const VectorXd& dy,
                     const VectorXd& u, const PlanOptions& options, VectorXd* du,
                     double* internal_motion, std::string* why);

/// Algorithm 1 from the equilibrium at start_currents: an approach phase brings the tip
/// onto the surface (when it is not there), then every via point is visited in order.
PlanResult PlanPath(const Model& model, const VectorXd& start_currents,
                    const std::vector<Eigen::Vector2d>& via_points, const PlanOptions& options,
                    const PlanCallback& callback = {});

/// Points in space projected onto the model's surface (along grad h) and read in its chart
/// (contact.md): a via-point file's 'x,y,z' form. False with *why naming the point that
/// cannot be projected, or when the model has no chart.
bool ProjectViaPoints(const Model& model, const std::vector<Vec3>& points,
                      std::vector<Eigen::Vector2d>* via, std::string* why);

/// Distance from y to the polyline through the via points (m).
double DistanceToPolyline(const std::vector<Eigen::Vector2d>& via, const Eigen::Vector2d& y);

/// The paper's trajectories in surface coordinates (closed: the last point is the first).
/// `size` is the circle's radius, the rectangle's and rhomboid's half-width (their
/// half-height is 0.7 size); `spacing` the largest distance between via points.
std::vector<Eigen::Vector2d> Trajectory(const std::string& kind, const Eigen::Vector2d& center,
                                        double size, double spacing);

/// The bundled catheter's workspace centre and a size that fits it (m).
inline Eigen::Vector2d DefaultTrajectoryCenter() { return {-0.025, 0.018}; }
inline constexpr double kDefaultTrajectorySize = 0.008;

}  // namespace cathplan
