// The closed-loop controller of `cathplan track` and the `Track` RPC (issue #13,
// calibration.md § cathplan track): it knows the NOMINAL model only, and at every control
// step turns the measured tip (noisy, `delay` steps old) into the next currents.
//
// Feedforward: the nominal plan (Algorithm 1 on the nominal model from the start
// currents): u_{k+1} = u_k + (u^plan_{k+1} - u^plan_k) + du^fb_k.
//
// Estimate (a Kalman filter, closed form, in the time the measurements were taken): the
// tip's surface coordinates are y = y_nom(u) + b, y_nom the nominal model's equilibrium at
// the currents actually sent, b the model's offset in the nominal chart (calibration.md:
// the error is read there); and the true motion of a step is (I + G) times the nominal one,
// G a 2 x 2 correction of the task Jacobian (Jacobian adaptation):
//
//   b_{j+1} = b_j + G dy_j + w_b,   G_{j+1} = G_j + w_G,   dy_j = y_nom(u_{j+1}) - y_nom(u_j)
//   z_j = Y(x_meas) - y_nom(u_j) = b_j + v,   v ~ N(0, r^2 I)
//
// (w_b ~ N(0, q_j^2 I), q_j = q_0 + epsilon |dy_j|; w_G ~ N(0, q_G^2 I)): linear in the state
// [b; vec G] given the known dy_j, so the filter is exact, six numbers. Why G on the chart
// and not a Broyden update of the full 2 x 3m Jacobian or a re-calibration of a parameter
// group: the measured motions (2 mm steps under 0.2 mm noise) along one path excite only a
// few directions of the currents, so 2 x 3m numbers are not identifiable from them, while
// the four of G are (a closed path turns through every direction of the chart) and absorb,
// to first order, what the mismatches do to the motion (a softer catheter moves
// farther, a tilted surface turns it); and the update costs microseconds, with no
// derivatives with respect to parameters.
//
// The normal (the force policy, applied with the estimated contact state): the measured
// tip's height above the nominal surface, -h_nom(x_meas), is where the true surface is when
// the tip is on it, a plane offset delta(y) = delta_0 + g^T (y - y_ref) (a second, three-
// number filter: a recursive re-calibration of the surface's offset and tilt). The plant
// presses with about lambda^ = lambda_nom + k_n delta (k_n the tip's normal stiffness, the
// planner's). The feedback keeps lambda^ above a floor of k_n press_margin (a depth, the
// same on every catheter): what keeps the tip on a surface whose distance the model does
// not know (an initial deflection or a softer catheter lifts it by what delta cannot see).
//
// Delay compensation is the pairing of the measurement with the currents it was taken
// under (u_{k-d}, a Smith predictor): the filter is propagated over the d steps since with
// the nominal motions, b^_k = b_{k-d} + G sum dy. Without it (compensate_delay = false) the
// delayed measurement is read as the present one.
//
// Feedback (eq. 12 on the nominal Jacobians at u_k, the task A_k corrected to (I + G) A_k):
// du^fb is the minimiser of 1/2 du^T W du subject to (I + G) A_k du = gain e, e the path
// error (across the via polyline, and a share along it: along_share) of the tip predicted
// after the feedforward, y^_k + (I + G) A_k du^ff - A^plan_k du^ff + (y^plan_{k+1} - y^plan_k),
// less the plan's own (zero on an exact model: the plan is reproduced); |gain e| at most
// `max_correction`; and on dlambda/du (du^ff + du^fb) the force row: towards the floor at
// force_rate k_n sigma a step when lambda^ is below it, else dlambda/du du^fb = 0 (slide
// without pressing harder, at first order); within the current limits around u_k + du^ff.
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
//
// Task space (task_space = true; README § Closed-loop tracking): the estimate is the tip
// itself, y^, a Kalman filter in the nominal chart on y_{j+1} = y_j + A^plan_j du_j + w_j
// (du_j the currents actually sent, A^plan_j the nominal surface Jacobian at the plan's
// step j, w_j ~ N(0, q_j^2 I) with q_j as the bias's; du_j A^plan_j is read as the plan's
// own motion plus A^plan_j times what du_j adds to the plan's increment, exact on an exact
// model) and z_j = Y(x_meas) + v; carried over the delay by the same motions (the Smith
// predictor on the nominal Jacobians). The update: du = du^ff + du^fb, du^fb from eq. (12)
// on the plan's Jacobians at step k asked to move the tip by gain e, e the path error of
// y^_k + (y^plan_{k+1} - y^plan_k) less the plan's own, with
// dlambda/du du^fb = 0. The currents accumulate every correction (u_{k+1} = u_k + du), so
// the law integrates the error: a tip that sticks (friction) is pushed harder each step
// until it slides. It is the one law a settled start (StartOnPath) runs: there the
// controller's currents are not the plan's, and the nominal model at them is on no branch
// the plan knows.
#pragma once

