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

  // Contacts (ForwardKinematics, with a surface): per contact point k of model.contacts.
  std::vector<Vec3> contact_point;          // q_k (m)
  std::vector<SurfaceValue> contact;        // h, grad h, Hess h at q_k
  /// The multipliers lambda_k (N) the loads were computed with (ComputeLoads): the contact
  /// force -lambda_k grad h(q_k) acts at q_k; Hessian() adds their curvature term.
  VectorXd contact_lambda;
};

/// R, p, tip and S for configuration theta (3n), eq. (2), (5); with a surface also every
/// contact point q_k and h, grad h, Hess h there.
void ForwardKinematics(const Model& model, const VectorXd& theta, Data& data);

/// The loads on the chain at currents u (3m), after ForwardKinematics: gravity, point
/// forces, magnetic moments and an extra spatial tip force f_tip (N).
void ComputeLoads(const Model& model, const VectorXd& u, const Vec3& f_tip, Data& data);

/// The loads of the Lagrangian U + sum_k lambda_k h_k (eq. 8): those above and, at every
/// contact point with lambda_k != 0, the force -lambda_k grad h(q_k) (N). lambda has
/// num_contacts() entries (empty: none). Gradient() is then grad of the Lagrangian and
/// Hessian() its Hessian, the surface's curvature term included.
void ComputeLagrangianLoads(const Model& model, const VectorXd& u, const VectorXd& lambda,
                            Data& data);

/// U(theta, u) of eq. (3a) (J), absolute: no constant dropped. Needs ForwardKinematics.
double Energy(const Model& model, const VectorXd& u, const Data& data);

/// grad_theta of U + f_tip-potential (3n), needs ComputeLoads:
/// g_i = K_i (phi_i - rest_i) - S_i^T tau_i.
void Gradient(const Model& model, const Data& data, Eigen::Ref<VectorXd> grad);

/// The exact Hessian (3n x 3n, symmetric) of what Gradient differentiates:
/// H_ij = -S_i^T T_j S_j (i < j), H_ii = K_i - d(J_r(phi_i) v_i)/dphi_i - S_i^T T_i S_i,
/// plus the curvature term sum_k lambda_k J_k^T (Hess h)(q_k) J_k of the contact loads
/// (ContactCurvature).
void Hessian(const Model& model, const Data& data, Eigen::Ref<MatrixXd> hess);

/// The diagonal block H_jj of the loads' part of Hessian() alone (joint j = 1..n), O(1),
/// without the contact curvature: with the blocks S_j, T_j of Data and the low-rank
/// curvature terms it is all a structured or sparse KKT solve needs.
Mat3 HessianDiagonalBlock(const Model& model, const Data& data, int j);

/// Whether the contact loads in `data` have a curvature term (a curved surface and some
/// lambda_k != 0).
bool HasContactCurvature(const Model& model, const Data& data);

/// hess += sum_k lambda_k J_k^T (Hess h)(q_k) J_k over the contact loads in `data`.
void AddContactCurvature(const Model& model, const Data& data, Eigen::Ref<MatrixXd> hess);

/// d(grad U)/du (3n x 3m), independent of u (Appendix A): the block of joint i and
/// actuator k is S_i^T hat(B) R_j(k) C_k S_k when j(k) >= i. Needs ForwardKinematics.
void ActuationMatrix(const Model& model, const Data& data, Eigen::Ref<MatrixXd> dgrad_du);

/// J_k = dx/dtheta (3 x 3n), eq. (7e): the block of joint i is -hat(x - p_i) S_i.
void TipJacobian(const Model& model, const Data& data, Eigen::Ref<MatrixXd> J_tip_theta);

/// dq_k/dtheta (3 x 3n) of contact point k: the block of joint i <= link is
/// -hat(q_k - p_i) S_i, zero beyond (eq. 7e at q_k).
void ContactPointJacobian(const Model& model, const Data& data, int k,
                          Eigen::Ref<MatrixXd> J_point_theta);

/// h_k(theta) = h(q_k) (m) of contact point k (0 = the tip); 0 without a surface. Needs
/// ForwardKinematics.
double ContactFunction(const Model& model, const Data& data, int k = 0);

/// grad_theta h_k = J_k^T grad h(q_k) (3n); zero beyond the point's link. Needs
/// ForwardKinematics.
void ContactGradient(const Model& model, const Data& data, int k, Eigen::Ref<VectorXd> grad_h);
inline void ContactGradient(const Model& model, const Data& data, Eigen::Ref<VectorXd> grad_h) {
  ContactGradient(model, data, 0, grad_h);
}

/// The columns grad_theta h_k for k in `points` (3n x |points|).
void ContactGradients(const Model& model, const Data& data, const std::vector<int>& points,
                      MatrixXd* A);

/// The contacts of `candidates` (in order) whose constraint gradients are independent: each
/// is kept when its gradient's part orthogonal to those kept before is at least
/// `tolerance` of its norm (dense contacts along a rod: a point of a rigid link lying flat
/// between two others is dependent on them). Needs ForwardKinematics.
std::vector<int> IndependentContacts(const Model& model, const Data& data,
                                     const std::vector<int>& candidates,
                                     double tolerance = 1e-6);

/// y = [e1 e2]^T (x - o) (m) of the tip in the model's chart. Needs ForwardKinematics and
/// a chart.
Eigen::Vector2d SurfaceCoordinates(const Model& model, const Data& data);

}  // namespace cathplan
