#include "calibration/calibrate.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <random>
#include <sstream>

#include <Eigen/Cholesky>
#include <Eigen/QR>
#include <Eigen/SVD>
#include <ceres/ceres.h>

#include "kkt/kkt_system.h"
#include "kkt/solve.h"

namespace cathplan {
namespace {

using RowMajor = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

std::string ObsName(const std::vector<TipObservation>& obs, int i) {
  std::string s = "observation " + std::to_string(i);
  if (obs[i].line > 0) s += " (line " + std::to_string(obs[i].line) + ")";
  return s;
}

// dx/dp at one equilibrium by the implicit function theorem (calibration/parameters.h).
bool TipDerivative(const CalibrationParameters& params, const Model& model, const VectorXd& p,
                   const VectorXd& u, const EquilibriumResult& eq, Data& data, KktSystem& kkt,
                   MatrixXd* dx, std::string* why) {
  const int N = model.num_dofs();
  ForwardKinematics(model, eq.theta, data);
  const VectorXd lambda = eq.contacts.size() == static_cast<size_t>(model.num_contacts())
                              ? eq.lambda()
                              : VectorXd::Zero(model.num_contacts());
  const std::vector<int> active = IndependentContacts(model, data, eq.active_contacts());
  const int a = static_cast<int>(active.size());
  ComputeLagrangianLoads(model, u, lambda, data);
  if (!kkt.Factorize(model, data, active)) {
    *why = "singular KKT matrix at the equilibrium: its parameter derivatives do not exist";
    return false;
  }
  MatrixXd dgrad, dh, dtip;
  params.PartialDerivatives(model, p, u, lambda, active, data, &dgrad, &dh, &dtip);
  MatrixXd rhs(N + a, params.size());
  rhs.topRows(N) = -dgrad;
  rhs.bottomRows(a) = -dh;
  MatrixXd sol;
  kkt.Solve(rhs, &sol);
  MatrixXd J(3, N);
  TipJacobian(model, data, J);
  *dx = J * sol.topRows(N) + dtip;
  if (!dx->allFinite()) {
    *why = "the KKT solve produced non-finite parameter derivatives";
    return false;
  }
  return true;
}

double Weight(const std::string& loss, double a, double s) {
  if (loss == "huber") return s <= a * a ? 1.0 : a / std::sqrt(s);
  if (loss == "cauchy") return 1.0 / (1.0 + s / (a * a));
  return 1.0;
}

// Caches the simulation of the last parameter vector Ceres asked for: every residual
// block of one evaluation shares it (the observations are one sequence).
class SimulationCache {
 public:
  SimulationCache(const CalibrationParameters& params, const std::vector<TipObservation>& obs,
                  const EquilibriumOptions& options, const VectorXd& full, const std::vector<int>& free)
      : params_(params), obs_(obs), options_(options), full_(full), free_(free) {}
  /// The full parameter vector of the free ones in `p`.
  VectorXd Full(const double* p) const {
    VectorXd full = full_;
    for (size_t k = 0; k < free_.size(); ++k) full[free_[k]] = p[k];
    return full;
  }
  const std::vector<int>& free() const { return free_; }
  bool Ensure(const double* p) {
    const VectorXd pv = Full(p);
    if (valid_ && pv == p_) return ok_;
    p_ = pv;
    valid_ = true;
    std::string why;
    ok_ = Simulate(params_, p_, obs_, true, options_, &sim_, &why);
    return ok_;
  }
  const Simulation& sim() const { return sim_; }