#include <string>
#include <vector>

#include "kkt/jacobians.h"
#include "kkt/newton.h"
#include "planner/planner.h"
#include "tracking/estimated_surface.h"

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
  /// Jacobian adaptation: G's prior standard deviation (per entry) and random walk per step.
  bool estimate_jacobian = false;
  double jacobian_prior = 0.3;
  double jacobian_walk = 0.02;
  /// The normal: estimate the true surface's offset and tilt, and hold the estimated force
  /// above k_n press_margin (m of press; 0: no floor). tilt_prior: the slope's prior
  /// standard deviation (m/m).
  bool estimate_normal = false;
  double press_margin = 0.0;
  /// A correction that would lift the controller's model off its surface (where the plan
  /// is on it), or snap it to another branch, is halved until it does not (controller.cc:
  /// the estimate would run away). Off by default: README § Closed-loop tracking.
  bool keep_model_contact = false;
  /// Below the floor the force rises by at most press_rate k_n sigma a step.
  double press_rate = 0.25;
  double tilt_prior = 0.1;
  /// Off by default (README § Closed-loop tracking: on the realistic plants they do
  /// not yet hold the tip): estimate_jacobian, estimate_normal, press_margin > 0 and
  /// press_only_before_path (no path correction on the plan's slide to via point 0).
  bool press_only_before_path = false;
  /// A correction asks for at most this surface motion in one step (m); 0: the plan's sigma.
  double max_correction = 0.0;
  /// The error fed back is the estimate's distance across the via polyline (the measure of
  /// a run) plus this share of its distance along it to the plan's point for the step: a
  /// plant slower than the model is not chased along the path. 1 (with the across part):
  /// track the plan's point itself.
  double along_share = 0.3;
  /// Replay the nominal plan's currents (the paper's experiment); the estimate still runs.
  bool open_loop = false;
  /// The task-space law (below, "Task space"): the feedback corrects the measured tip's
  /// path error with the nominal Jacobians where the plan made them (eq. 12 with dlambda/du
  /// du = 0), the tip's estimate a Kalman filter on the measured tip carried by those
  /// Jacobians over the delay; the controller's model is never re-solved at the currents
  /// sent, so it cannot lift off or change branch.
  bool task_space = false;
  /// With task_space: hold the tip's force, as the nominal model's first-order estimate
  /// lambda^ = lambda^plan_{k0} + sum dlambda/du du carries it, at or above the plan's force
  /// where the run started (the feedback presses by what the feedforward releases).
  bool hold_force = false;
  /// Receding horizon: N > 0 steps of least squares (above); 0: the one-step law.
  int horizon = 0;
  double horizon_smoothing = 0.3;  // rho
  int horizon_iterations = 200;    // projected-gradient iterations at most

  /// The settle on measurements (BeginSettle / SettleStep; README § Closed-loop tracking):
  /// the tip is brought over via point 0 at settle_height above the nominal surface (m;
  /// more than the true surface's distance is uncertain), lowered by settle_descent a step
  /// (m; 0: sigma / 4) until the measured tip stops following (contact), then moved along
  /// the surface until its estimate is within settle_tolerance of via point 0 (m; 0:
  /// max(sigma / 10, measurement_noise / 2)), in at most settle_max_steps steps.
  double settle_height = 5e-3;
  double settle_descent = 0.0;
  double settle_tolerance = 0.0;
  int settle_max_steps = 150;
  /// After the settle, plan again on the nominal model from the settled currents (the
  /// feedforward and the task-space law's Jacobians then start from the settled shape).
  bool settle_replan = true;
  /// With task_space: a step whose measured motion is less than this share of the motion
  /// the nominal model predicts for it is read as the tip sticking (friction): the tip
  /// filter's Jacobian correction G is not updated on it (a stuck tip is not a model that
  /// moves less), README § Closed-loop tracking. 0: off.
  double stick_share = 0.0;

  bool IsValid(std::string* why) const;
};

