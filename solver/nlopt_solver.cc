#include <algorithm>
#include <chrono>
#include <cmath>

#include <Eigen/QR>
#include <nlopt.hpp>

#include "solver/backends.h"

namespace cathplan {
namespace {

// Within this distance of the surface (m) a contact of NLopt's point is given a
// least-squares multiplier.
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

/// The multipliers NLopt does not return: min |g + A lambda| over lambda >= 0, A the
/// gradients of the contacts within `gap` (m) of the surface, by dropping negative ones.
/// Needs ForwardKinematics; g = grad U there.
VectorXd FitMultipliers(const Model& model, const Data& data, const VectorXd& g, double gap) {
  VectorXd lambda = VectorXd::Zero(model.num_contacts());
  std::vector<int> on;
  for (int k = 0; k < model.num_contacts(); ++k) {
    if (std::abs(ContactFunction(model, data, k)) <= gap) on.push_back(k);
  }
  MatrixXd A;
  while (!on.empty()) {
    ContactGradients(model, data, on, &A);
    const VectorXd l = Eigen::CompleteOrthogonalDecomposition<MatrixXd>(A).solve(VectorXd(-g));
    Eigen::Index worst;
    if (l.minCoeff(&worst) >= 0.0) {
      for (size_t c = 0; c < on.size(); ++c) lambda[on[c]] = l[c];
      break;
    }
    on.erase(on.begin() + worst);
  }
  return lambda;
}

/// NloptStopping::kkt_stop at the evaluated point (kinematics and gradient g in p): the
/// residual as FinishEquilibrium measures it, the multipliers fitted on the surface
/// (|h| <= kContactTolerance); an infeasible point never stops.
bool MeetsKktStop(NloptProblem* p, const Eigen::Map<VectorXd>& g) {
  const Model& model = *p->model;
  for (int k = 0; k < model.num_contacts(); ++k) {
    if (ContactFunction(model, p->data, k) > kContactTolerance) return false;
  }
  VectorXd g_L = g;
  if (model.num_contacts() > 0) {
    const VectorXd lambda = FitMultipliers(model, p->data, g, kContactTolerance);
    for (int k = 0; k < model.num_contacts(); ++k) {
      if (lambda[k] == 0.0) continue;
      p->grad_h.resize(g.size());
      ContactGradient(model, p->data, k, p->grad_h);
      g_L += lambda[k] * p->grad_h;
    }
  }
  return g_L.norm() / std::max(1.0, g.norm()) <= p->kkt_stop;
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

// Every contact point's h_k(theta) <= 0; grad is m x n, row-major.
void Constraints(unsigned m, double* result, unsigned n, const double* x, double* grad,
                 void* user) {
  auto* p = static_cast<NloptProblem*>(user);
  p->theta = Eigen::Map<const VectorXd>(x, n);
  ForwardKinematics(*p->model, p->theta, p->data);
  VectorXd a(n);
  for (unsigned k = 0; k < m; ++k) {
    result[k] = ContactFunction(*p->model, p->data, static_cast<int>(k));
    if (grad) {
      ContactGradient(*p->model, p->data, static_cast<int>(k), a);
      Eigen::Map<VectorXd>(grad + k * n, n) = a;
    }
  }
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

  const unsigned m = static_cast<unsigned>(model.num_contacts());
  nlopt::opt opt(m > 0 ? nlopt::LD_SLSQP : nlopt::LD_LBFGS, N);
  opt.set_min_objective(Objective, &problem);
  if (m > 0) opt.add_inequality_mconstraint(Constraints, &problem, std::vector<double>(m, 0.0));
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

  VectorXd lambda = VectorXd::Zero(m);
  if (m > 0) {
    Data& data = problem.data;
    ForwardKinematics(model, theta, data);
    VectorXd g(N);
    ComputeLoads(model, u, Vec3::Zero(), data);
    Gradient(model, data, g);
    lambda = FitMultipliers(model, data, g, kMultiplierFitGap);
  }
  result.iterations = problem.evaluations;
  Data data(model);
  FinishEquilibrium(model, u, theta, lambda, converged, options, data, &result);
  result.solve_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return result;
}

}  // namespace cathplan
