// Contact stability (issue #11 item 5, README § Contact stability): the currents that keep
// the tip where it is and make its contact ratio |f_t| / f_n smallest, within the current
// limits; and the largest flow that the contact survives.
//
// The problem. The tip touches at the hold point x_h (the contact of the sequence state
// after the start currents u0: the previous answer's state stepped to u0, or the contact
// made at u0 from nothing). Holding the tip at x_h (the stick test's pinned equilibrium,
// kkt/sequence.h, with the cone removed) gives at every u the normal force f_n(u) and the
// tangential reaction f_t(u) that friction must supply. Then
//
//   minimise    r(u)^2 = |rho(u)|^2,   rho(u) = f_t(u) / f_n(u)   (3 numbers, N/N)
//   subject to  the tip held at x_h          (by construction of f_t: the pinned solve)
//               -u_max <= u_i <= u_max       (options.max_current > 0)
//
// solved by Levenberg-Marquardt (Gauss-Newton with a damping that adapts): at u_k the
// first-order model rho + J du, J = (dF/du - rho df_n/du) / f_n from the frictional step's
// Jacobians (kkt/friction_jacobian.h: the stuck contact's reaction and normal force
// differentiated in u), gives the step
//
//   du = argmin |rho + J du|^2 + mu |du|^2   subject to the box of the current limits,
//
// a convex box-constrained QP solved exactly by an active set (BoxLeastSquares). Then the
// pinned equilibrium is re-solved at u_k + du and the step corrected: kept when r fell (mu
// shrinks when the fall is at least a quarter of the predicted one), else refused (mu
// grows). Iterations stop when r <= ratio_tolerance, the step no longer lowers r, or
// max_iterations. With 3m currents and 2 tangential unknowns the problem is under-determined:
// the damping makes every step the smallest one that lowers r (the currents stay near u0).
//
// The check: the sequence of accepted currents u0, u1, ..., u* is re-solved with the
// model's own friction (SequenceSolver steps from the hold state): the tip must still stick
// at x_h (or, frictionless, come back to it), and tip_displacement says how far it is.
//
// Survivable flow: along a direction d, the flow v = s d (replacing the model's own velocity;
// its density, drag coefficient and diameter kept) is raised from s = 0 with the currents
// fixed and the tip held from the hold state; the answer is the largest s at which a step of
// the sequence still sticks in contact (by doubling, then bisection to flow_tolerance).
#pragma once

#include <atomic>
#include <string>

#include "cathplan/v1/cathplan.pb.h"
#include "kkt/sequence.h"
#include "solver/equilibrium.h"

namespace cathplan {

struct StabilizeOptions {
  SequenceOptions sequence;      // every re-solve's
  double max_current = 0.0;      // A; 0: unbounded
  int max_iterations = 30;
  double ratio_tolerance = 1e-9; // stop when |f_t| / f_n <= this
  /// The re-solved tip must end within this of the hold point (m) for status OK.
  double hold_tolerance = 1e-4;
  // The survivable flow: a direction (zero: no search), the drag's diameter (0: the model's
  // flow.diameter), the search's ceiling (m/s) and its relative resolution.
  Vec3 flow_direction = Vec3::Zero();
  double flow_diameter = 0.0;
  double max_flow_speed = 5.0;
  double flow_tolerance = 1e-4;
  /// Set (by a server's deadline): stop between re-solves, status NOT_CONVERGED.
  const std::atomic<bool>* cancel = nullptr;

  bool IsValid(const Model& model, std::string* why) const;
};

/// The largest flow speed that a held contact survives, and what ends it.
struct FlowSurvival {
  double speed = 0.0;   // m/s (max_flow_speed: survived the whole range)
  std::string limit;    // "slip", "lift-off", "no equilibrium", "none", "frictionless"
};

/// The tip held at the hold point at currents u: its forces (a pinned re-solve).
struct HeldTip {
  bool ok = false;
  std::string why;
  EquilibriumResult eq;
  double force = 0.0;            // f_n (N)
  Vec3 tangential = Vec3::Zero();  // f_t (N)
  double ratio() const { return force > 0.0 ? tangential.norm() / force : 0.0; }
};

struct StabilizeResult {
  Status status = Status::kNotConverged;
  std::string message;
  VectorXd start_currents, currents;
  double start_ratio = 0.0, ratio = 0.0;  // |f_t| / f_n held, at u0 and at u*
  double start_force = 0.0, force = 0.0;  // f_n (N)
  Vec3 hold_point = Vec3::Zero();         // x_h (m)
  double tip_displacement = 0.0;          // |tip - x_h| (m), the re-solve with friction
  bool sticking = false;                  // the re-solved tip sticks at u*
  int iterations = 0, resolves = 0;
  EquilibriumResult equilibrium;          // the re-solved one at u*
  bool flow_searched = false;
  Vec3 flow_direction = Vec3::Zero();     // unit
  FlowSurvival start_flow, stabilized_flow;
  double max_flow_speed = 0.0;
  double solve_seconds = 0.0;
};

/// From the start currents u0 and (optionally) the previous answer whose contact state
/// continues. Bad input: status kInvalidRequest naming what is wrong.
StabilizeResult Stabilize(const Model& model, const VectorXd& u0, const EquilibriumResult* previous,
                          const StabilizeOptions& options);

/// The tip held at the tip contact of `hold` (a sequence state in contact) at currents u,
/// the cone removed (what friction would have to supply).
HeldTip HoldTip(const Model& model, const SequenceState& hold, const VectorXd& u,
                const SequenceOptions& options);

/// rho = f_t / f_n of the held tip `at` (HoldTip at u) and its Jacobian d rho / du (3 x 3m),
/// from the frictional step's Jacobians. False with *why when they do not exist.
bool HeldRatioJacobian(const Model& model, const SequenceState& hold, const VectorXd& u, const HeldTip& at,
                       Vec3* rho, MatrixXd* J, std::string* why);

/// The model with the flow v = speed d (d unit; diameter 0 keeps the model's).
Model WithFlow(const Model& model, const Vec3& direction, double speed, double diameter);

/// Does the contact of `hold` survive the flow v = speed d at currents u: a step of the
/// sequence (the model's friction) from `hold` whose tip sticks in contact. *limit says what
/// happens otherwise.
bool SurvivesFlow(const Model& model, const SequenceState& hold, const VectorXd& u, const Vec3& direction,
                  double speed, const StabilizeOptions& options, std::string* limit);

/// The largest speed along `direction` (unit) that SurvivesFlow, by doubling then bisection.
FlowSurvival SurvivableFlow(const Model& model, const SequenceState& hold, const VectorXd& u,
                            const Vec3& direction, const StabilizeOptions& options);

/// minimise 1/2 x^T H x + g^T x subject to lo <= x <= hi (H positive definite, lo <= 0 <= hi)
/// by a primal active set, exactly. Returns the number of active-set changes.
int BoxLeastSquares(const MatrixXd& H, const VectorXd& g, const VectorXd& lo, const VectorXd& hi,
                    VectorXd* x);

/// A StabilizeRequest's currents and options for `model` (the previous answer read by the
/// caller). False with *why naming every bad field, ";"-separated.
bool StabilizeInputFromProto(const Model& model, const v1::StabilizeRequest& request, VectorXd* u0,
                             StabilizeOptions* options, std::string* why);

/// The answer as every interface prints it.
void ToProto(const Model& model, const StabilizeResult& result, v1::StabilizeResponse* out);

}  // namespace cathplan