/// What the controller answers at a control step.
struct ControlOutput {
  VectorXd currents;             // u_{k+1} (A)
  int step = 0;                  // k + 1
  Eigen::Vector2d desired = Eigen::Vector2d::Zero();    // d_{k+1} (m)
  Eigen::Vector2d estimate = Eigen::Vector2d::Zero();   // y^_k (m)
  Eigen::Vector2d bias = Eigen::Vector2d::Zero();       // b^ (m)
  Eigen::Matrix2d jacobian_correction = Eigen::Matrix2d::Zero();  // G^
  double normal_offset = 0.0;    // delta^ at the tip (m, towards the catheter > 0)
  double estimated_force = 0.0;  // lambda^ at u_k (N)
  double force_floor = 0.0;      // k_n press_margin (N)
  int via_index = -1;
  bool feedback = false;         // a correction was applied (the path phase, closed loop)
  int corrections_shortened = 0;  // halvings so that the model stayed on its surface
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

  /// Begins the run at the plan's first path step with the currents `u_on_path` that put
  /// the plant's tip at via point 0 (the settle, tracking/settle.h): the feedforward is then
  /// the plan's increments from there (open loop: u^plan_k + u_on_path - u^plan_p). Only
  /// for the task-space law or the open loop. False with *why.
  bool StartOnPath(const VectorXd& u_on_path, std::string* why);
  /// One step of the settle's positioning after StartOnPath (before the first Update): from
  /// a fresh measurement of the tip (the settle waits for each image), the currents that move
  /// it towards via point 0 (eq. 12 on the plan's Jacobians there, gain kSettleGain,
  /// dlambda/du du = 0); the tip filter (and its G) start on these measurements. Every run,
  /// open loop included, starts from where its settle put the tip.
  bool Settle(const Vec3& measured_tip, VectorXd* currents, std::string* why);
  static constexpr double kSettleGain = 0.7;
  /// The settle on measurements: a controller phase that needs nothing but the measured tip
  /// and the nominal model (the served loop can run it). BeginSettle after Start; then one
  /// SettleStep a control step, with the tip measured `delay` steps before (null: none
  /// arrived), answering the currents to send. Three phases on the nominal model in free
  /// space (its surface removed: the true surface's place is what is not known), each a
  /// resolved-rate step du = W^-1 A^T (A W^-1 A^T)^-1 gain e on its tip Jacobian
  /// J_tip_u (eq. 12's metric W), e from a Kalman filter on the measured tip carried over
  /// the delay by the free model's motions: (1) hover: the tip to settle_height over via
  /// point 0; (2) descend along the surface normal by settle_descent a step until the
  /// filtered tip lags the commanded height by more than the ramp's lag plus three of its
  /// standard deviations (it stopped: contact); (3) position: the chart error to via point
  /// 0 with the free tip's normal motion held at zero (the load the descent put on is
  /// kept). The hover ends early where the free model gets no nearer (kHoverStall steps) or
  /// has no stable shape on the way; the descent's contact needs the free model itself to
  /// have gone on down. When the landing (or the positioning) is within settle_tolerance
  /// (landing: twice it) of via point 0, *settled is set, the nominal plan is made again
  /// from the settled currents (settle_replan) and the run continues as after
  /// StartOnPath(currents). False with *why when the steps run out or the free model fails
  /// while descending.
  bool BeginSettle(std::string* why);
  bool SettleStep(const Vec3* measured_tip, VectorXd* currents, bool* settled, std::string* why);
  /// The settle's phase in words ("hover", "descend", "position", "done").
  const char* settle_phase() const;
  int settle_steps() const { return static_cast<int>(settle_u_.size()) - 1; }

