// The Jacobians of the quasistatic model at an equilibrium (paper § IV-A, IV-B).
//
//   J_k = dx/dtheta                                     (3 x 3n, eq. 7e)
//   free:     H dtheta/du = -df/du                      (eq. 10, f = grad U)
//   contact:  [H_L A; A^T 0] [dtheta/du; dlambda/du] = [-df/du; 0]
//             (eq. 8 differentiated together with h_k = 0 for every active contact k: the
//             contacts stay on the surface; H_L has the surface's curvature term)
//   tip:      J_k J_q;   surface: [e1 e2]^T J_k J_q     (2 x 3m; 0 rows without a chart)
//
// df/du = ActuationMatrix (Appendix A); it does not depend on u.
#pragma once

#include "cathplan/v1/cathplan.pb.h"
#include "kkt/kkt_system.h"
#include "solver/equilibrium.h"

namespace cathplan {

struct Jacobians {
  MatrixXd J_tip_theta;    // J_k
  MatrixXd dtheta_du;      // J_q
  VectorXd dlambda_du;     // the tip's dlambda/du; zeros off the contact
  MatrixXd J_tip_u;        // J_k J_q
  MatrixXd J_surface_u;    // d y / d u
  bool contact_active = false;  // the tip is among the active contacts
  /// The contacts differentiated with (in contact, gradients independent), and each one's
  /// dlambda_k/du (a row per entry of `active`).
  std::vector<int> active;
  MatrixXd dlambdas_du;
  /// ComputeJacobians' scratch (the KKT solve's right-hand sides and solution, df/du, the
  /// multipliers): kept with the Jacobians so that a caller computing them at every step
  /// allocates nothing after the first.
  MatrixXd scratch_rhs, scratch_sol, scratch_df_du;
  VectorXd scratch_lambda;
};

/// At the equilibrium `eq` (theta, contacts) for currents u. Returns false with a message
/// when the KKT matrix is singular there (no Jacobian exists).
bool ComputeJacobians(const Model& model, const VectorXd& u, const EquilibriumResult& eq,
                      Data& data, KktSystem& kkt, Jacobians* out, std::string* why);

/// The same where `kkt` may already hold the factorisation at eq: when `reuse_factorization`
/// and kkt was last factorised at eq.theta with the active set these Jacobians use, the
/// caller vouching that it was with eq's multipliers and currents u (a solver's stability
/// proof at the solution, kkt/sequence.h), the KKT matrix is not factorised again.
bool ComputeJacobians(const Model& model, const VectorXd& u, const EquilibriumResult& eq,
                      Data& data, KktSystem& kkt, bool reuse_factorization, Jacobians* out,
                      std::string* why);

/// The `Jacobians` message of an equilibrium, as every interface answers it: the
/// equilibrium, and at a successful one the four Jacobians and dlambda/du; where the KKT
/// matrix is singular the status becomes NOT_CONVERGED with the reason.
void ToProto(const Model& model, const VectorXd& u, const EquilibriumResult& eq, v1::Jacobians* out);

}  // namespace cathplan
