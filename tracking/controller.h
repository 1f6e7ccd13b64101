// The closed-loop controller of `cathplan track` and the `Track` RPC (issue #13,
// calibration.md § cathplan track): it knows the NOMINAL model only, and at every control
// step turns the measured tip (noisy, `delay` steps old) into the next currents.
//
// Feedforward: the nominal plan (Algorithm 1 on the nominal model from the start
// currents): u_{k+1} = u_k + (u^plan_{k+1} - u^plan_k) + du^fb_k.
//
// Estimate: the tip's surface coordinates are y = y_nom(u) + b, with y_nom the nominal
// model's equilibrium at the currents actually sent and b the model's offset in the
// nominal chart (calibration.md: the error is read there). b is estimated by a Kalman
// filter on a random walk,
//
//   b_k = b_{k-1} + w,  w ~ N(0, q_k^2 I),  q_k = q_0 + epsilon |y_nom(u_k) - y_nom(u_{k-1})|;    z_k = Y(x_meas) - y_nom(u_{k-d}) = b + v,  v ~ N(0, r^2 I)
//
// Delay compensation is the pairing of the measurement with the currents it was taken
// under (u_{k-d}, a Smith predictor): the nominal model carries the estimate over the d
// steps since, y^_k = y_nom(u_k) + b^. Without it (compensate_delay = false) the delayed
// measurement is read as the present one.
//
// Why a filter on the surface-coordinate bias, not a recursive re-calibration of the
// `surface` group: the bias absorbs, to first order and locally along the path, every
// mismatch the issue names (surface pose, stiffness, rest deflection), not only the
// surface; it is two numbers with a closed-form update (microseconds, no derivatives with
// respect to parameters, no conditioning problem from points that all lie along one
// path); and its random walk, scaled by the nominal motion of each step (a model that is
// wrong by a share epsilon of every motion adds that share to the offset as the tip moves),
// follows the offset where it changes and averages the noise where it does not.
//
// Feedback (eq. 12 on the nominal Jacobians at u_k): du^fb = the minimiser of
// 1/2 du^T W du subject to A_k du = gain e_k + (A^plan_k - A_k) du^ff, e_k the path error
// of y^_k (across the via polyline, and a share along it towards d_k: along_share) less the
// plan's own, and the second term the feedforward's first-order motion where the plan made
// it less its motion from u_k (both zero on an exact model: the plan is reproduced) (its length at most `max_correction`)
// and dlambda/du du = 0 (the correction slides the tip without pressing harder, at first
// order), within the current limits around u_k + du^ff.
//
// Receding horizon (horizon = N > 0): instead of the one-step law, the corrections over the
// next N steps minimise, on the model linearised at u_k with the bias held,
//
//   sum_{j=1..N} |e - A D_j|^2 + rho sum_{j=1..N} (D_j - D_{j-1})^T W (D_j - D_{j-1}) + kappa |g^T D_j|^2
//   subject to  |u^plan_{k+j} + C_k + D_j| <= u_max     (D_0 = 0)
//
// (e = d_k - y^_k, C_k the correction held so far, g = dlambda/du), a bound-constrained
// convex QP in N 3m unknowns solved by an accelerated projected gradient from the
// unconstrained minimiser; the first step D_1 is applied.
#pragma once

#include <string>
#include <vector>

#include "kkt/jacobians.h"
#include "kkt/newton.h"
#include "planner/planner.h"

namespace cathplan {

struct TrackingOptions {
  /// The planner's options for the feedforward plan (sigma, gamma, max_current, ...).
  PlanOptions plan;
  /// Feedback gain on the estimated error (per step, 0 <= gain <= 1.5): 0 is open loop
  /// with the estimate running.
  double gain = 0.8;
  /// Measurements arrive this many control steps after the currents they were taken under.
  int delay = 1;
  bool compensate_delay = true;
  /// The measurement's standard deviation per axis (m), r of the filter (floored at 1e-6).
  double measurement_noise = 2e-4;
  /// The bias's random walk per step (m), q_0 of the filter, and its share of each step's
  /// nominal motion, epsilon (the model's relative error on a motion).
  double bias_walk = 2e-5;
  double bias_walk_per_motion = 0.3;
  bool estimate_bias = true;
  /// A correction asks for at most this surface motion in one step (m); 0: the plan's sigma.
  double max_correction = 0.0;
  /// The error fed back is the estimate's distance across the via polyline (the measure of
  /// a run) plus this share of its distance along it to the plan's point for the step: a
  /// plant slower than the model is not chased along the path. 1 (with the across part):
  /// track the plan's point itself.
  double along_share = 0.3;
  /// Replay the nominal plan's currents (the paper's experiment); the estimate still runs.
  bool open_loop = false;
  /// Receding horizon: N > 0 steps of least squares (above); 0: the one-step law.
  int horizon = 0;
  double horizon_smoothing = 0.3;  // rho
  int horizon_iterations = 200;    // projected-gradient iterations at most

