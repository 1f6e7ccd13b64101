#include <chrono>
#include <cmath>

#include <nlopt.hpp>

#include "solver/backends.h"

namespace cathplan {
namespace {

struct NloptProblem {
  const Model* model;
  const VectorXd* u;
  Data data;
  VectorXd theta;
  int evaluations = 0;
};

double Objective(unsigned n, const double* x, double* grad, void* user) {
  auto* p = static_cast<NloptProblem*>(user);
  p->theta = Eigen::Map<const VectorXd>(x, n);
  ForwardKinematics(*p->model, p->theta, p->data);
  ++p->evaluations;
  if (grad) {
    ComputeLoads(*p->model, *p->u, Vec3::Zero(), p->data);
    Gradient(*p->model, p->data, Eigen::Map<VectorXd>(grad, n));
  }
  return Energy(*p->model, *p->u, p->data);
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
                                 const EquilibriumOptions& options) {
  const auto t0 = std::chrono::steady_clock::now();
  EquilibriumResult result;
  result.solver = SolverKind::kNlopt;
  const unsigned N = static_cast<unsigned>(model.num_dofs());
  NloptProblem problem{&model, &u, Data(model), VectorXd(N)};

  nlopt::opt opt(model.plane ? nlopt::LD_SLSQP : nlopt::LD_LBFGS, N);
  opt.set_min_objective(Objective, &problem);
  if (model.plane) opt.add_inequality_constraint(Constraint, &problem, 0.0);
  opt.set_xtol_rel(1e-12);
  opt.set_ftol_rel(1e-15);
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
  } catch (const std::exception& e) {
    result.message = std::string("NLopt failed: ") + e.what();
  }
  const VectorXd theta = Eigen::Map<const VectorXd>(x.data(), N);

  // The multiplier NLopt does not return: min_lambda |grad U + lambda grad h|, lambda >= 0.
  double lambda = 0.0;
  if (model.plane) {
    Data& data = problem.data;
    ForwardKinematics(model, theta, data);
    if (std::abs(ContactFunction(model, data)) <= 1e-7) {
      VectorXd g(N), a(N);
      ComputeLoads(model, u, Vec3::Zero(), data);
      Gradient(model, data, g);
      ContactGradient(model, data, a);
      if (a.squaredNorm() > 0.0) lambda = std::max(0.0, -a.dot(g) / a.squaredNorm());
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