  /// The first plan step of the run: 0, or the first path step after StartOnPath.
  int first_step() const { return k0_; }

  /// The number of control steps of the run (the plan's steps after the start).
  int num_steps() const { return static_cast<int>(plan_.steps.size()) - 1; }
  bool done() const { return k_ >= num_steps(); }
  int step() const { return k_; }
  const VectorXd& currents() const { return u_; }
  const PlanResult& plan() const { return plan_; }
  const std::vector<Eigen::Vector2d>& via() const { return via_; }
  const Model& nominal() const { return *model_; }
  /// The nominal model on the estimated surface (the surface's offset and tilt so far).
  const Model& working_model() const { return *working_; }
  Eigen::Vector2d bias() const { return options_.task_space ? task_bias_ : BiasNow(); }
  const TrackingOptions& options() const { return options_; }

  /// One control step: `measured_tip` (m, spatial) was taken `delay` steps ago; null when no
  /// measurement arrived this step (an imaging period of several control steps): the
  /// estimate is then carried by the nominal model alone. False with *why (the nominal
  /// model's re-solve failed, a bad measurement, or the steps ran out).
  bool Update(const Vec3* measured_tip, ControlOutput* out, std::string* why);

 private:
  bool SimulateNominal(const VectorXd& u, std::string* why);
  void EstimateBias(const Vec3& measured_tip);
  void EstimateNormal(const Vec3& measured_tip, int j);
  Eigen::Vector2d BiasNow() const;
  double NormalOffset(const Eigen::Vector2d& y) const;
  double NormalStiffness() const;
  Eigen::Vector2d PathError(const Eigen::Vector2d& estimate, const PlanStep& now) const;
  VectorXd OneStepCorrection(const Eigen::Vector2d& e, const VectorXd& base, const VectorXd& du_ff,
                             double lambda_hat, double k_n);
  VectorXd HorizonCorrection(const Eigen::Vector2d& e);
  bool UpdateTaskSpace(const Vec3* measured_tip, ControlOutput* out);
  void FilterTip(const Vec3& measured_tip, int j);
  void PropagateTip(const Eigen::Vector2d& dy);  // the filter over one nominal motion
  void CorrectTip(const Eigen::Vector2d& z);
  VectorXd TaskCorrection(int k, Eigen::Vector2d dy, const VectorXd& base, double dlambda = 0.0);
  // The nominal motion of step i: y^plan_{i+1} - y^plan_i + A^plan_i (du_i - du^plan_i).
  Eigen::Vector2d PlanMotion(int i) const;
  Eigen::Matrix2d TipJacobianCorrection() const;  // G^ of the tip filter