  bool IsValid(std::string* why) const;
};

/// What the controller answers at a control step.
struct ControlOutput {
  VectorXd currents;             // u_{k+1} (A)
  int step = 0;                  // k + 1
  Eigen::Vector2d desired = Eigen::Vector2d::Zero();    // d_{k+1} (m)
  Eigen::Vector2d estimate = Eigen::Vector2d::Zero();   // y^_k (m)
  Eigen::Vector2d bias = Eigen::Vector2d::Zero();       // b^ (m)
  int via_index = -1;
  bool feedback = false;         // a correction was applied (the path phase, closed loop)
  double update_seconds = 0.0;   // estimate + update (+ horizon solve)
  double nominal_seconds = 0.0;  // the nominal model's re-solve at u_{k+1}
};

/// The bounded QP of the receding horizon (above), on its own for tests and benchmarks.
struct HorizonProblem {
  MatrixXd A;           // 2 x M: dy/du
  MatrixXd W;           // M x M: eq. (12)'s metric
  VectorXd force_row;   // M: dlambda/du (empty: none)
  double force_weight = 0.0;  // kappa
  Eigen::Vector2d error = Eigen::Vector2d::Zero();  // e (m)
  std::vector<VectorXd> base;  // N entries u^plan_{k+j} + C_k (A)
  double max_current = 0.0;    // 0: unbounded
  double smoothing = 0.3;
  int max_iterations = 200;
};
/// D_1..D_N stacked (N M); *iterations the projected-gradient iterations used (0: the
/// unconstrained minimiser was feasible).
VectorXd SolveHorizon(const HorizonProblem& problem, int* iterations);

class TrackingController {
 public:
  /// Plans on `nominal` (held by reference: it must outlive the controller) from u0 along
  /// the via points. False with *why when the options are bad or the plan fails.
  /// `callback`: the plan's progress (PlanPath's; returning false cancels the plan, and
  /// Start then fails with the plan's status), for a server that must stop on a deadline.
  bool Start(const Model& nominal, const VectorXd& u0, const std::vector<Eigen::Vector2d>& via,
             const TrackingOptions& options, std::string* why, Status* status,
             const PlanCallback& callback = {});

  /// The number of control steps of the run (the plan's steps after the start).
  int num_steps() const { return static_cast<int>(plan_.steps.size()) - 1; }
  bool done() const { return k_ >= num_steps(); }
  int step() const { return k_; }
  const VectorXd& currents() const { return u_; }
  const PlanResult& plan() const { return plan_; }
  const std::vector<Eigen::Vector2d>& via() const { return via_; }
  const Model& nominal() const { return *model_; }
  Eigen::Vector2d bias() const { return b_; }
  const TrackingOptions& options() const { return options_; }

  /// One control step: `measured_tip` (m, spatial) was taken `delay` steps ago; null when no
  /// measurement arrived this step (an imaging period of several control steps): the
  /// estimate is then carried by the nominal model alone. False with *why (the nominal
  /// model's re-solve failed, a bad measurement, or the steps ran out).
  bool Update(const Vec3* measured_tip, ControlOutput* out, std::string* why);

 private:
  bool SimulateNominal(const VectorXd& u, std::string* why);
  void EstimateBias(const Vec3& measured_tip);
  Eigen::Vector2d PathError(const Eigen::Vector2d& estimate, const PlanStep& now) const;
  VectorXd OneStepCorrection(const Eigen::Vector2d& e, const VectorXd& base);
  VectorXd HorizonCorrection(const Eigen::Vector2d& e);

  const Model* model_ = nullptr;
  TrackingOptions options_;
  std::vector<Eigen::Vector2d> via_;
  PlanResult plan_;
  std::unique_ptr<NewtonWorkspace> ws_;
  std::unique_ptr<Data> data_;
  std::unique_ptr<KktSystem> kkt_;
  EquilibriumOptions eq_options_;
  EquilibriumResult eq_;          // the nominal equilibrium at u_k
  Jacobians J_;
  bool have_jacobians_ = false;
  int k_ = 0;
  VectorXd u_;
  std::vector<MatrixXd> plan_A_;           // A^plan_k along the plan
  std::vector<Eigen::Vector2d> y_nominal_;  // y_nom(u_j), j = 0..k
  Eigen::Vector2d b_ = Eigen::Vector2d::Zero();
  double P_ = 0.0;                // the filter's variance (isotropic: q, r are)
  bool filter_started_ = false;
};

}  // namespace cathplan