 private:
  const CalibrationParameters& params_;
  const std::vector<TipObservation>& obs_;
  const EquilibriumOptions& options_;
  VectorXd full_;
  std::vector<int> free_;
  VectorXd p_;
  bool valid_ = false, ok_ = false;
  Simulation sim_;
};

class ObservationCost : public ceres::CostFunction {
 public:
  ObservationCost(SimulationCache* cache, int index, const TipObservation& obs)
      : cache_(cache), index_(index), P_(static_cast<int>(cache->free().size())), obs_(obs) {
    set_num_residuals(3);
    mutable_parameter_block_sizes()->push_back(P_);
  }
  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    if (!cache_->Ensure(parameters[0])) return false;
    const Simulation& s = cache_->sim();
    Eigen::Map<Vec3> r(residuals);
    r = (s.tips[index_] - obs_.tip) / obs_.sigma;
    if (jacobians && jacobians[0]) {
      Eigen::Map<RowMajor> J(jacobians[0], 3, P_);
      for (int k = 0; k < P_; ++k) J.col(k) = s.dtip_dp[index_].col(cache_->free()[k]) / obs_.sigma;
    }
    return true;
  }

 private:
  SimulationCache* cache_;
  int index_, P_;
  const TipObservation& obs_;
};

class PriorCost : public ceres::CostFunction {
 public:
  PriorCost(const CalibrationParameters& params, const SimulationCache& cache)
      : params_(params), cache_(cache) {
    set_num_residuals(params.num_prior_residuals());
    mutable_parameter_block_sizes()->push_back(static_cast<int>(cache.free().size()));
  }
  bool Evaluate(double const* const* parameters, double* residuals, double** jacobians) const override {
    VectorXd r;
    MatrixXd J;
    params_.PriorResiduals(cache_.Full(parameters[0]), &r, &J);
    Eigen::Map<VectorXd> rv(residuals, r.size());
    rv = r;
    if (jacobians && jacobians[0]) {
      const std::vector<int>& free = cache_.free();
      Eigen::Map<RowMajor> Jm(jacobians[0], J.rows(), free.size());
      for (size_t k = 0; k < free.size(); ++k) Jm.col(k) = J.col(free[k]);
    }
    return true;
  }

 private:
  const CalibrationParameters& params_;
  const SimulationCache& cache_;
};

// Stacks the observations' rows (over sigma) and, `with_prior`, the prior's, in parameter
// scales. The rank test sees the observations' rows alone (what the data determine); the
// covariance sees both (the fit's).
MatrixXd ScaledJacobian(const CalibrationParameters& params, const Simulation& sim,
                        const std::vector<TipObservation>& obs, const std::vector<bool>& use,
                        bool with_prior = true) {
  const int P = params.size();
  int rows = with_prior ? params.num_prior_residuals() : 0;
  for (size_t i = 0; i < obs.size(); ++i) rows += use[i] ? 3 : 0;
  MatrixXd J(rows, P);
  int r = 0;
  for (size_t i = 0; i < obs.size(); ++i) {
    if (!use[i]) continue;
    J.middleRows(r, 3) = sim.dtip_dp[i] / obs[i].sigma;
    r += 3;
  }
  if (with_prior && params.num_prior_residuals() > 0) {
    VectorXd pr;
    MatrixXd Jp;
    params.PriorResiduals(params.initial(), &pr, &Jp);
    J.bottomRows(Jp.rows()) = Jp;
  }
  for (int j = 0; j < P; ++j) J.col(j) *= params.info()[j].scale;
  return J;
}

void Stats(const std::vector<Vec3>& r, double* rms, double* max) {
  double s = 0.0;
  *max = 0.0;
  for (const Vec3& v : r) {
    s += v.squaredNorm();
    *max = std::max(*max, v.norm());
  }
  *rms = r.empty() ? 0.0 : std::sqrt(s / (3.0 * r.size()));
}

}  // namespace

std::vector<std::string> DefaultCalibrationGroups(const Model& model) {
  std::vector<std::string> groups = {"rest-curvature", "stiffness"};
  if (model.has_surface()) groups.push_back("surface");
  return groups;
}

std::vector<std::string> SplitGroups(const std::string& comma_separated, const Model& model) {
  std::vector<std::string> groups;
  std::istringstream in(comma_separated);
  std::string g;
  while (std::getline(in, g, ',')) {
    if (!g.empty()) groups.push_back(g);
  }
  return groups.empty() ? DefaultCalibrationGroups(model) : groups;
}

