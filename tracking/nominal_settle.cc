// The settle on measurements (TrackingController::BeginSettle / SettleStep, controller.h;
// README § Closed-loop tracking): the tip brought onto the surface at via point 0 with the
// nominal model and the measured tip only, the way the served loop can run it.
//
// Why from free space and not along the surface: the nominal plan's approach lands 35-45 mm
// from via point 0 on the paper's paths and slides the rest of the way at 0.04-2 mN, which
// a plant with friction, a nearer or tilted surface or a softer catheter does not follow (it
// sticks, lifts off or snaps: README). In free space the nominal model's tip map is smooth
// and its error is first order (the measured tip closes it); the surface is then met where
// the tip is already over via point 0, and only the last few millimetres are on it. Where
// it does not hold: a catheter that has no stable free shape over via point 0 (the bundled
// one: the nominal model's free equilibria there are saddles or Newton finds none, and the
// issue's true catheter swings 50 mm sideways where the nominal moves 3 mm), README.
//
// At the end the nominal plan is made again from the settled currents (settle_replan): the
// first plan's Jacobians are those of a shape that came along the surface, the settled one
// came from above (on the set-ups of our own the closed loop's rms fell from 1.0-2.3 mm to
// 0.2-0.34 mm with it, frictionless: measured).
#include <cmath>
#include <cstdio>

#include "tracking/controller.h"

