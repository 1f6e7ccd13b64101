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
#include <limits>
#include <string>
#include <vector>

#include <Eigen/Cholesky>

#include "kkt/jacobians.h"
#include "kkt/newton.h"
#include "solver/equilibrium.h"

namespace cathplan {

/// What the update does with the contact force lambda (N) while the tip slides. Each
/// policy is rows on dlambda = dlambda/du du in the bounded update (SolveUpdate), beside
/// the current limits. Two scales of the catheter's own set the numbers, so that no policy
/// needs tuning to a catheter:
///  - k_n = 1 / (n^T J_k K^-1 J_k^T n) (N/m), the force that pressing the tip into the
///    surface costs the joints' stiffness K: a force outside its bounds is brought back by
///    at most force_rate k_n |dy| a step, so that the correction changes the shape less
///    than the step moves the tip (it does not bend the path); the floor is k_n sigma / 2;
///  - the error of the force's first-order prediction, measured at every re-solve: the
///    bounds keep twice its recent largest as a margin, so that the re-solved force, not
///    only the predicted one, stays within them.
enum class ForcePolicy {
  /// The default: eq. (12) as printed while the force stays within a factor force_slack of
  /// where the path found it and above the floor force_floor + max(k_n sigma / 2, the
  /// margin); those bounds as inequalities where eq. (12) would leave them. Unbounded, eq.
  /// (12) lets the force drift as the tip slides, up until the catheter folds or down until
  /// the tip lifts off (README § Contact force); nothing pulls it towards any number.
  kFloor,
  /// force_min <= lambda <= force_max (tissue safety): eq. (12) within, the two
  /// inequalities (with the margin) where it would leave; a force outside the band is
  /// brought into it at the rate. Once inside, no step leaves it (a step that would is
  /// retried shorter).
  kBand,
  /// lambda towards force_target at the rate: an equality row.
  kTarget,
  /// Eq. (12) exactly as printed: the force goes where the update takes it.
  kNone,
};

const char* ForcePolicyName(ForcePolicy policy);
/// "floor", "band", "target", "none" -> policy; false if unknown.
bool ParseForcePolicy(const std::string& name, ForcePolicy* policy);

struct PlanOptions {
  double step = 0.002;      // sigma (m)
  double alpha = 0.5;       // a via point is reached when |dy| <= alpha sigma
  double gamma = 1.0;       // internal-motion weight (0: the minimum-norm du)
  int max_steps = 5000;     // over the whole plan, approach included
  double max_current = 0.0; // A; 0: unbounded

  ForcePolicy force_policy = ForcePolicy::kFloor;
  double force_floor = 0.0;   // N, kFloor: the user's floor, beside the catheter's
  double force_min = 0.0;     // N, kBand
  double force_max = 0.0;     // N, kBand
  double force_target = 0.0;  // N, kTarget
  /// The largest correction of the force in a step of length |dy| (back into its bounds,
  /// towards the target), in units of k_n |dy|.
  double force_rate = 0.25;
  /// kFloor: eq. (12) runs free while the force stays within this factor of where the path
  /// found it (above the floor); those bounds hold it where not.
  double force_slack = 2.0;
  /// Long paths (laps): where the tip comes back within sigma of where it was at least 4
  /// sigma of path before, each step takes back this share, per catheter length of path,
  /// of the currents' difference from that first visit's, within the null space of the
  /// task (at first order the tip does not move), so that the laps of a closed path do not
  /// drift the currents and the force into a fold. 0: none.
  double relaxation = 1.0;

  /// Steps without progress towards a via point before it is declared out of reach.
  int stall_steps = 25;
  KktBackend backend = KktBackend::kAuto;

  bool IsValid(std::string* why) const;
  /// One line naming the force policy and its numbers ("floor: lambda >= max(0 N, ...)").
  std::string ForcePolicySummary() const;
};

struct PlanStep {
  VectorXd currents;            // u (A)
  VectorXd theta;
  Vec3 tip = Vec3::Zero();
  Eigen::Vector2d surface = Eigen::Vector2d::Zero();  // y (m)
  /// The surface point the step aimed at (y before the step + the dy it asked for); the
  /// start: its own y; approach steps: the chart coordinates of the point aimed at.
  Eigen::Vector2d desired = Eigen::Vector2d::Zero();
  int via_index = -1;           // the via point being approached; -1: the approach phase
  bool in_contact = false;
  double contact_force = 0.0;   // the tip's lambda (N)
  /// Every contact point's lambda (N), model.contacts' order (tip first); empty without a
  /// surface.
  VectorXd contact_forces;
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
  std::string force_policy;     // PlanOptions::ForcePolicySummary() of the run
  double solve_seconds = 0.0;
  double update_seconds = 0.0;    // total in the actuation update (Jacobians + eq. 12)
  double simulate_seconds = 0.0;  // total in the equilibrium re-solves, the start's included
  double start_seconds = 0.0;     // the start equilibrium's (from the rest shape)
  int updates = 0;
  int simulates = 0;
  int newton_iterations = 0;      // over every re-solve
  int force_rows_dropped = 0;     // updates whose force rows could not be met (eq. 12 ran)
  /// The model's friction and contact names: the steps' slip margins mu_s f_n - |f_t| are read with it.
  Friction friction;
  std::vector<std::string> contact_names;  // model.contacts' names