bool ParseObservationsCsv(const std::string& text, int num_currents, const std::string& name,
                          std::vector<TipObservation>* out, std::string* why) {
  out->clear();
  std::istringstream in(text);
  std::string line;
  int line_no = 0;
  bool header = false;
  const size_t want = num_currents + 3;
  while (std::getline(in, line)) {
    ++line_no;
    if (line.find_first_not_of(" \t\r") == std::string::npos || line[0] == '#') continue;
    if (!header) {  // the header line
      header = true;
      continue;
    }
    const std::string where = name + ":" + std::to_string(line_no) + ": ";
    std::vector<double> values;
    std::istringstream ls(line);
    std::string field;
    while (std::getline(ls, field, ',')) {
      try {
        size_t pos;
        const double v = std::stod(field, &pos);
        if (field.find_first_not_of(" \t\r", pos) != std::string::npos) throw std::invalid_argument("");
        if (!std::isfinite(v)) throw std::invalid_argument("");
        values.push_back(v);
      } catch (const std::exception&) {
        *why = where + "'" + field + "' is not a finite number";
        return false;
      }
    }
    if (values.size() != want && values.size() != want + 1) {
      *why = where + "expected " + std::to_string(num_currents) + " currents, x,y,z and an optional sigma (" +
             std::to_string(want) + " or " + std::to_string(want + 1) + " numbers), got " +
             std::to_string(values.size());
      return false;
    }
    TipObservation o;
    o.u = Eigen::Map<VectorXd>(values.data(), num_currents);
    o.tip = Vec3(values[num_currents], values[num_currents + 1], values[num_currents + 2]);
    if (values.size() == want + 1) {
      o.sigma = values.back();
      if (!(o.sigma > 0.0)) {
        *why = where + "sigma must be > 0 (m)";
        return false;
      }
    }
    o.line = line_no;
    out->push_back(o);
  }
  if (!header) {
    *why = name + ": empty (expected a header line, then one observation a line)";
    return false;
  }
  if (out->empty()) {
    *why = name + ": no observations after the header line";
    return false;
  }
  return true;
}

bool Simulate(const CalibrationParameters& params, const VectorXd& p,
              const std::vector<TipObservation>& obs, bool derivatives,
              const EquilibriumOptions& options, Simulation* out, std::string* why) {
  Model model;
  params.Apply(p, &model);
  Data data(model);
  KktSystem kkt(model);
  out->equilibria.resize(obs.size());
  out->tips.resize(obs.size());
  out->in_contact.resize(obs.size());
  out->dtip_dp.resize(derivatives ? obs.size() : 0);
  VectorXd theta = VectorXd::Zero(model.num_dofs()), lambda;
  for (size_t i = 0; i < obs.size(); ++i) {
    EquilibriumResult& eq = out->equilibria[i];
    eq = SolveEquilibrium(model, obs[i].u, theta, options, lambda);
    if (!eq.is_success()) {
      *why = ObsName(obs, static_cast<int>(i)) + ": " + StatusName(eq.status) + ": " + eq.message;
      return false;
    }
    out->tips[i] = eq.tip;
    out->in_contact[i] = !eq.active_contacts().empty();
    if (derivatives &&
        !TipDerivative(params, model, p, obs[i].u, eq, data, kkt, &out->dtip_dp[i], why)) {
      *why = ObsName(obs, static_cast<int>(i)) + ": " + *why;
      return false;
    }
    theta = eq.theta;
    lambda = eq.lambda();
  }
  return true;
}

bool CalibrationOptions::IsValid(std::string* why) const {
  if (!(noise > 0.0) || !std::isfinite(noise)) {
    *why = "--noise must be a number > 0 (m)";
    return false;
  }
  if (loss != "huber" && loss != "cauchy" && loss != "none") {
    *why = "--loss must be huber, cauchy or none, got '" + loss + "'";
    return false;
  }
  if (!(loss_scale > 0.0)) {
    *why = "the loss scale must be > 0";
    return false;
  }
  return equilibrium.IsValid(why);
}