namespace cathplan {
namespace {

// The surface normal towards the catheter's free side (the base's side) at the chart.
Vec3 FreeNormal(const Model& model) {
  const SurfaceChart& c = *model.chart;
  Vec3 n = c.e1.cross(c.e2).normalized();
  const Vec3 base = model.p_base;
  if (n.dot(base - c.origin) < 0.0) n = -n;
  return n;
}

}  // namespace

const char* TrackingController::settle_phase() const {
  switch (settle_phase_) {
    case SettlePhase::kHover: return "hover";
    case SettlePhase::kDescend: return "descend";
    case SettlePhase::kPosition: return "position";
    case SettlePhase::kDone: return "done";
    case SettlePhase::kNone: break;
  }
  return "none";
}

bool TrackingController::SolveFree(const VectorXd& u, std::string* why) {
  EquilibriumResult r;
  const VectorXd none = VectorXd::Zero(0);
  if (!settle_u_.empty()) {
    // From the last equilibrium at first order, as the planner's re-solve.
    r = SolveWithNewton(*free_, u, free_eq_.theta + free_J_.dtheta_du * (u - settle_u_.back()), none, eq_options_,
                        *free_ws_);
    if (!r.is_success()) r = SolveWithNewton(*free_, u, free_eq_.theta, none, eq_options_, *free_ws_);
  } else {
    r = SolveWithNewton(*free_, u, VectorXd::Zero(free_->num_dofs()), none, eq_options_, *free_ws_);
  }
  if (!r.is_success()) {
    *why = "the nominal model's free equilibrium at settle step " + std::to_string(settle_u_.size()) + ": " +
           StatusName(r.status) + " (" + r.message + ")";
    return false;
  }
  free_eq_ = std::move(r);
  std::string fail;
  if (!ComputeJacobians(*free_, u, free_eq_, *free_data_, *free_kkt_, &free_J_, &fail)) {
    *why = "the nominal model's free Jacobians at settle step " + std::to_string(settle_u_.size()) + ": " + fail;
    return false;
  }
  return true;
}

bool TrackingController::Resume(std::string* why) {
  // The nominal plan again, from the settled currents: its Jacobians are then those of the
  // shape the settle left (the first plan's came along the surface, another shape), and the
  // run continues from its first path step with the settled currents.
  if (options_.settle_replan) {
    const VectorXd u = u_;
    Status status;
    if (!Start(*model_, u, via_, options_, why, &status)) {
      *why = "the re-plan from the settled currents: " + *why;
      return false;
    }
    settle_phase_ = SettlePhase::kDone;
  }
  return StartOnPath(u_, why);
}

bool TrackingController::BeginSettle(std::string* why) {
  if (!CanStartOnPath("the settle", why)) return false;
  if (k_ != 0 || k0_ != 0 || settle_phase_ != SettlePhase::kNone) {
    *why = "the settle comes once, after Start and before the first Update";
    return false;
  }
  free_ = std::make_unique<Model>(*model_);
  free_->surface = nullptr;
  free_->contacts.clear();
  free_->friction = Friction();
  free_ws_ = std::make_unique<NewtonWorkspace>(*free_, options_.plan.backend);
  free_data_ = std::make_unique<Data>(*free_);
  free_kkt_ = std::make_unique<KktSystem>(*free_, options_.plan.backend);
  settle_u_.clear();
  settle_x_.clear();
  settle_h_.clear();
  if (!SolveFree(u_, why)) return false;
  settle_u_.push_back(u_);
  settle_x_.push_back(free_eq_.tip);
  settle_h_.push_back(options_.settle_height);
  xs_started_ = false;
  hover_best_.clear();
  settle_post_.clear();
  hover_blocked_ = false;
  settle_phase_ = SettlePhase::kHover;
  return true;
}

bool TrackingController::SettleStep(const Vec3* measured_tip, VectorXd* currents, bool* settled, std::string* why) {
  *settled = false;
  if (settle_phase_ == SettlePhase::kNone || settle_phase_ == SettlePhase::kDone) {
    *why = settle_phase_ == SettlePhase::kNone ? "SettleStep comes after BeginSettle" : "the settle is done";
    return false;
  }
  if (measured_tip && !measured_tip->allFinite()) {
    *why = "the measured tip must be 3 finite numbers (m)";
    return false;
  }
  const int s = settle_steps();
  const SurfaceChart& chart = *model_->chart;
  const Vec3 n = FreeNormal(*model_);
  const Vec3 p0 = chart.origin + via_[0][0] * chart.e1 + via_[0][1] * chart.e2;
  const double sigma = options_.plan.step;
  const double r = std::max(1e-6, options_.measurement_noise);
  const double v = options_.settle_descent > 0.0 ? options_.settle_descent : 0.25 * sigma;
  const double tol = options_.settle_tolerance > 0.0 ? options_.settle_tolerance : std::max(0.1 * sigma, 0.5 * r);
  auto motion = [&](int i) -> Vec3 { return settle_x_[i + 1] - settle_x_[i]; };
  auto walk = [&](int i) { return options_.bias_walk + options_.bias_walk_per_motion * motion(i).norm(); };
  // The filter on the measured tip (isotropic: one variance per axis), at the time of the
  // measurement: j = s - delay, carried there by the free model's motions.
  if (measured_tip) {
    const int j = options_.compensate_delay ? std::max(0, s - options_.delay) : s;
    if (!xs_started_ || j < js3_) {
      xs_ = *measured_tip;
      Ps3_ = r * r;
      js3_ = j;
      xs_started_ = true;
    } else {
      for (; js3_ < j; ++js3_) {
        xs_ += motion(js3_);
        Ps3_ += walk(js3_) * walk(js3_);
      }
      const double K = Ps3_ / (Ps3_ + r * r);
      xs_ += K * (*measured_tip - xs_);
      Ps3_ *= 1.0 - K;
    }
    // The filtered height at each measured step (NaN where none was measured).
    if (static_cast<int>(settle_post_.size()) <= js3_) settle_post_.resize(js3_ + 1, std::nan(""));
    settle_post_[js3_] = n.dot(xs_ - p0);
  }
  if (!xs_started_) {  // no image yet: hold the currents
    *currents = u_;
    settle_u_.push_back(u_);
    settle_x_.push_back(settle_x_.back());
    settle_h_.push_back(settle_h_.back());
    return true;
  }
  Vec3 estimate = xs_;
  for (int i = js3_; i < s; ++i) estimate += motion(i);
  const double height = n.dot(estimate - p0);
  const Vec3 across = (estimate - p0) - height * n;  // the tangential error's opposite
  // The phases.
  if (settle_phase_ == SettlePhase::kHover) {
    // Over via point 0, or as near as the free model gets there (no closer by a tenth of a
    // step in kHoverStall steps: the hover point is out of its reach or unstable there).
    const double to_hover = (estimate - (p0 + options_.settle_height * n)).norm();
    hover_best_.push_back(to_hover);
    const int w = kHoverStall;
    const bool stalled = static_cast<int>(hover_best_.size()) > w &&
                         hover_best_[hover_best_.size() - 1 - w] - to_hover < 0.1 * sigma;
    if (to_hover < tol || stalled || hover_blocked_) {
      settle_phase_ = SettlePhase::kDescend;
      h_cmd_ = height;
    }
  }
  if (settle_phase_ == SettlePhase::kDescend) {
    // The ramp's lag at gain g is v / g; contact once the filtered tip (at js3_, where it
    // was measured) stays higher than that above its commanded height, by 3 sd and a step.
    const double lag = n.dot(xs_ - p0) - settle_h_[js3_];
    const double g = std::max(0.1, options_.gain);
    // ... while the free model itself went on down (a descent the model cannot make is
    // not a contact): its tip lower by half the commanded descent over the last steps.
    const int w = 4;
    const bool model_descends = js3_ >= w && n.dot(settle_x_[js3_] - settle_x_[js3_ - w]) < -0.5 * w * v;
    // And the measured tip stopped: it went down by less than a quarter of the model's
    // descent over those steps.
    const bool stopped = js3_ >= w && settle_post_[js3_] - settle_post_[js3_ - w] >
                                          0.25 * n.dot(settle_x_[js3_] - settle_x_[js3_ - w]) + 2.0 * std::sqrt(Ps3_);
    if (model_descends && stopped && lag > v / g + 2.0 * v + 3.0 * std::sqrt(Ps3_)) {
      settle_phase_ = SettlePhase::kPosition;
      // Hovering put the tip over via point 0 and the descent held it there: the filtered
      // tip where contact showed is the landing point.
      if ((chart.Coordinates(xs_) - via_[0]).norm() < 2.0 * tol) {
        settle_phase_ = SettlePhase::kDone;
        *settled = true;
        *currents = u_;
        return Resume(why);
      }
    } else {
      h_cmd_ -= v;
    }
  }
  if (settle_phase_ == SettlePhase::kPosition) {
    const Eigen::Vector2d y = chart.Coordinates(estimate);
    if ((y - via_[0]).norm() < tol) {
      settle_phase_ = SettlePhase::kDone;
      *settled = true;
      *currents = u_;
      return Resume(why);
    }
  }
  if (s >= options_.settle_max_steps) {
    char buf[200];
    const Eigen::Vector2d y = chart.Coordinates(estimate);
    std::snprintf(buf, sizeof buf, "estimate (%.3f, %.3f) mm, %.3f mm over the nominal surface; via point 0 (%.3f, %.3f) mm",
                  1e3 * y[0], 1e3 * y[1], 1e3 * height, 1e3 * via_[0][0], 1e3 * via_[0][1]);
    *why = "the settle did not reach via point 0 in contact in " + std::to_string(s) + " steps (phase " +
           settle_phase() + ": " + buf + ")";
    return false;
  }
  // The step: eq. (12) on the free model's tip Jacobian, 3 rows.
  MatrixXd task(3, u_.size());
  VectorXd dy(3);
  const double g = options_.gain > 0.0 ? options_.gain : kSettleGain;
  if (settle_phase_ == SettlePhase::kPosition) {
    task.row(0) = chart.e1.transpose() * free_J_.J_tip_u;
    task.row(1) = chart.e2.transpose() * free_J_.J_tip_u;
    task.row(2) = n.transpose() * free_J_.J_tip_u;
    Eigen::Vector2d e = -g * Eigen::Vector2d(chart.e1.dot(across), chart.e2.dot(across));
    if (e.norm() > sigma) e *= sigma / e.norm();
    dy << e[0], e[1], 0.0;
  } else {
    const double h = settle_phase_ == SettlePhase::kHover ? options_.settle_height : h_cmd_;
    Vec3 e = g * (p0 + h * n - estimate);
    if (e.norm() > sigma) e *= sigma / e.norm();
    task = free_J_.J_tip_u;
    dy = e;
  }
  PrepareUpdate(free_J_, options_.plan.gamma, &update_ws_);
  VectorXd du = VectorXd::Zero(u_.size());
  std::string fail;
  for (int attempt = 0; attempt < 6; ++attempt, dy *= 0.5) {
    if (SolveUpdate(task, free_J_, dy, u_, options_.plan, UpdateTerms(), update_ws_, &du, &fail)) break;
    du.setZero();
  }
  // The step's length on the nominal model: at most 2 sigma of tip motion (the first-order
  // step can be far longer where the free tip map is near singular, as hanging straight at
  // zero currents), halved until the free model's re-solve says so.
  const EquilibriumResult from = free_eq_;
  const Jacobians from_J = free_J_;
  for (int halving = 0;; ++halving, du *= 0.5) {
    free_eq_ = from;
    free_J_ = from_J;
    if (!SolveFree(u_ + du, why)) {
      if (halving < 8) continue;
      // The free model has no stable equilibrium on the way (a saddle): the hover ends
      // where it is, and the descent starts from there.
      if (settle_phase_ != SettlePhase::kHover) return false;
      hover_blocked_ = true;
      free_eq_ = from;
      free_J_ = from_J;
      du.setZero();
      break;
    }
    if ((free_eq_.tip - from.tip).norm() <= 2.0 * sigma || halving >= 8) break;
  }
  u_ += du;
  settle_u_.push_back(u_);
  settle_x_.push_back(free_eq_.tip);
  settle_h_.push_back(settle_phase_ == SettlePhase::kHover ? options_.settle_height : h_cmd_);
  *currents = u_;
  return true;
}

}  // namespace cathplan
