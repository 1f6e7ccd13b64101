#include "kkt/solve.h"

#include "kkt/newton.h"

namespace cathplan {

EquilibriumResult SolveEquilibrium(const Model& model, const VectorXd& u, const VectorXd& start,
                                   const EquilibriumOptions& options, double lambda_tip,
                                   const std::atomic<bool>* cancel) {
  VectorXd lambda = VectorXd::Zero(model.num_contacts());
  if (lambda.size() > 0) lambda[0] = lambda_tip;
  return SolveEquilibrium(model, u, start, options, lambda, cancel);
}

EquilibriumResult SolveEquilibrium(const Model& model, const VectorXd& u, const VectorXd& start,
                                   const EquilibriumOptions& options, const VectorXd& lambda_start,
                                   const std::atomic<bool>* cancel) {
  std::string why;
  if (!options.IsValid(&why) || !CheckEquilibriumInput(model, u, start, &why)) {
    EquilibriumResult r;
    r.status = Status::kInvalidRequest;
    r.message = why;
    r.solver = options.solver;
    return r;
  }
  WarmStart warm;
  warm.enabled = start.size() > 0 && start.norm() > 0.0 && lambda_start.size() > 0 &&
                 lambda_start.maxCoeff() > 0.0;
  warm.lambda = lambda_start;
  switch (options.solver) {
    case SolverKind::kNlopt:
      return SolveWithNlopt(model, u, start, options);
    case SolverKind::kIpopt:
    case SolverKind::kIpoptLbfgs:
      return SolveWithIpopt(model, u, start, options, warm, cancel);
    case SolverKind::kNewton:
    case SolverKind::kDefault: {
      NewtonWorkspace ws(model);
      EquilibriumResult r = SolveWithNewton(model, u, start, lambda_start, options, ws);
      if (r.is_success() || options.solver == SolverKind::kNewton) return r;
      // The fallback: Ipopt, which also decides a saddle that Newton stopped at.
      EquilibriumOptions ipopt_options = options;
      ipopt_options.solver = SolverKind::kIpopt;
      EquilibriumResult fallback = SolveWithIpopt(model, u, start, ipopt_options, warm, cancel);
      fallback.solve_seconds += r.solve_seconds;
      if (!fallback.is_success() && fallback.status != Status::kUnstable &&
          r.status == Status::kUnstable) {
        return r;
      }
      fallback.message = (fallback.message.empty() ? "" : fallback.message + "; ") +
                         "Newton first: " + StatusName(r.status) +
                         (r.message.empty() ? "" : " (" + r.message + ")");
      return fallback;
    }
  }
  return {};
}

}  // namespace cathplan
