// Forward kinematics and the energy of the PRB model, with exact derivatives.
//
// Free functions on (Model, Data), Pinocchio style: Data is the reusable workspace of one
// thread, sized once for a model, so evaluations allocate nothing.
//
// Notation (NOTATION.md): phi_i the rotation vector of joint i in link i-1's frame,
// R_i = R_{i-1} Exp(phi_i), p_i the proximal end of link i, x the tip.
// S_i = R_{i-1} J_l(phi_i) maps dphi_i to the spatial angular velocity of link i.
#pragma once

#include <vector>

#include "model/model.h"
#include "model/so3.h"

namespace cathplan {

/// Workspace for one model. Arrays indexed by link / joint number (joint arrays have an
/// unused slot 0), so that the code reads like model.md.
struct Data {
  explicit Data(const Model& model);

  VectorXd theta;                 // last configuration given to ForwardKinematics
  std::vector<Mat3> R;            // R_j, j = 0..n
  std::vector<Vec3> p;            // p_j, j = 0..n
  Vec3 tip = Vec3::Zero();        // x
  std::vector<Mat3> S;            // S_i, i = 1..n
  std::vector<so3::Coefficients> coeff;  // of phi_i

  // Loads (ComputeLoads): for joint i, every load on links i..n.
  std::vector<Vec3> force;        // F_i: their total force (N)
  std::vector<Vec3> tau;          // tau_i: their moment about p_i (N m)
  std::vector<Mat3> T;            // T_i = d tau_i / d omega for a rigid rotation about p_i
  Vec3 tip_force = Vec3::Zero();  // the extra tip force the loads were computed with
  std::vector<Vec3> link_magnetic;  // scratch: spatial magnetic moment on each link
};

/// R, p, tip and S for configuration theta (3n). Eq. (2), (5).
void ForwardKinematics(const Model& model, const VectorXd& theta, Data& data);

/// The loads on the chain at currents u (3m), after ForwardKinematics: gravity, point
/// forces, magnetic moments and an extra spatial tip force f_tip (N). With
/// f_tip = lambda n the loads are those of the Lagrangian U + lambda h (h is the
/// potential of a unit force n at the tip, up to a constant).
void ComputeLoads(const Model& model, const VectorXd& u, const Vec3& f_tip, Data& data);

/// U(theta, u) of eq. (3a) (J), absolute: no constant dropped. Needs ForwardKinematics.
double Energy(const Model& model, const VectorXd& u, const Data& data);

/// grad_theta of U + f_tip-potential (3n), needs ComputeLoads:
/// g_i = K_i (phi_i - rest_i) - S_i^T tau_i.
void Gradient(const Model& model, const Data& data, Eigen::Ref<VectorXd> grad);

/// The exact Hessian (3n x 3n, symmetric) of what Gradient differentiates:
/// H_ij = -S_i^T T_j S_j (i < j), H_ii = K_i - d(J_r(phi_i) v_i)/dphi_i - S_i^T T_i S_i.
void Hessian(const Model& model, const Data& data, Eigen::Ref<MatrixXd> hess);

/// The diagonal block H_jj of Hessian() alone (joint j = 1..n), O(1): with the blocks
/// S_j, T_j of Data it is all a structured or sparse KKT solve needs.
Mat3 HessianDiagonalBlock(const Model& model, const Data& data, int j);

/// d(grad U)/du (3n x 3m), independent of u (Appendix A): the block of joint i and
/// actuator k is S_i^T hat(B) R_j(k) C_k S_k when j(k) >= i. Needs ForwardKinematics.
void ActuationMatrix(const Model& model, const Data& data, Eigen::Ref<MatrixXd> dgrad_du);

/// J_k = dx/dtheta (3 x 3n), eq. (7e): the block of joint i is -hat(x - p_i) S_i.
void TipJacobian(const Model& model, const Data& data, Eigen::Ref<MatrixXd> J_tip_theta);

/// h(theta) = n^T (p0 - x) (m); 0 without a surface. Needs ForwardKinematics.
double ContactFunction(const Model& model, const Data& data);

/// grad h = -J_k^T n (3n). Needs ForwardKinematics.
void ContactGradient(const Model& model, const Data& data, Eigen::Ref<VectorXd> grad_h);

/// y = [e1 e2]^T (x - p0) (m). Needs ForwardKinematics and a surface.
Eigen::Vector2d SurfaceCoordinates(const Model& model, const Data& data);

}  // namespace cathplan