void RankTest(const MatrixXd& J_scaled, const std::vector<ParameterInfo>& info, double tolerance,
              std::vector<bool>* identifiable, std::vector<v1::UnidentifiableDirection>* directions) {
  const int P = static_cast<int>(J_scaled.cols());
  identifiable->assign(P, false);
  directions->clear();
  if (P == 0) return;
  // Unit columns. A column stays zero when the data do not see that parameter: when a
  // typical change of it (its scale) moves all the observed tips together (rss) by less
  // than a hundredth of their noise, its standard error would be over a hundred typical
  // changes (and a surface's tangential motion, zero in exact arithmetic, is not read
  // from a mesh's rounding errors).
  constexpr double kMinColumnNorm = 1e-2;
  VectorXd norms = J_scaled.colwise().norm().transpose();
  const double max_norm = norms.maxCoeff();
  MatrixXd Jn = J_scaled;
  for (int j = 0; j < P; ++j) {
    if (norms[j] > std::max(kMinColumnNorm, 1e-12 * max_norm)) {
      Jn.col(j) /= norms[j];
    } else {
      Jn.col(j).setZero();
    }
  }
  // The rank from the singular values (as many parameters held as directions named); the
  // column-pivoted QR chooses which parameters carry it.
  Eigen::JacobiSVD<MatrixXd> svd(Jn, Eigen::ComputeFullV);
  const VectorXd sv = svd.singularValues();
  const double smax = sv.size() ? sv[0] : 0.0;
  int rank = 0;
  for (int k = 0; k < sv.size(); ++k) rank += smax > 0.0 && sv[k] > tolerance * smax;
  Eigen::ColPivHouseholderQR<MatrixXd> qr(Jn);
  for (int k = 0; k < rank; ++k) (*identifiable)[qr.colsPermutation().indices()[k]] = true;
  // The null directions, named.
  for (int k = 0; k < P; ++k) {
    const double s = k < sv.size() ? sv[k] : 0.0;
    if (s > tolerance * smax && smax > 0.0) continue;
    const VectorXd v = svd.matrixV().col(k);
    std::vector<int> order(P);
    for (int j = 0; j < P; ++j) order[j] = j;
    std::sort(order.begin(), order.end(), [&](int x, int y) { return std::abs(v[x]) > std::abs(v[y]); });
    const double sign = v[order[0]] < 0 ? -1.0 : 1.0;
    v1::UnidentifiableDirection d;
    std::ostringstream text;
    text.precision(2);
    for (int j : order) {
      if (std::abs(v[j]) < 0.05) break;
      d.add_parameters(info[j].name);
      d.add_weights(sign * v[j]);
      text << (d.parameters_size() == 1 ? "" : (sign * v[j] < 0 ? " - " : " + "))
           << (d.parameters_size() == 1 && sign * v[j] < 0 ? "-" : "") << std::fixed
           << std::abs(v[j]) << " " << info[j].name;
    }
    d.set_description(text.str());
    directions->push_back(d);
  }
}

