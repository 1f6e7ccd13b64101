#include <chrono>
#include <cmath>

#include <Eigen/QR>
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
                                 const EquilibriumOptions& options) {
  const auto t0 = std::chrono::steady_clock::now();
  EquilibriumResult result;
  result.solver = SolverKind::kNlopt;
  const unsigned N = static_cast<unsigned>(model.num_dofs());
  NloptProblem problem{&model, &u, Data(model), VectorXd(N)};

  const unsigned m = static_cast<unsigned>(model.num_contacts());
  nlopt::opt opt(m > 0 ? nlopt::LD_SLSQP : nlopt::LD_LBFGS, N);
  opt.set_min_objective(Objective, &problem);
  if (m > 0) opt.add_inequality_mconstraint(Constraints, &problem, std::vector<double>(m, 0.0));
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

  // The multipliers NLopt does not return: min |grad U + A lambda| over lambda >= 0, A the
  // gradients of the contacts on the surface (to 1e-7 m), by dropping negative ones.
  VectorXd lambda = VectorXd::Zero(m);
  if (m > 0) {
    Data& data = problem.data;
    ForwardKinematics(model, theta, data);
    std::vector<int> on;
    for (unsigned k = 0; k < m; ++k) {
      if (std::abs(ContactFunction(model, data, static_cast<int>(k))) <= 1e-7) on.push_back(k);
    }
    VectorXd g(N);
    ComputeLoads(model, u, Vec3::Zero(), data);
    Gradient(model, data, g);
    while (!on.empty()) {
      MatrixXd A;
      ContactGradients(model, data, on, &A);
      const VectorXd l = Eigen::CompleteOrthogonalDecomposition<MatrixXd>(A).solve(VectorXd(-g));
      Eigen::Index worst;
      if (l.minCoeff(&worst) >= 0.0) {
        for (size_t c = 0; c < on.size(); ++c) lambda[on[c]] = l[c];
        break;
      }
      on.erase(on.begin() + worst);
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