  const Model* model_ = nullptr;
  // The model the loop simulates and linearises: the nominal one on the estimated surface.
  std::unique_ptr<Model> working_;
  EstimatedSurface* surface_ = nullptr;  // working_'s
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
  std::vector<Jacobians> plan_J_;          // the nominal Jacobians along the plan
  std::vector<VectorXd> sent_;             // u_j sent, by plan step (from k0_ on)
  int k0_ = 0;
  VectorXd offset_;                        // u_on_path - u^plan_p (zero without a settle)
  VectorXd settle_from_;                   // the currents before the last settle step
  bool settle_pending_ = false;            // the last settle step's motion not yet in the filter
  // The task-space law's tip filter, at the time of its last measurement jt_.
  // [y; vec G]: the tip and, with estimate_jacobian, the 2 x 2 correction of its motion
  // (y_{j+1} = y_j + (I + G) A^plan_j du_j), as the bias filter's.
  Eigen::Matrix<double, 6, 1> yt_ = Eigen::Matrix<double, 6, 1>::Zero();
  Eigen::Matrix<double, 6, 6> Pt_ = Eigen::Matrix<double, 6, 6>::Zero();
  int jt_ = 0;
  bool tip_started_ = false;
  Eigen::Vector2d task_bias_ = Eigen::Vector2d::Zero();
  double lambda_hat_ = 0.0;  // hold_force's first-order force estimate (N)
  std::vector<Eigen::Vector2d> y_nominal_;  // y_nom(u_j), j = 0..k
  std::vector<bool> nominal_contact_;       // the nominal tip on the surface at u_j
  // The filter on [b; vec G] at the time of its last measurement, jf_.
  Eigen::Matrix<double, 6, 1> x_ = Eigen::Matrix<double, 6, 1>::Zero();
  Eigen::Matrix<double, 6, 6> P_ = Eigen::Matrix<double, 6, 6>::Zero();
  int jf_ = 0;
  bool filter_started_ = false;
  // The normal filter on [delta_0; g] about y_ref_.
  Eigen::Vector3d s_ = Eigen::Vector3d::Zero();
  Eigen::Matrix3d Ps_ = Eigen::Matrix3d::Zero();
  Eigen::Vector2d y_ref_ = Eigen::Vector2d::Zero();
  int js_ = 0;
  bool normal_started_ = false;
  UpdateWorkspace update_ws_;
  // The settle on measurements (nominal_settle.cc).
  enum class SettlePhase { kNone, kHover, kDescend, kPosition, kDone };
  bool SolveFree(const VectorXd& u, std::string* why);
  bool Resume(std::string* why);  // the settle's end: (re-plan and) StartOnPath(u_)
  // What StartOnPath and BeginSettle both need: a started controller, the task-space law or
  // the open loop (`what` names the caller in the message), and a plan that reaches via point 0.
  bool CanStartOnPath(const char* what, std::string* why) const;
  SettlePhase settle_phase_ = SettlePhase::kNone;
  std::unique_ptr<Model> free_;             // the nominal model without its surface
  std::unique_ptr<NewtonWorkspace> free_ws_;
  std::unique_ptr<Data> free_data_;
  std::unique_ptr<KktSystem> free_kkt_;
  EquilibriumResult free_eq_;
  Jacobians free_J_;
  std::vector<VectorXd> settle_u_;          // the currents sent, settle step by step
  std::vector<Vec3> settle_x_;              // the free model's tip at them
  std::vector<double> settle_h_;            // the commanded height (m) that led to step s
  Vec3 xs_ = Vec3::Zero();                  // the tip filter at settle step js3_
  double Ps3_ = 0.0;                        // its variance per axis (m^2)
  int js3_ = 0;
  bool xs_started_ = false;
  double h_cmd_ = 0.0;                      // the descent's commanded height (m)
  std::vector<double> settle_post_;         // the filtered tip's height at each measured step (m)
  std::vector<double> hover_best_;          // the distance to the hover point, step by step
  bool hover_blocked_ = false;              // the free model found no stable way on
  static constexpr int kHoverStall = 10;
  // The task-space filter's stick test (stick_share): the last measured tip and its step.
  Eigen::Vector2d last_z_ = Eigen::Vector2d::Zero();
  int last_zj_ = -1;
};

}  // namespace cathplan