CalibrationResult Calibrate(const v1::Model& proto, const Model& model,
                            const std::vector<TipObservation>& obs_in,
                            const CalibrationOptions& options) {
  const auto t0 = std::chrono::steady_clock::now();
  CalibrationResult res;
  res.loss = options.loss;
  auto fail = [&](Status s, const std::string& msg) {
    res.status = s;
    res.message = msg;
    return res;
  };
  std::string why;
  if (!options.IsValid(&why)) return fail(Status::kInvalidRequest, why);
  CalibrationParameters params;
  if (!CalibrationParameters::Create(proto, model, options.groups, &params, &why)) {
    return fail(Status::kInvalidRequest, why);
  }
  if (obs_in.empty()) return fail(Status::kInvalidRequest, "no observations");
  std::vector<TipObservation> obs = obs_in;
  for (size_t i = 0; i < obs.size(); ++i) {
    if (obs[i].u.size() != model.num_currents()) {
      return fail(Status::kInvalidRequest, ObsName(obs, static_cast<int>(i)) + ": has " +
                                               std::to_string(obs[i].u.size()) + " currents, the model " +
                                               std::to_string(model.num_currents()));
    }
    if (!obs[i].u.allFinite() || !obs[i].tip.allFinite() || !std::isfinite(obs[i].sigma) || obs[i].sigma < 0) {
      return fail(Status::kInvalidRequest, ObsName(obs, static_cast<int>(i)) + ": not finite, or sigma < 0");
    }
    if (obs[i].sigma == 0.0) obs[i].sigma = options.noise;
  }
  const int P = params.size();
  const int rows = 3 * static_cast<int>(obs.size()) + params.num_prior_residuals();
  if (rows <= P) {
    return fail(Status::kInvalidRequest,
                "too few observations: " + std::to_string(obs.size()) + " observations give " +
                    std::to_string(3 * obs.size()) + " residuals for " + std::to_string(P) +
                    " parameters (need more residuals than parameters)");
  }
  res.info = params.info();
  res.initial = params.initial();
  Simulation sim;
  if (!Simulate(params, params.initial(), obs, true, options.equilibrium, &sim, &why)) {
    return fail(Status::kNotConverged, "the nominal model: " + why);
  }
  res.residual_before.resize(obs.size());
  for (size_t i = 0; i < obs.size(); ++i) res.residual_before[i] = sim.tips[i] - obs[i].tip;
  Stats(res.residual_before, &res.rms_before, &res.max_before);

  // The rank test at the start: what the data cannot determine is held, not fitted.
  const std::vector<bool> all(obs.size(), true);
  RankTest(ScaledJacobian(params, sim, obs, all, false), params.info(), options.rank_tolerance,
           &res.identifiable, &res.unidentifiable);

  // Fit the identifiable parameters; then repeat the rank test at the solution (the data
  // may reach the surface only once the model has moved to it) and refit when the set of
  // identifiable parameters changed.
  VectorXd p = params.initial();
  // The set may oscillate (a parameter on the edge of the rank test): the last round fits
  // with every parameter held in the rounds before held, and tests no more.
  constexpr int kRounds = 4;
  for (int round = 0; round < kRounds; ++round) {
    std::vector<int> free;
    for (int j = 0; j < P; ++j) {
      if (res.identifiable[j]) {
        free.push_back(j);
      } else {
        p[j] = params.initial()[j];  // what the data cannot determine is held, not fitted
      }
    }
    if (!free.empty()) {
      SimulationCache cache(params, obs, options.equilibrium, p, free);
      VectorXd x(free.size());
      for (size_t k = 0; k < free.size(); ++k) x[k] = p[free[k]];
      ceres::Problem problem;
      problem.AddParameterBlock(x.data(), x.size());
      ceres::LossFunction* loss = nullptr;
      if (options.loss == "huber") loss = new ceres::HuberLoss(options.loss_scale);
      if (options.loss == "cauchy") loss = new ceres::CauchyLoss(options.loss_scale);
      for (size_t i = 0; i < obs.size(); ++i) {
        problem.AddResidualBlock(new ObservationCost(&cache, static_cast<int>(i), obs[i]), loss, x.data());
      }
      if (params.num_prior_residuals() > 0) {
        problem.AddResidualBlock(new PriorCost(params, cache), nullptr, x.data());
      }
      for (size_t k = 0; k < free.size(); ++k) {
        const ParameterInfo& in = params.info()[free[k]];
        if (in.lower > -1e300) problem.SetParameterLowerBound(x.data(), k, in.lower);
        if (in.upper < 1e300) problem.SetParameterUpperBound(x.data(), k, in.upper);
      }
      ceres::Solver::Options so;
      so.linear_solver_type = ceres::DENSE_QR;
      so.max_num_iterations = options.max_iterations;
      so.function_tolerance = 1e-12;
      so.gradient_tolerance = 1e-14;
      so.parameter_tolerance = 1e-12;
      so.logging_type = ceres::SILENT;
      so.num_threads = 1;
      ceres::Solver::Summary summary;
      ceres::Solve(so, &problem, &summary);
      res.iterations += static_cast<int>(summary.iterations.size());
      if (!summary.IsSolutionUsable()) {
        return fail(Status::kNotConverged, "the least-squares solver failed: " + summary.message);
      }
      p = cache.Full(x.data());
    }
    if (!Simulate(params, p, obs, true, options.equilibrium, &sim, &why)) {
      return fail(Status::kNotConverged, "the fitted model: " + why);
    }
    if (round == kRounds - 1) break;
    std::vector<bool> now;
    RankTest(ScaledJacobian(params, sim, obs, all, false), params.info(), options.rank_tolerance, &now,
             &res.unidentifiable);
    if (now == res.identifiable) break;
    if (round == kRounds - 2) {
      for (int j = 0; j < P; ++j) now[j] = now[j] && res.identifiable[j];
    }
    res.identifiable = now;
  }
  res.value = p;
  res.residual_after.resize(obs.size());
  res.weight.resize(obs.size());
  res.down_weighted.resize(obs.size());
  res.in_contact = sim.in_contact;
  std::vector<bool> inlier(obs.size());
  int n_in = 0;
  for (size_t i = 0; i < obs.size(); ++i) {
    res.residual_after[i] = sim.tips[i] - obs[i].tip;
    const double s = (res.residual_after[i] / obs[i].sigma).squaredNorm();
    res.weight[i] = Weight(options.loss, options.loss_scale, s);
    res.down_weighted[i] = options.loss != "none" && s > options.loss_scale * options.loss_scale;
    inlier[i] = !res.down_weighted[i];
    n_in += inlier[i];
  }
  Stats(res.residual_after, &res.rms_after, &res.max_after);

  // The covariance of the fitted parameters from the observations kept (Gauss-Newton at
  // the solution), scaled by the residual: C = s^2 (J^T J)^-1, s^2 = chi^2 / (m - p).
  std::vector<int> free;
  for (int j = 0; j < P; ++j) {
    if (res.identifiable[j]) free.push_back(j);
  }
  const int F = static_cast<int>(free.size());
  if (3 * n_in + params.num_prior_residuals() <= F) {
    // Nearly everything down-weighted: the covariance of all observations, and say so.
    std::fill(inlier.begin(), inlier.end(), true);
    n_in = static_cast<int>(obs.size());
    res.message = "most observations are down-weighted: the model does not fit these data; ";
  }
  const MatrixXd Js = ScaledJacobian(params, sim, obs, inlier);
  MatrixXd Jf(Js.rows(), F);
  for (int k = 0; k < F; ++k) Jf.col(k) = Js.col(free[k]);
  double chi2 = 0.0;
  for (size_t i = 0; i < obs.size(); ++i) {
    if (inlier[i]) chi2 += (res.residual_after[i] / obs[i].sigma).squaredNorm();
  }
  if (params.num_prior_residuals() > 0) {
    VectorXd pr;
    params.PriorResiduals(p, &pr, nullptr);
    chi2 += pr.squaredNorm();
  }
  const int dof = 3 * n_in + params.num_prior_residuals() - F;
  res.residual_scale = dof > 0 ? std::sqrt(chi2 / dof) : 1.0;
  res.standard_error = VectorXd::Zero(P);
  res.correlation = MatrixXd::Identity(F, F);
  if (F > 0 && Jf.rows() > 0) {
    Eigen::JacobiSVD<MatrixXd> svd(Jf, Eigen::ComputeThinV);
    const VectorXd s = svd.singularValues();
    VectorXd inv = VectorXd::Zero(s.size());
    for (int k = 0; k < s.size(); ++k) {
      if (s[k] > options.rank_tolerance * s[0]) inv[k] = 1.0 / (s[k] * s[k]);
    }
    const MatrixXd C = res.residual_scale * res.residual_scale * svd.matrixV() * inv.asDiagonal() *
                       svd.matrixV().transpose();
    for (int a = 0; a < F; ++a) {
      res.standard_error[free[a]] = std::sqrt(C(a, a)) * params.info()[free[a]].scale;
      for (int b = 0; b < F; ++b) {
        const double d = std::sqrt(C(a, a) * C(b, b));
        res.correlation(a, b) = d > 0 ? C(a, b) / d : 0.0;
      }
    }
  }
  res.fitted = params.ApplyToProto(p);
  res.status = Status::kOk;
  int down = 0;
  for (bool d : res.down_weighted) down += d;
  std::ostringstream msg;
  if (model.friction.enabled()) {
    // Not silently wrong: the derivatives and the simulation are frictionless (README §
    // Calibration, limitations).
    msg << "warning: the model has friction (mu_s " << model.friction.mu_s
        << ") but the fit simulates every observation frictionless (no stick, no slip "
           "history): where the catheter stuck on the surface its tips are not those simulated, "
           "and the fit and its standard errors are biased there; ";
  }
  msg << res.message << "fitted " << F << " of " << P << " parameters to " << obs.size() << " observations ("
      << std::count(sim.in_contact.begin(), sim.in_contact.end(), true) << " in contact); " << down
      << " down-weighted; " << (P - F) << " not identifiable";
  res.message = msg.str();
  res.solve_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return res;
}

