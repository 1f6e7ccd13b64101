// Newton's method on the KKT conditions of eq. (3), with the contacts as an active set W.
//
//   grad U + sum_{k in W} lambda_k grad h_k = 0,   h_k = 0, lambda_k >= 0 (k in W),
//   h_k <= 0 (k not in W)
//
// Each iteration factorises the KKT matrix with W's rows (kkt_system.h) and takes the
// Newton (SQP) step, globalised by backtracking on the energy (free) or on the l1 merit
// U + rho sum_W |h_k| (contact) with a second-order correction back onto the surface; where
// the Hessian is not positive definite it is shifted (Levenberg) so that the step descends.
//
// The active set is primal: contacts that a step would push through the surface enter W,
// several at once (the step is projected onto all of them), and the one with the most
// negative multiplier leaves W (the surface pulls). A primal active set rather than an
// interior point of our own: a warm start from a nearby equilibrium keeps W and converges
// in one or two Newton steps (the planner's case), and every iterate is a feasible point
// with exact complementarity. A contact whose gradient depends on W's (a point of a rigid
// link lying flat between two others) does not enter: it is held by the others, and the
// result reports it as degenerate.
#pragma once

#include <vector>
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
  MatrixXd scratch_A, scratch_Y, scratch_M;  // the step QP's (newton.cc)
};

/// Solves eq. (3) from `start`; lambda_start holds the contact forces of the equilibrium the
/// start came from, one per contact point (empty for none). Statuses: kOk, kUnstable
/// (converged to a point whose reduced Hessian is not positive definite), kNotConverged
/// (iteration limit, a singular KKT matrix, a line search that failed; the message says
/// which).
EquilibriumResult SolveWithNewton(const Model& model, const VectorXd& u, const VectorXd& start,
                                  const VectorXd& lambda_start, const EquilibriumOptions& options,
                                  NewtonWorkspace& ws, const NewtonOptions& newton = {});
/// The same with only the tip's contact force known (0 for none).
EquilibriumResult SolveWithNewton(const Model& model, const VectorXd& u, const VectorXd& start,
                                  double lambda_tip, const EquilibriumOptions& options,
                                  NewtonWorkspace& ws, const NewtonOptions& newton = {});

}  // namespace cathplan

namespace cathplan {

/// The scale of the forces that balance in eq. (8) at theta with energy gradient grad: the
/// larger of the springs' torques K (phi - rest) and the loads'. Newton's relative target
/// (residual / scale <= tolerance) is held to it; exposed for solvers that must stop where
/// SolveWithNewton does (kkt/sequence.cc's warm re-solve).
double NewtonBalanceScale(const Model& model, const VectorXd& theta, const VectorXd& grad);

// SolveWithNewton's stopping rule, shared with the warm re-solve (kkt/sequence.cc). An
// iterate that meets the contract and the balance-relative target is the answer; the
// relative target is a polish: the last iterate that met the contract is kept, and where
// round-off keeps a step from improving on it (an ill-conditioned Hessian near a fold),
// that iterate is the answer.
struct NewtonPolish {
  bool active = false;  // whether an iterate that met the contract is kept
  VectorXd kept_theta, kept_lambda;
  std::vector<int> kept_W;
  double kept_residual = 0.0;
  // Whether to stop at this iterate; when it returns true, *theta, *lambda (and *W, when
  // given) hold the answer.
  bool Stop(double residual, bool meets_contract, bool meets_relative, VectorXd* theta,
            VectorXd* lambda, std::vector<int>* W) {
    if (meets_contract && meets_relative) return true;
    if (active && !(residual < kept_residual)) {
      *theta = kept_theta;
      *lambda = kept_lambda;
      if (W) *W = kept_W;
      return true;
    }
    active = meets_contract;
    if (meets_contract) {
      kept_theta = *theta;
      kept_lambda = *lambda;
      if (W) kept_W = *W;
      kept_residual = residual;
    }
    return false;
  }
};

}  // namespace cathplan