  bool is_success() const { return status == Status::kOk; }
};

/// Called after every step; return false to cancel the plan.
using PlanCallback = std::function<bool(const PlanProgress&)>;

/// Rows the planner adds to eq. (12) in one update.
struct UpdateTerms {
  /// Bounds on dlambda = dlambda/du du (N); equal bounds make an equality row. Infinite:
  /// no row.
  double dlambda_min = -std::numeric_limits<double>::infinity();
  double dlambda_max = std::numeric_limits<double>::infinity();
};

/// Buffers of the update, sized on first use, so that a planner's loop allocates nothing.
/// PrepareUpdate() fills the first block from one set of Jacobians.
struct UpdateWorkspace {
  MatrixXd gram;              // J_q^T P J_q (eq. 12: |dv|^2 = du^T gram du)
  MatrixXd tip_solve;         // (J_k J_k^T)^+ J_k J_q
  MatrixXd W;                 // I + gamma gram
  Eigen::LLT<MatrixXd> W_llt;
  // The equality-constrained problem of the active set: rows C (unit norm), right side d.
  MatrixXd C;
  VectorXd d, c, Winv_c;
  // Its products and factorisation for each number of rows (the solves of one step
  // alternate between row counts; kept apart, nothing is allocated after the first step).
  struct Equality {
    MatrixXd Winv_Ct, S;
    VectorXd nu;
    Eigen::LDLT<MatrixXd> S_ldlt;
  };
  std::vector<Equality> by_rows;  // indexed by the number of rows
  mutable VectorXd scratch;       // InternalMotion's gram du
  std::vector<int> working;   // the active inequalities of the last solve
};

/// The metric of eq. (12) at J: gram and W = I + gamma gram, factorised.
void PrepareUpdate(const Jacobians& J, double gamma, UpdateWorkspace* ws);

/// The bounded update: eq. (12) with the force rows and the current limits,
///
///   minimise    1/2 du^T W du,   W = I + gamma J_q^T P J_q
///   subject to  task du = dy
///               dlambda_min <= dlambda/du du <= dlambda_max      (terms; in contact)
///               -u_max <= u + du <= u_max                        (options.max_current > 0)
///
/// solved exactly by an active set over the closed form of the equality-constrained
/// problem (ws must be prepared from J). Returns false when the rows cannot all be met (a
/// rank-deficient task, or limits that leave too few coils free): *why says which. `task`
/// is 2 x 3m on the surface (3 x 3m for the approach), `dy` the desired motion.
bool SolveUpdate(const MatrixXd& task, const Jacobians& J, const VectorXd& dy, const VectorXd& u,
                 const PlanOptions& options, const UpdateTerms& terms, UpdateWorkspace& ws,
                 VectorXd* du, std::string* why);

/// Long paths: moves du, within the null space of the task, of dlambda/du (in contact) and of
/// the bounds the last SolveUpdate held active, by `share` of the currents u + du towards
/// zero in the metric W (at first order neither the tip nor the force moves), as far as the
/// other bounds allow.
void RelaxCurrents(const MatrixXd& task, const Jacobians& J, const VectorXd& u,
                   const VectorXd& u_ref, const PlanOptions& options, double share,
                   UpdateWorkspace& ws, VectorXd* du);

/// |dv| = sqrt(du^T J_q^T P J_q du) (rad) with the gram of a prepared workspace.
double InternalMotion(const UpdateWorkspace& ws, const VectorXd& du);

/// Eq. (12) with the current limits only (prepare, solve): the paper's update.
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

/// The paper's trajectories ("circle", "rectangle", "rhomboid"), a five-pointed "star" and
/// a "figure-eight" (the lemniscate of Gerono) in surface coordinates, closed (the last
/// point is the first). `size` is the circle's radius, the rectangle's and rhomboid's
/// half-width (their half-height is 0.7 size), the star's outer radius, the figure-eight's
/// half-width (half-height size / 2); `spacing` the largest distance between via points.
/// Empty for an unknown kind.
std::vector<Eigen::Vector2d> Trajectory(const std::string& kind, const Eigen::Vector2d& center,
                                        double size, double spacing);

/// The bundled catheter's workspace centre and a size that fits it (m).
inline Eigen::Vector2d DefaultTrajectoryCenter() { return {-0.025, 0.018}; }
inline constexpr double kDefaultTrajectorySize = 0.008;

}  // namespace cathplan