void ToProto(const CalibrationResult& r, v1::CalibrationReport* out) {
  out->Clear();
  out->set_message(r.message);
  out->set_loss(r.loss);
  for (size_t j = 0; j < r.info.size(); ++j) {
    v1::FittedParameter* f = out->add_parameters();
    f->set_name(r.info[j].name);
    f->set_group(r.info[j].group);
    f->set_unit(r.info[j].unit);
    f->set_initial(r.initial[j]);
    f->set_value(r.value.size() ? r.value[j] : r.initial[j]);
    f->set_standard_error(r.standard_error.size() ? r.standard_error[j] : 0.0);
    f->set_identifiable(j < r.identifiable.size() && r.identifiable[j]);
  }
  v1::Matrix* c = out->mutable_correlation();
  c->set_rows(r.correlation.rows());
  c->set_cols(r.correlation.cols());
  for (int a = 0; a < r.correlation.rows(); ++a)
    for (int b = 0; b < r.correlation.cols(); ++b) c->add_data(r.correlation(a, b));
  out->set_rms_before(r.rms_before);
  out->set_max_before(r.max_before);
  out->set_rms_after(r.rms_after);
  out->set_max_after(r.max_after);
  out->set_observations(r.residual_before.size());
  out->set_observations_in_contact(std::count(r.in_contact.begin(), r.in_contact.end(), true));
  for (const auto& d : r.unidentifiable) *out->add_unidentifiable() = d;
  for (size_t i = 0; i < r.residual_after.size(); ++i) {
    v1::ObservationResidual* o = out->add_residuals();
    o->set_index(i);
    for (int k = 0; k < 3; ++k) o->add_before(r.residual_before[i][k]);
    for (int k = 0; k < 3; ++k) o->add_after(r.residual_after[i][k]);
    o->set_weight(r.weight[i]);
    o->set_down_weighted(r.down_weighted[i]);
    o->set_in_contact(r.in_contact[i]);
    if (r.down_weighted[i]) out->add_down_weighted(i);
  }
  out->set_residual_scale(r.residual_scale);
  out->set_iterations(r.iterations);
  out->set_solve_seconds(r.solve_seconds);
}

}  // namespace cathplan
