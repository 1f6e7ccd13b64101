#include "tracking/controller.h"

#include <chrono>
#include <cmath>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include "solver/backends.h"

namespace cathplan {
namespace {

using Clock = std::chrono::steady_clock;
double Seconds(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

// W = I + gamma J_q^T P J_q of eq. (12), P the projector onto the internal motions.
MatrixXd UpdateMetric(const Jacobians& J, double gamma) {
  const Eigen::Matrix3d G = J.J_tip_theta * J.J_tip_theta.transpose();
  const MatrixXd JkJq = J.J_tip_theta * J.dtheta_du;
  const MatrixXd gram =
      J.dtheta_du.transpose() * J.dtheta_du - JkJq.transpose() * G.ldlt().solve(JkJq);
  return MatrixXd::Identity(gram.rows(), gram.cols()) + gamma * gram;
}

VectorXd ClampCurrents(const VectorXd& u, double max_current) {
  if (!(max_current > 0.0)) return u;
  return u.cwiseMax(-max_current).cwiseMin(max_current);
}

}  // namespace

bool TrackingOptions::IsValid(std::string* why) const {
  auto bad = [&](const std::string& s) {
    *why = s;
    return false;
  };
  if (!plan.IsValid(why)) return false;
  if (!(gain >= 0.0 && gain <= 1.5)) return bad("gain must lie in [0, 1.5]");
  if (delay < 0 || delay > 1000) return bad("delay must be a whole number of steps in [0, 1000]");
  if (!(measurement_noise >= 0.0) || !std::isfinite(measurement_noise)) {
    return bad("measurement_noise must be a finite number >= 0 (m)");
  }
  if (!(bias_walk >= 0.0) || !std::isfinite(bias_walk)) return bad("bias_walk must be a finite number >= 0 (m)");
  if (!(bias_walk_per_motion >= 0.0) || !std::isfinite(bias_walk_per_motion)) {
    return bad("bias_walk_per_motion must be a finite number >= 0");
  }
  if (!(jacobian_prior >= 0.0) || !std::isfinite(jacobian_prior) || !(jacobian_walk >= 0.0) ||
      !std::isfinite(jacobian_walk)) {
    return bad("jacobian_prior and jacobian_walk must be finite numbers >= 0");
  }
  if (!(press_margin >= 0.0) || !std::isfinite(press_margin)) return bad("press_margin must be a finite number >= 0 (m)");
  if (!(tilt_prior >= 0.0) || !std::isfinite(tilt_prior)) return bad("tilt_prior must be a finite number >= 0 (m/m)");
  if (!(max_correction >= 0.0) || !std::isfinite(max_correction)) {
    return bad("max_correction must be a finite number >= 0 (m; 0: the plan's step)");
  }
  if (!(along_share >= 0.0 && along_share <= 1.0)) return bad("along_share must lie in [0, 1]");
  if (horizon < 0 || horizon > 100) return bad("horizon must be a whole number of steps in [0, 100]");
  if (!(horizon_smoothing > 0.0) || !std::isfinite(horizon_smoothing)) {
    return bad("horizon_smoothing must be a finite number > 0");
  }
  if (horizon_iterations < 1) return bad("horizon_iterations must be >= 1");
  if (!(settle_height > 0.0) || !std::isfinite(settle_height)) return bad("settle_height must be a finite number > 0 (m)");
  if (!(settle_descent >= 0.0) || !std::isfinite(settle_descent) || !(settle_tolerance >= 0.0) ||
      !std::isfinite(settle_tolerance)) {
    return bad("settle_descent and settle_tolerance must be finite numbers >= 0 (m; 0: the default)");
  }
  if (settle_max_steps < 1 || settle_max_steps > 100000) return bad("settle_max_steps must lie in [1, 100000]");
  if (!(stick_share >= 0.0 && stick_share < 1.0)) return bad("stick_share must lie in [0, 1)");
  if (task_space && horizon > 0) return bad("task_space is a one-step law: horizon must be 0 with it");
  return true;
}

VectorXd SolveHorizon(const HorizonProblem& p, int* iterations) {
  const int M = static_cast<int>(p.A.cols()), N = static_cast<int>(p.base.size());
  *iterations = 0;
  if (N == 0) return VectorXd();
  // Scale-free weights: the smoothing and the force row against |A|^2.
  const double a2 = std::max(p.A.squaredNorm(), 1e-300);
  const double rho = p.smoothing * a2;
  const bool force = p.force_row.size() == M && p.force_row.squaredNorm() > 0.0;
  const double kappa = force ? p.force_weight * a2 / p.force_row.squaredNorm() : 0.0;
  MatrixXd block = 2.0 * p.A.transpose() * p.A;
  if (force) block += 2.0 * kappa * p.force_row * p.force_row.transpose();
  // minimise 1/2 x^T H x + c^T x, H block tridiagonal: D_j = block + (4 or, last, 2) rho W
  // on the diagonal, O = -2 rho W beside it; c_j = -2 A^T e for every j. The unconstrained
  // minimiser by block elimination (N factorisations of M x M, not one of N M x N M: the
  // dense factorisation was most of a control step, README § Closed-loop tracking).
  const MatrixXd O = -2.0 * rho * p.W;
  const VectorXd Ae = -2.0 * p.A.transpose() * p.error;
  std::vector<Eigen::LLT<MatrixXd>> S(N);
  std::vector<VectorXd> y(N);
  for (int j = 0; j < N; ++j) {
    MatrixXd D = block + (j + 1 < N ? 4.0 : 2.0) * rho * p.W;
    y[j] = -Ae;
    if (j > 0) {
      D -= O * S[j - 1].solve(O);
      y[j] -= O * S[j - 1].solve(y[j - 1]);
    }
    S[j].compute(D);
  }
  VectorXd x(N * M);
  for (int j = N - 1; j >= 0; --j) {
    VectorXd r = y[j];
    if (j + 1 < N) r -= O * x.segment((j + 1) * M, M);
    x.segment(j * M, M) = S[j].solve(r);
  }
  if (!(p.max_current > 0.0)) return x;
  VectorXd lo(N * M), hi(N * M);
  for (int j = 0; j < N; ++j) {
    for (int i = 0; i < M; ++i) {
      const double b = p.base[j][i];
      lo[j * M + i] = std::min(0.0, -p.max_current - b);
      hi[j * M + i] = std::max(0.0, p.max_current - b);
    }
  }
  auto project = [&](const VectorXd& v) { return v.cwiseMax(lo).cwiseMin(hi); };
  if ((x - project(x)).lpNorm<Eigen::Infinity>() == 0.0) return x;
  MatrixXd H = MatrixXd::Zero(N * M, N * M);
  VectorXd c(N * M);
  for (int j = 0; j < N; ++j) {
    H.block(j * M, j * M, M, M) = block + (j + 1 < N ? 4.0 : 2.0) * rho * p.W;
    if (j + 1 < N) {
      H.block(j * M, (j + 1) * M, M, M) = O;
      H.block((j + 1) * M, j * M, M, M) = O;
    }
    c.segment(j * M, M) = Ae;
  }
  // Accelerated projected gradient (FISTA) with step 1/L, L the largest eigenvalue of H.
  const double L = Eigen::SelfAdjointEigenSolver<MatrixXd>(H, Eigen::EigenvaluesOnly).eigenvalues().maxCoeff();
  VectorXd xk = project(x), yk = xk;
  double t = 1.0;
  for (int it = 0; it < p.max_iterations; ++it) {
    ++*iterations;
    const VectorXd next = project(yk - (H * yk + c) / L);
    const double t_next = 0.5 * (1.0 + std::sqrt(1.0 + 4.0 * t * t));
    yk = next + ((t - 1.0) / t_next) * (next - xk);
    const double moved = (next - xk).lpNorm<Eigen::Infinity>();
    xk = next;
    t = t_next;
    if (moved <= 1e-12 * std::max(1.0, p.max_current)) break;
  }
  return xk;
}

bool TrackingController::Start(const Model& nominal, const VectorXd& u0,
                               const std::vector<Eigen::Vector2d>& via, const TrackingOptions& options,
                               std::string* why, Status* status, const PlanCallback& callback) {
  *status = Status::kInvalidRequest;
  if (!options.IsValid(why)) return false;
  model_ = &nominal;
  options_ = options;
  via_ = via;
  plan_ = PlanPath(nominal, u0, via, options.plan, callback);
  if (!plan_.is_success()) {
    *status = plan_.status;
    *why = "the nominal plan: " + std::string(StatusName(plan_.status)) + ": " + plan_.message;
    return false;
  }
  working_ = std::make_unique<Model>(nominal);
  auto surface = std::make_shared<EstimatedSurface>(nominal.surface, *nominal.chart);
  surface_ = surface.get();
  working_->surface = std::move(surface);
  ws_ = std::make_unique<NewtonWorkspace>(*working_, options.plan.backend);
  data_ = std::make_unique<Data>(*working_);
  kkt_ = std::make_unique<KktSystem>(*working_, options.plan.backend);
  eq_ = EquilibriumResult();
  eq_.theta = VectorXd::Zero(nominal.num_dofs());
  have_jacobians_ = false;
  k_ = 0;
  u_ = u0;
  y_nominal_.clear();
  nominal_contact_.clear();
  x_.setZero();
  P_.setZero();
  jf_ = 0;
  filter_started_ = false;
  s_.setZero();
  Ps_.setZero();
  js_ = 0;
  normal_started_ = false;
  // The surface Jacobian along the plan, A^plan_k: the feedforward's first-order motion
  // where the plan was made (below).
  plan_A_.clear();
  plan_J_.clear();
  for (size_t k = 0; k < plan_.steps.size(); ++k) {
    if (!SimulateNominal(plan_.steps[k].currents, why)) {
      *status = Status::kNotConverged;
      return false;
    }
    u_ = plan_.steps[k].currents;
    plan_A_.push_back(J_.J_surface_u);
    if (options.task_space) plan_J_.push_back(J_);
  }
  k0_ = 0;
  offset_ = VectorXd::Zero(u0.size());
  sent_.assign(plan_.steps.size(), VectorXd());
  sent_[0] = u0;
  lambda_hat_ = plan_.steps[0].contact_force;
  tip_started_ = false;
  settle_pending_ = false;
  task_bias_.setZero();
  eq_ = EquilibriumResult();
  eq_.theta = VectorXd::Zero(nominal.num_dofs());
  have_jacobians_ = false;
  u_ = u0;
  if (!SimulateNominal(u0, why)) {
    *status = Status::kNotConverged;
    return false;
  }
  y_nominal_.push_back(eq_.surface_coords);
  nominal_contact_.push_back(eq_.in_contact);
  *status = Status::kOk;
  return true;
}

bool TrackingController::SimulateNominal(const VectorXd& u, std::string* why) {
  EquilibriumResult r;
  const VectorXd lambda = eq_.contacts.empty() ? VectorXd::Zero(working_->num_contacts()) : eq_.lambda();
  if (have_jacobians_) {
    // The first-order prediction from u_k, as the planner's re-solve.
    const VectorXd du = u - u_;
    VectorXd lam = lambda;
    for (size_t c = 0; c < J_.active.size(); ++c) {
      lam[J_.active[c]] = std::max(0.0, lam[J_.active[c]] + J_.dlambdas_du.row(c).dot(du));
    }
    r = SolveWithNewton(*working_, u, eq_.theta + J_.dtheta_du * du, lam, eq_options_, *ws_);
  }
  if (!r.is_success()) r = SolveWithNewton(*working_, u, eq_.theta, lambda, eq_options_, *ws_);
  if (!r.is_success()) {
    WarmStart warm{lambda.size() > 0 && lambda.maxCoeff() > 0.0, lambda};
    r = SolveWithIpopt(*working_, u, eq_.theta, eq_options_, warm);
  }
  if (!r.is_success()) {
    *why = "the nominal model's equilibrium at step " + std::to_string(k_ + 1) + ": " +
           StatusName(r.status) + " (" + r.message + ")";
    return false;
  }
  eq_ = std::move(r);
  std::string fail;
  have_jacobians_ = ComputeJacobians(*working_, u, eq_, *data_, *kkt_, &J_, &fail);
  if (!have_jacobians_) {
    *why = "the nominal model's Jacobians at step " + std::to_string(k_ + 1) + ": " + fail;
    return false;
  }
  return true;
}

void TrackingController::EstimateBias(const Vec3& measured_tip) {
  const int j = options_.compensate_delay ? std::max(0, k_ - options_.delay) : k_;
  // Only measurements taken on the path (the plan in contact there): the approach's bias
  // in free space is another.
  if (plan_.steps[j].via_index < 0) return;
  const Eigen::Vector2d z = model_->chart->Coordinates(measured_tip) - y_nominal_[j];
  const double r2 = std::max(1e-12, options_.measurement_noise * options_.measurement_noise);
  if (options_.estimate_normal) EstimateNormal(measured_tip, j);
  if (!filter_started_ || !options_.estimate_bias) {
    x_.setZero();
    x_.head<2>() = z;
    P_.setZero();
    P_.topLeftCorner<2, 2>() = r2 * Eigen::Matrix2d::Identity();
    const double g2 = options_.estimate_jacobian ? options_.jacobian_prior * options_.jacobian_prior : 0.0;
    P_.bottomRightCorner<4, 4>() = g2 * Eigen::Matrix4d::Identity();
    jf_ = j;
    filter_started_ = true;
    return;
  }
  // Propagate from jf_ to j over the nominal motions: b += G dy (F = [I, dy^T (x) I; 0, I]).
  const double qG = options_.estimate_jacobian ? options_.jacobian_walk : 0.0;
  for (int i = jf_; i < j; ++i) {
    const Eigen::Vector2d dy = y_nominal_[i + 1] - y_nominal_[i];
    Eigen::Matrix<double, 6, 6> F = Eigen::Matrix<double, 6, 6>::Identity();
    F.block<2, 2>(0, 2) = dy[0] * Eigen::Matrix2d::Identity();  // vec G = [G00 G10 G01 G11]
    F.block<2, 2>(0, 4) = dy[1] * Eigen::Matrix2d::Identity();
    x_ = F * x_;
    P_ = F * P_ * F.transpose();
    const double q = options_.bias_walk + options_.bias_walk_per_motion * dy.norm();
    P_.topLeftCorner<2, 2>() += q * q * Eigen::Matrix2d::Identity();
    P_.bottomRightCorner<4, 4>() += qG * qG * Eigen::Matrix4d::Identity();
  }
  jf_ = std::max(jf_, j);
  // Update with z = b + v.
  const Eigen::Matrix2d S = P_.topLeftCorner<2, 2>() + r2 * Eigen::Matrix2d::Identity();
  const Eigen::Matrix<double, 6, 2> K = P_.leftCols<2>() * S.inverse();
  x_ += K * (z - x_.head<2>());
  P_ -= K * P_.topRows<2>();
  P_ = 0.5 * (P_ + P_.transpose()).eval();
}

Eigen::Vector2d TrackingController::BiasNow() const {
  if (!filter_started_) return Eigen::Vector2d::Zero();
  Eigen::Vector2d b = x_.head<2>();
  const Eigen::Matrix2d G = Eigen::Map<const Eigen::Matrix2d>(x_.data() + 2);
  for (int i = jf_; i < k_; ++i) b += G * (y_nominal_[i + 1] - y_nominal_[i]);
  return b;
}

void TrackingController::EstimateNormal(const Vec3& measured_tip, int j) {
  // Only where the nominal tip is on its surface (then the true tip is taken to be on its).
  if (!nominal_contact_[j]) return;
  const double z = -model_->surface->Value(measured_tip);
  const Eigen::Vector2d y = model_->chart->Coordinates(measured_tip);
  const double r2 = std::max(1e-12, options_.measurement_noise * options_.measurement_noise);
  if (!normal_started_) {
    s_ = Eigen::Vector3d(z, 0.0, 0.0);
    Ps_ = Eigen::Vector3d(r2, options_.tilt_prior * options_.tilt_prior, options_.tilt_prior * options_.tilt_prior)
              .asDiagonal();
    y_ref_ = y;
    js_ = j;
    normal_started_ = true;
    return;
  }
  const double q = options_.bias_walk * std::max(0, j - js_);
  Ps_(0, 0) += q * q;
  js_ = std::max(js_, j);
  const Eigen::Vector3d H(1.0, y[0] - y_ref_[0], y[1] - y_ref_[1]);
  const double S = H.dot(Ps_ * H) + r2;
  const Eigen::Vector3d K = Ps_ * H / S;
  s_ += K * (z - H.dot(s_));
  Ps_ -= K * (H.transpose() * Ps_);
}

double TrackingController::NormalOffset(const Eigen::Vector2d& y) const {
  if (!normal_started_) return 0.0;
  return s_[0] + s_.tail<2>().dot(y - y_ref_);
}

double TrackingController::NormalStiffness() const {
  // k_n = 1 / (n^T J_k K^-1 J_k^T n): the force that pressing the tip a metre into the
  // surface costs the joints' stiffness (the planner's force scale, planner.h).
  const VectorXd v = J_.J_tip_theta.transpose() * working_->surface->FreeNormal(eq_.tip);
  double compliance = 0.0;
  for (int j = 0; j < model_->num_joints(); ++j) {
    compliance += v.segment<3>(3 * j).cwiseAbs2().cwiseQuotient(model_->stiffness[j]).sum();
  }
  return compliance > 0.0 ? 1.0 / compliance : 0.0;
}

Eigen::Vector2d TrackingController::PathError(const Eigen::Vector2d& estimate, const PlanStep& now) const {
  const Eigen::Vector2d to_plan = now.surface - estimate;
  const int i = now.via_index;
  if (i <= 0 || i >= static_cast<int>(via_.size())) return to_plan;
  // The nearest point of the segments around via point i (not the whole polyline: a
  // closed path passes near itself).
  Eigen::Vector2d best = via_[i];
  double best_d = (estimate - best).norm();
  Eigen::Vector2d tangent = (via_[i] - via_[i - 1]).normalized();
  for (int s = std::max(1, i - 1); s <= std::min(i + 1, static_cast<int>(via_.size()) - 1); ++s) {
    const Eigen::Vector2d a = via_[s - 1], d = via_[s] - a;
    const double len2 = d.squaredNorm();
    if (!(len2 > 0.0)) continue;
    const double t = std::clamp((estimate - a).dot(d) / len2, 0.0, 1.0);
    const Eigen::Vector2d q = a + t * d;
    if ((estimate - q).norm() < best_d) {
      best_d = (estimate - q).norm();
      best = q;
      tangent = d.normalized();
    }
  }
  // Across the path in full; along it (the plan's timing) by a share.
  const Eigen::Vector2d across = (best - estimate) - tangent.dot(best - estimate) * tangent;
  return across + options_.along_share * tangent.dot(to_plan) * tangent;
}

VectorXd TrackingController::OneStepCorrection(const Eigen::Vector2d& e, const VectorXd& base,
                                               const VectorXd& du_ff, double lambda_hat, double k_n) {
  const double sigma = options_.max_correction > 0.0 ? options_.max_correction : options_.plan.step;
  const Eigen::Matrix2d G = Eigen::Map<const Eigen::Matrix2d>(x_.data() + 2);
  Eigen::Vector2d dy = options_.gain * e;
  if (dy.norm() > sigma) dy *= sigma / dy.norm();
  // The nominal task's target: (I + G) A du = dy.
  const Eigen::Matrix2d IG = Eigen::Matrix2d::Identity() + G;
  if (std::abs(IG.determinant()) > 0.25) dy = IG.lu().solve(dy).eval();
  const int M = static_cast<int>(u_.size());
  VectorXd du = VectorXd::Zero(M);
  std::string why;
  const bool force = J_.contact_active && J_.dlambda_du.squaredNorm() > 0.0;
  PrepareUpdate(J_, options_.plan.gamma, &update_ws_);
  // The force row on dlambda/du du^fb: towards the floor at the rate (the feedforward's own
  // change counted), else no change.
  UpdateTerms terms;
  if (force && !(options_.press_margin > 0.0)) {
    terms.dlambda_min = terms.dlambda_max = 0.0;  // slide without pressing harder
  } else if (force) {
    // Two floors: the estimated true force above k_n press_margin, and the nominal model's
    // own above the planner's half a step of press (k_n sigma / 2), so that the model the
    // loop linearises stays on its surface.
    const double dl_ff = J_.dlambda_du.dot(du_ff);
    const double need = k_n * std::max(options_.press_margin, 0.5 * options_.plan.step) - lambda_hat;
    double d = 0.0;
    if (need > dl_ff) {
      const double rate = options_.press_rate * k_n * options_.plan.step;
      d = std::max(dl_ff, std::min(need, rate)) - dl_ff;
    }
    terms.dlambda_min = terms.dlambda_max = d;
  }
  for (int attempt = 0; attempt < 6; ++attempt, dy *= 0.5) {
    if (force && SolveUpdate(J_.J_surface_u, J_, dy, base, options_.plan, terms, update_ws_, &du, &why)) return du;
    if (SolveUpdate(J_.J_surface_u, J_, dy, base, options_.plan, UpdateTerms(), update_ws_, &du, &why)) return du;
  }
  return VectorXd::Zero(M);
}

VectorXd TrackingController::HorizonCorrection(const Eigen::Vector2d& e) {
  HorizonProblem p;
  p.A = J_.J_surface_u;
  p.W = UpdateMetric(J_, options_.plan.gamma);
  if (J_.contact_active) p.force_row = J_.dlambda_du;
  p.force_weight = 1.0;
  p.error = options_.gain * e;
  const VectorXd held = u_ - plan_.steps[k_].currents;  // C_k
  const int last = num_steps();
  for (int j = 1; j <= options_.horizon; ++j) {
    p.base.push_back(plan_.steps[std::min(k_ + j, last)].currents + held);
  }
  p.max_current = options_.plan.max_current;
  p.smoothing = options_.horizon_smoothing;
  p.max_iterations = options_.horizon_iterations;
  int iterations = 0;
  const VectorXd D = SolveHorizon(p, &iterations);
  return D.head(u_.size());
}

bool TrackingController::Update(const Vec3* measured_tip, ControlOutput* out, std::string* why) {
  if (model_ == nullptr) {
    *why = "the controller has not started";
    return false;
  }
  if (done()) {
    *why = "the run is over: all " + std::to_string(num_steps()) + " steps were sent";
    return false;
  }
  if (measured_tip && !measured_tip->allFinite()) {
    *why = "the measured tip must be 3 finite numbers (m)";
    return false;
  }
  if (options_.task_space || k0_ > 0) return UpdateTaskSpace(measured_tip, out);
  const auto t0 = Clock::now();
  if (measured_tip) EstimateBias(*measured_tip);
  if (options_.estimate_normal && normal_started_) {
    // The working model's surface follows the estimate, by at most half a step a step.
    const double half = 0.5 * options_.plan.step;
    const double offset = surface_->offset() + std::clamp(s_[0] - surface_->offset(), -half, half);
    surface_->Set(offset, s_.tail<2>(), y_ref_);
  }
  const Eigen::Vector2d b_now = BiasNow();
  const Eigen::Vector2d estimate = y_nominal_[k_] + b_now;
  const PlanStep& now = plan_.steps[k_];
  const PlanStep& next = plan_.steps[k_ + 1];
  const double k_n = eq_.in_contact && J_.contact_active ? NormalStiffness() : 0.0;
  const double delta = NormalOffset(estimate);
  // The working model is on the estimated surface: its force is the estimate of the true one.
  const double lambda_hat = eq_.in_contact ? eq_.contact_force : 0.0;
  const Eigen::Matrix2d G = Eigen::Map<const Eigen::Matrix2d>(x_.data() + 2);
  VectorXd u_next;
  bool feedback = false;
  if (options_.open_loop) {
    u_next = next.currents;
  } else {
    const VectorXd du_ff = next.currents - now.currents;
    VectorXd du_fb = VectorXd::Zero(u_.size());
    feedback = now.via_index >= 0 && filter_started_ && options_.gain > 0.0;
    if (feedback) {
      // The tip predicted after the feedforward, relative to the plan's point, so that an
      // exact model feeds nothing back.
      const Eigen::Vector2d predicted = next.surface + (estimate - now.surface) +
                                        ((Eigen::Matrix2d::Identity() + G) * J_.J_surface_u - plan_A_[k_]) * du_ff;
      // Before the plan reaches via point 0 (its slide from where the approach landed) the
      // loop only presses: the path is measured from there on.
      Eigen::Vector2d e;
      if (options_.estimate_jacobian) {
        e = PathError(predicted, next) - PathError(next.surface, next);
      } else {
        // The same at G = 0 read at step k: the plan's own error there, and the
        // feedforward's motion from u_k, not from where the plan made it.
        e = PathError(estimate, now) - PathError(now.surface, now) +
            (plan_A_[k_] - J_.J_surface_u) * du_ff / std::max(options_.gain, 1e-3);
      }
      if (options_.press_only_before_path && k_ + 1 < plan_.first_path_step) e.setZero();
      du_fb = options_.horizon > 0 ? HorizonCorrection(e) : OneStepCorrection(e, u_ + du_ff, du_ff, lambda_hat, k_n);
    }
    u_next = ClampCurrents(u_ + du_ff + du_fb, options_.plan.max_current);
  }
  out->update_seconds = Seconds(t0);
  const auto t1 = Clock::now();
  // The correction must keep the controller's model on its surface where the plan is on
  // it: a model tip that lifts off reads its free-space position as the estimate's
  // baseline, and the bias filter absorbs the jump (the estimate runs away); so does a
  // model that snaps to another branch (its tip moves more than 3 sigma: the plan moves it
  // by sigma, a correction by at most max_correction). Such a correction is halved until
  // the model stays in contact and on its branch (then dropped).
  if (feedback && next.in_contact && options_.keep_model_contact) {
    const EquilibriumResult eq_k = eq_;
    const Jacobians J_k = J_;
    const VectorXd du_fb = u_next - (u_ + (next.currents - now.currents));
    // Then the correction held so far, C = u_k - u^plan_k, is halved and dropped (back to
    // the plan's currents, where the model is on the plan's branch).
    const VectorXd held = u_ - now.currents;
    const double shares[] = {0.5, 0.25, 0.0, 0.0, 0.0};
    const double held_shares[] = {1.0, 1.0, 1.0, 0.5, 0.0};
    for (int attempt = 0;; ++attempt) {
      const bool solved = SimulateNominal(u_next, why);
      if (solved && eq_.in_contact && (eq_.surface_coords - eq_k.surface_coords).norm() <= 3.0 * options_.plan.step) break;
      if (attempt == 5) {
        if (!solved) return false;
        break;
      }
      eq_ = eq_k;
      J_ = J_k;
      have_jacobians_ = true;
      u_next = ClampCurrents(next.currents + held_shares[attempt] * held + shares[attempt] * du_fb,
                             options_.plan.max_current);
      ++out->corrections_shortened;
    }
  } else if (!SimulateNominal(u_next, why)) {
    return false;
  }
  out->nominal_seconds = Seconds(t1);
  u_ = u_next;
  ++k_;
  sent_[k_] = u_;
  y_nominal_.push_back(eq_.surface_coords);
  nominal_contact_.push_back(eq_.in_contact);
  out->currents = u_;
  out->step = k_;
  out->desired = next.surface;
  out->estimate = estimate;
  out->bias = b_now;
  out->jacobian_correction = G;
  out->normal_offset = delta;
  out->estimated_force = lambda_hat;
  out->force_floor = k_n * options_.press_margin;
  out->via_index = next.via_index;
  out->feedback = feedback;
  return true;
}

bool TrackingController::CanStartOnPath(const char* what, std::string* why) const {
  if (model_ == nullptr) {
    *why = "the controller has not started";
    return false;
  }
  if (!options_.task_space && !options_.open_loop) {
    *why = std::string(what) + " needs the task-space law (task_space) or the open loop";
    return false;
  }
  if (plan_.first_path_step < 0) {
    *why = "the nominal plan never reaches via point 0";
    return false;
  }
  return true;
}

bool TrackingController::StartOnPath(const VectorXd& u_on_path, std::string* why) {
  if (!CanStartOnPath("a start on the path (the settle)", why)) return false;
  if (k_ != k0_ || u_on_path.size() != u_.size() || !u_on_path.allFinite()) {
    *why = k_ != k0_ ? "the run has begun: StartOnPath comes before the first Update"
                     : "the currents on the path must be " + std::to_string(u_.size()) + " finite numbers (A)";
    return false;
  }
  k0_ = k_ = plan_.first_path_step;
  offset_ = u_on_path - plan_.steps[k_].currents;
  lambda_hat_ = plan_.steps[k_].contact_force;
  u_ = u_on_path;
  sent_[k_] = u_;
  tip_started_ = false;
  settle_pending_ = false;
  task_bias_.setZero();
  return true;
}

Eigen::Vector2d TrackingController::PlanMotion(int i) const {
  // The plan's own motion (exact where the increments are the plan's) and, at first order,
  // what the increments sent add to it.
  const VectorXd extra = (sent_[i + 1] - sent_[i]) - (plan_.steps[i + 1].currents - plan_.steps[i].currents);
  return (plan_.steps[i + 1].surface - plan_.steps[i].surface) + plan_A_[i] * extra;
}

Eigen::Matrix2d TrackingController::TipJacobianCorrection() const {
  return Eigen::Map<const Eigen::Matrix2d>(yt_.data() + 2);
}

void TrackingController::FilterTip(const Vec3& measured_tip, int j) {
  const Eigen::Vector2d z = model_->chart->Coordinates(measured_tip);
  const double r2 = std::max(1e-12, options_.measurement_noise * options_.measurement_noise);
  if (!tip_started_ || !options_.estimate_bias) {
    const Eigen::Matrix2d G = tip_started_ ? TipJacobianCorrection() : Eigen::Matrix2d::Zero();
    yt_.head<2>() = z;
    Eigen::Map<Eigen::Matrix2d>(yt_.data() + 2) = G;
    Pt_.setZero();
    Pt_.topLeftCorner<2, 2>() = r2 * Eigen::Matrix2d::Identity();
    const double g2 = options_.estimate_jacobian ? options_.jacobian_prior * options_.jacobian_prior : 0.0;
    Pt_.bottomRightCorner<4, 4>() = g2 * Eigen::Matrix4d::Identity();
    jt_ = j;
    tip_started_ = true;
    last_z_ = z;
    last_zj_ = j;
    return;
  }
  // stick_share: the measured motion since the last measurement against the predicted one.
  // A tip that sticks (friction) did not move because it was held, not because the model
  // moves it less: its correction goes to the tip alone, not to G (which would wind up
  // towards -I, and the feedback through (I + G)^-1 with it).
  Eigen::Vector2d predicted = Eigen::Vector2d::Zero();
  for (int i = std::max(jt_, last_zj_); i < j; ++i) predicted += PlanMotion(i);
  const bool stuck = options_.estimate_jacobian && options_.stick_share > 0.0 && last_zj_ >= jt_ &&
                     predicted.norm() > 3.0 * std::sqrt(r2) &&
                     (z - last_z_).norm() < options_.stick_share * predicted.norm();
  for (; jt_ < j; ++jt_) PropagateTip(PlanMotion(jt_));
  if (stuck) {
    Pt_.block<2, 4>(0, 2).setZero();
    Pt_.block<4, 2>(2, 0).setZero();
  }
  CorrectTip(z);
  last_z_ = z;
  last_zj_ = j;
}

void TrackingController::PropagateTip(const Eigen::Vector2d& dy) {
  // y += (I + G) dy (F = [I, dy^T (x) I; 0, I]).
  const double qG = options_.estimate_jacobian ? options_.jacobian_walk : 0.0;
  Eigen::Matrix<double, 6, 6> F = Eigen::Matrix<double, 6, 6>::Identity();
  F.block<2, 2>(0, 2) = dy[0] * Eigen::Matrix2d::Identity();  // vec G = [G00 G10 G01 G11]
  F.block<2, 2>(0, 4) = dy[1] * Eigen::Matrix2d::Identity();
  yt_.head<2>() += dy;
  yt_ = F * yt_;
  Pt_ = F * Pt_ * F.transpose();
  const double q = options_.bias_walk + options_.bias_walk_per_motion * dy.norm();
  Pt_.topLeftCorner<2, 2>() += q * q * Eigen::Matrix2d::Identity();
  Pt_.bottomRightCorner<4, 4>() += qG * qG * Eigen::Matrix4d::Identity();
}

void TrackingController::CorrectTip(const Eigen::Vector2d& z) {
  const double r2 = std::max(1e-12, options_.measurement_noise * options_.measurement_noise);
  const Eigen::Matrix2d S = Pt_.topLeftCorner<2, 2>() + r2 * Eigen::Matrix2d::Identity();
  const Eigen::Matrix<double, 6, 2> K = Pt_.leftCols<2>() * S.inverse();
  yt_ += K * (z - yt_.head<2>());
  Pt_ -= K * Pt_.topRows<2>();
  Pt_ = 0.5 * (Pt_ + Pt_.transpose()).eval();
}

VectorXd TrackingController::TaskCorrection(int k, Eigen::Vector2d dy, const VectorXd& base, double dlambda) {
  // eq. (12) on the plan's Jacobians at step k, the nominal task's target (I + G) A du = dy,
  // dlambda/du du = 0 (slide without pressing harder) where the plan is in contact.
  const Jacobians& J = plan_J_[k];
  const Eigen::Matrix2d IG = Eigen::Matrix2d::Identity() + TipJacobianCorrection();
  const double sigma = options_.max_correction > 0.0 ? options_.max_correction : options_.plan.step;
  if (dy.norm() > sigma) dy *= sigma / dy.norm();
  if (std::abs(IG.determinant()) > 0.25) dy = IG.lu().solve(dy).eval();
  PrepareUpdate(J, options_.plan.gamma, &update_ws_);
  UpdateTerms terms;
  const bool force = J.contact_active && J.dlambda_du.squaredNorm() > 0.0;
  if (force) terms.dlambda_min = terms.dlambda_max = dlambda;
  std::string fail;
  VectorXd du = VectorXd::Zero(u_.size());
  for (int attempt = 0; attempt < 6; ++attempt, dy *= 0.5) {
    if (force && SolveUpdate(J.J_surface_u, J, dy, base, options_.plan, terms, update_ws_, &du, &fail)) return du;
    if (SolveUpdate(J.J_surface_u, J, dy, base, options_.plan, UpdateTerms(), update_ws_, &du, &fail)) return du;
  }
  return VectorXd::Zero(u_.size());
}

bool TrackingController::Settle(const Vec3& measured_tip, VectorXd* currents, std::string* why) {
  if (k0_ == 0 || k_ != k0_ || plan_J_.empty()) {
    *why = "the settle comes after StartOnPath (task-space law) and before the first Update";
    return false;
  }
  if (!measured_tip.allFinite()) {
    *why = "the measured tip must be 3 finite numbers (m)";
    return false;
  }
  const Eigen::Vector2d z = model_->chart->Coordinates(measured_tip);
  if (!tip_started_) {
    FilterTip(measured_tip, k_);
  } else {
    // The last settle step's motion, at first order on the plan's Jacobians at k.
    PropagateTip(plan_A_[k_] * (u_ - settle_from_));
    CorrectTip(z);
  }
  const VectorXd du = TaskCorrection(k_, kSettleGain * (via_[0] - yt_.head<2>()), u_);
  settle_from_ = u_;
  settle_pending_ = true;
  u_ = ClampCurrents(u_ + du, options_.plan.max_current);
  sent_[k_] = u_;
  offset_ = u_ - plan_.steps[k_].currents;
  *currents = u_;
  return true;
}

bool TrackingController::UpdateTaskSpace(const Vec3* measured_tip, ControlOutput* out) {
  const auto t0 = Clock::now();
  if (settle_pending_) {
    PropagateTip(plan_A_[k_] * (u_ - settle_from_));
    settle_pending_ = false;
  }
  const int j = options_.compensate_delay ? std::max(k0_, k_ - options_.delay) : k_;
  // Only measurements taken on the path: the approach's tip is in free space.
  if (measured_tip && plan_.steps[j].via_index >= 0) FilterTip(*measured_tip, j);
  const PlanStep& now = plan_.steps[k_];
  const PlanStep& next = plan_.steps[k_ + 1];
  Eigen::Vector2d estimate = now.surface;
  const Eigen::Matrix2d IG = Eigen::Matrix2d::Identity() + (tip_started_ ? TipJacobianCorrection() : Eigen::Matrix2d::Zero());
  if (tip_started_) {
    estimate = yt_.head<2>();
    for (int i = jt_; i < k_; ++i) estimate += IG * PlanMotion(i);
  }
  const VectorXd du_ff = next.currents - now.currents;
  VectorXd u_next;
  bool feedback = false;
  if (options_.open_loop) {
    u_next = next.currents + offset_;
  } else {
    VectorXd du_fb = VectorXd::Zero(u_.size());
    feedback = now.via_index >= 0 && tip_started_ && options_.gain > 0.0;
    if (feedback) {
      // The plan's motion from the estimate (no feedback on an exact model), corrected.
      const Eigen::Vector2d predicted = estimate + IG * (next.surface - now.surface);
      // hold_force: press by what the feedforward would take below the start's force.
      const double floor = plan_.steps[k0_].contact_force;
      const double dl_ff = plan_J_[k_].dlambda_du.dot(du_ff);
      const double dl = options_.hold_force ? std::max(0.0, floor - lambda_hat_ - dl_ff) : 0.0;
      du_fb = TaskCorrection(k_, options_.gain * (PathError(predicted, next) - PathError(next.surface, next)), u_ + du_ff, dl);
    }
    if (plan_J_.size() > static_cast<size_t>(k_)) lambda_hat_ += plan_J_[k_].dlambda_du.dot(du_ff + du_fb);
    u_next = ClampCurrents(u_ + du_ff + du_fb, options_.plan.max_current);
  }
  out->update_seconds = Seconds(t0);
  out->nominal_seconds = 0.0;
  u_ = u_next;
  ++k_;
  sent_[k_] = u_;
  task_bias_ = estimate - now.surface;
  out->currents = u_;
  out->step = k_;
  out->desired = next.surface;
  out->estimate = estimate;
  out->bias = task_bias_;
  out->jacobian_correction = IG - Eigen::Matrix2d::Identity();
  out->normal_offset = 0.0;
  out->estimated_force = now.contact_force;
  out->force_floor = 0.0;
  out->via_index = next.via_index;
  out->feedback = feedback;
  return true;
}

}  // namespace cathplan
