// The Jacobians of a step of a frictional sequence (contact.md § Friction), beside the
// frictionless ones of kkt/jacobians.h: how the step's equilibrium moves with the currents
// u, the previous contact state x_prev held fixed.
//
// The step's equilibrium (kkt/sequence.h) solves, in (theta, lambda, z_c), with the friction
// force F_c = T_c(q_c) z_c on the catheter at contact point q_c (T_c = TransportTangents of
// the basis T0_c = SurfaceTangentBasis(x_prev,c) to q_c):
//
//   grad U(theta, u) + sum_k lambda_k grad h_k - sum_c J_c^T F_c = 0        (N rows)
//   h_k(theta) = 0                               every active contact k     (a rows)
//   stick c:  T0_c^T (q_c - x_prev,c) = 0                                   (2 rows)
//   slip  c:  z_c + mu_k lambda_c s(d_c) = 0,    d_c = T0_c^T (q_c - x_prev,c),
//             s(d) = d / |d|_eps                                            (2 rows)
//
// Differentiated in u (x_prev fixed), with H_W the Hessian of the Lagrangian with the
// friction forces as dead loads (the point forces' own second derivative and the surface's
// curvature included), G_c = dF_c/dq_c (the basis turning as the point moves; zero on a
// plane) and D(d) = (|d|^2 I - d d^T) / |d|^3 (eps included):
//
//   [ H_W - sum_c J_c^T G_c J_c   A   -J_c^T T_c ] [dtheta ]   [-df/du]
//   [ A^T                         0    0         ] [dlambda] = [  0   ]
//   [ stick: T0_c^T J_c           0    0         ] [dz     ]   [  0   ]
//   [ slip:  mu_k lambda_c D T0_c^T J_c   mu_k s e_c^T   I ]   [  0   ]
//
// A stuck point does not move to first order (its rows say T0^T dq = 0, and h = 0 says
// the rest); its z is the pinned problem's tangential reaction, whose derivative the
// solve also gives. A sliding point's force turns with its motion: the D rows. The stick/
// slip modes are those of the result; the Jacobian is that of the step while they hold
// (a stuck contact slips once |f_t| reaches mu_s f_n, where the map has a kink).
//
// G_c, the derivative of the least-rotation transport of T0_c with the normal at q_c, is
// taken by central differences of TransportTangents (3 columns, h = 1e-6 of the length);
// everything else is exact.
#pragma once

#include <string>
#include <vector>

#include "kkt/jacobians.h"
#include "kkt/sequence.h"

namespace cathplan {

/// The Jacobians of a frictional step: the frictionless fields of `Jacobians` (with the
/// friction rows in the system above) and the friction forces' derivatives.
struct FrictionJacobians : Jacobians {
  /// The contacts with friction (in contact at the previous step and now, on a movable
  /// link), in model.contacts' order, and whether each sticks.
  std::vector<int> frictional;
  std::vector<bool> sticking;
  /// d F_c / du (3 rows per entry of `frictional`, N/A), the spatial friction force.
  MatrixXd dtangential_du;
  /// d q_c / du (3 rows per entry of `frictional`, m/A): zero rows for stuck points.
  MatrixXd dpoint_du;
};

/// At the step result `eq` (a SequenceSolver::Step at currents u from `previous`). Without
/// friction (no contact with history, mu_s = 0, or eq.frictional false) it is
/// ComputeJacobians. False with *why when the system is singular or `eq` does not fit.
bool ComputeFrictionJacobians(const Model& model, const VectorXd& u, const EquilibriumResult& eq,
                              const SequenceState& previous, FrictionJacobians* out,
                              std::string* why);

}  // namespace cathplan
