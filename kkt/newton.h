// Newton's method on the KKT conditions of eq. (3), with the contact as an active set.
//
//   free:     grad U(theta) = 0,                          h(theta) <= 0
//   contact:  grad U + lambda grad h = 0,  h(theta) = 0,  lambda >= 0
//
// Each iteration factorises the KKT matrix (kkt_system.h) and takes the Newton (SQP)
// step, globalised by backtracking on the energy (free) or on the l1 merit U + rho |h|
// (contact); where the Hessian is not positive definite it is shifted (Levenberg) so that
// the step descends. The contact enters when a step would cross the plane (the step is
// cut at the plane) and leaves when the multiplier turns negative.
#pragma once

#include "kkt/kkt_system.h"
#include "solver/equilibrium.h"

namespace cathplan {

struct NewtonOptions {
  int max_iterations = 100;
  KktBackend backend = KktBackend::kAuto;
  /// Print the scaled KKT residual of every iteration to stderr.
  bool verbose = false;
};

/// A reusable workspace: the model's Data and KKT factorisation.
struct NewtonWorkspace {
  explicit NewtonWorkspace(const Model& model, KktBackend backend = KktBackend::kAuto)
      : data(model), kkt(model, backend) {}
  Data data;
  KktSystem kkt;
  std::vector<double> residuals;  // of the last solve, one per iteration
  /// After a solve that returned kOk: kkt holds the KKT matrix factorised at the solution
  /// (the proof of stability) and data its kinematics, so that ComputeJacobians can reuse
  /// them (its `factorized` argument).
  bool solution_factorized = false;
};

/// Solves eq. (3) from `start`; lambda_start is the contact force of the equilibrium the
/// start came from (0 for none). Statuses: kOk, kUnstable (converged to a point whose
/// reduced Hessian is not positive definite), kNotConverged (iteration limit, a singular
/// KKT matrix, a line search that failed; the message says which).
EquilibriumResult SolveWithNewton(const Model& model, const VectorXd& u, const VectorXd& start,
                                  double lambda_start, const EquilibriumOptions& options,
                                  NewtonWorkspace& ws, const NewtonOptions& newton = {});

}  // namespace cathplan
