#include <algorithm>
#include <chrono>
#include <cmath>

#include <nlopt.hpp>

#include "solver/backends.h"

namespace cathplan {
namespace {

// Within this distance of the plane (m) NLopt's point is given the least-squares lambda.
constexpr double kMultiplierFitGap = 1e-7;

struct NloptProblem {
  const Model* model;
  const VectorXd* u;
  Data data;
  VectorXd theta;
  int evaluations = 0;
  double scale = 1.0;     // NloptStopping::objective_scale
  double kkt_stop = 0.0;  // NloptStopping::kkt_stop
  VectorXd grad_h;        // work for the KKT test
  bool stopped = false;   // by the KKT test, at stop_theta
  VectorXd stop_theta;
};

/// min_lambda |g + lambda a| over lambda >= 0.
double FitMultiplier(const VectorXd& g, const VectorXd& a) {
  return a.squaredNorm() > 0.0 ? std::max(0.0, -a.dot(g) / a.squaredNorm()) : 0.0;
}

/// NloptStopping::kkt_stop at the evaluated point (kinematics and gradient g in p): the
/// residual as FinishEquilibrium measures it, lambda only on the plane (|h| <= kContactTolerance).
bool MeetsKktStop(NloptProblem* p, const Eigen::Map<VectorXd>& g) {
  double lambda = 0.0;
  if (p->model->plane) {
    const double h = ContactFunction(*p->model, p->data);
    if (h > kContactTolerance) return false;
    if (std::abs(h) <= kContactTolerance) {
      p->grad_h.resize(g.size());
      ContactGradient(*p->model, p->data, p->grad_h);
      lambda = FitMultiplier(g, p->grad_h);
    }
  }
  const double residual =
      (lambda > 0.0 ? (g + lambda * p->grad_h).norm() : g.norm()) / std::max(1.0, g.norm());
  return residual <= p->kkt_stop;
}

double Objective(unsigned n, const double* x, double* grad, void* user) {
  auto* p = static_cast<NloptProblem*>(user);
  p->theta = Eigen::Map<const VectorXd>(x, n);
  ForwardKinematics(*p->model, p->theta, p->data);
  ++p->evaluations;
  if (grad) {
    ComputeLoads(*p->model, *p->u, Vec3::Zero(), p->data);
    Eigen::Map<VectorXd> g(grad, n);
    Gradient(*p->model, p->data, g);
    if (p->kkt_stop > 0.0 && MeetsKktStop(p, g)) {
      p->stopped = true;
      p->stop_theta = p->theta;
      throw nlopt::forced_stop();  // optimize() rethrows it once NLopt has unwound
    }
    if (p->scale != 1.0) g *= p->scale;
  }
  return p->scale * Energy(*p->model, *p->u, p->data);
}

double Constraint(unsigned n, const double* x, double* grad, void* user) {
  auto* p = static_cast<NloptProblem*>(user);
  p->theta = Eigen::Map<const VectorXd>(x, n);
  ForwardKinematics(*p->model, p->theta, p->data);
  if (grad) ContactGradient(*p->model, p->data, Eigen::Map<VectorXd>(grad, n));
  return ContactFunction(*p->model, p->data);
}

}  // namespace

EquilibriumResult SolveWithNlopt(const Model& model, const VectorXd& u, const VectorXd& start,
                                 const EquilibriumOptions& options,
                                 const NloptStopping& stopping) {
  const auto t0 = std::chrono::steady_clock::now();
  EquilibriumResult result;
  result.solver = SolverKind::kNlopt;
  if (!(stopping.objective_scale > 0.0) || !std::isfinite(stopping.objective_scale) ||
      !(stopping.kkt_stop >= 0.0) || !(stopping.xtol_rel >= 0.0) || !(stopping.ftol_rel >= 0.0)) {
    result.status = Status::kInvalidRequest;
    result.message = "NloptStopping: objective_scale must be a finite number > 0, and kkt_stop, "
                     "xtol_rel and ftol_rel numbers >= 0";
    return result;
  }
  const unsigned N = static_cast<unsigned>(model.num_dofs());
  NloptProblem problem{&model, &u, Data(model), VectorXd(N), 0, stopping.objective_scale,
                       stopping.kkt_stop, VectorXd(), false, VectorXd()};

  nlopt::opt opt(model.plane ? nlopt::LD_SLSQP : nlopt::LD_LBFGS, N);
  opt.set_min_objective(Objective, &problem);
  if (model.plane) opt.add_inequality_constraint(Constraint, &problem, 0.0);
  opt.set_xtol_rel(stopping.xtol_rel);
  opt.set_ftol_rel(stopping.ftol_rel);
  opt.set_maxeval(std::max(10, 20 * options.max_iterations));
  opt.set_maxtime(options.max_seconds);

  std::vector<double> x(start.data(), start.data() + N);
  double f = 0.0;
  bool converged = false;
  try {
    const nlopt::result r = opt.optimize(x, f);
    converged = r > 0 && r != nlopt::MAXEVAL_REACHED && r != nlopt::MAXTIME_REACHED;
    if (!converged) result.message = "NLopt stopped at its evaluation or time limit";
  } catch (const nlopt::roundoff_limited&) {
    converged = true;  // as accurate as it gets in floating point
  } catch (const nlopt::forced_stop&) {
    converged = problem.stopped;
    if (problem.stopped) x.assign(problem.stop_theta.data(), problem.stop_theta.data() + N);
    if (!converged) result.message = "NLopt was stopped";
  } catch (const std::exception& e) {
    result.message = std::string("NLopt failed: ") + e.what();
  }
  const VectorXd theta = Eigen::Map<const VectorXd>(x.data(), N);

  // The multiplier NLopt does not return: min_lambda |grad U + lambda grad h|, lambda >= 0.
  double lambda = 0.0;
  if (model.plane) {
    Data& data = problem.data;
    ForwardKinematics(model, theta, data);
    if (std::abs(ContactFunction(model, data)) <= kMultiplierFitGap) {
      VectorXd g(N), a(N);
      ComputeLoads(model, u, Vec3::Zero(), data);
      Gradient(model, data, g);
      ContactGradient(model, data, a);
      lambda = FitMultiplier(g, a);
    }
  }
  result.iterations = problem.evaluations;
  Data data(model);
  FinishEquilibrium(model, u, theta, lambda, converged, options, data, &result);
  result.solve_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return result;
}

}  // namespace cathplan
