// The Jacobians of the quasistatic model at an equilibrium (paper § IV-A, IV-B).
//
//   J_k = dx/dtheta                                     (3 x 3n, eq. 7e)
//   free:     H dtheta/du = -df/du                      (eq. 10, f = grad U)
//   contact:  [H_L a; a^T 0] [dtheta/du; dlambda/du] = [-df/du; 0]
//             (eq. 8 differentiated together with h = 0: the tip stays on the plane)
//   tip:      J_k J_q;   surface: [e1 e2]^T J_k J_q     (2 x 3m; 0 rows without a plane)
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
  VectorXd dlambda_du;     // zeros off the contact
  MatrixXd J_tip_u;        // J_k J_q
  MatrixXd J_surface_u;    // d y / d u
  bool contact_active = false;
};

/// At the equilibrium `eq` (theta, contact_force, in_contact) for currents u. Returns
/// false with a message when the KKT matrix is singular there (no Jacobian exists).
/// `factorized`: kkt already holds the KKT matrix factorised at eq and data its kinematics
/// (NewtonWorkspace::solution_factorized after the solve that gave eq), so neither is
/// computed again.
bool ComputeJacobians(const Model& model, const VectorXd& u, const EquilibriumResult& eq,
                      Data& data, KktSystem& kkt, Jacobians* out, std::string* why,
                      bool factorized = false);

/// The `Jacobians` message of an equilibrium, as every interface answers it: the
/// equilibrium, and at a successful one the four Jacobians and dlambda/du; where the KKT
/// matrix is singular the status becomes NOT_CONVERGED with the reason.
void ToProto(const Model& model, const VectorXd& u, const EquilibriumResult& eq, v1::Jacobians* out);

}  // namespace cathplan
