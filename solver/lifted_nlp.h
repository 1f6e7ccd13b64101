// Eq. (3) in lifted variables: a formulation whose constraint Jacobian and Lagrangian
// Hessian are sparse, so that an interior-point iteration costs O(n) (Ipopt's "ipopt";
// ipopt_solver.cc adapts it, and it holds no Ipopt type so that tests can check it).
//
// Variables, 10 per joint i = 1..n, in this order:
//   phi_i (3)  the joint's rotation vector (rad), as in theta
//   q_i   (4)  a quaternion (w, x, y, z) of link i's rotation R_i
//   p_i   (3)  the proximal end of link i (m)
// Constraints, 7 per joint and one per contact point:
//   c_i^q = q_{i-1} (x) e(phi_i) - q_i                = 0   (4)  R_i = R_{i-1} Exp(phi_i), eq. (2)
//   c_i^p = p_{i-1} + l_{i-1} d(q_{i-1}) - p_i         = 0   (3)  p_i = p_{i-1} + R_{i-1} e3 l_{i-1}
//   h(p_j + s_k d(q_j))                               <= 0   (1)  contact point k on link j, eq. (3b)
// minimising
//   U = 1/2 sum_i (phi_i - rest_i)^T K_i (phi_i - rest_i) - sum_j [f_j^T p_j + <G_j, R(q_j)>]
// (model/kinematics.h AffineLoadCoefficients: gravity, point forces, magnetic moments), with
// q_0, p_0 the clamp, (x) the Hamilton product, e(phi) = (cos(t/2), sin(t/2) phi / t),
// t = |phi|, R(q) = (w^2 - |v|^2) I + 2 v v^T + 2 w hat(v) (a rotation when |q| = 1, which the
// constraints keep) and d(q) = R(q) e3. U is quadratic in phi and q and linear in p; the
// equalities are bilinear in (q_{i-1}, e(phi_i)) and quadratic in q_{i-1}.
//
// Why quaternions rather than the 9 entries of R_i: 10 variables and 7 equalities a joint
// instead of 15 and 12, and 7 numbers (q_i, p_i) carried from one joint to the next in a
// factorisation instead of 12. The KKT matrix MUMPS factorises is 17n instead of 27n, with
// fronts of about 24 instead of 39 (about a quarter of the flops).
//
// Multipliers (Ipopt's sign: the Lagrangian is obj_factor U + y^T c): y = [y_1^q; y_1^p; ...;
// y_n^q; y_n^p; lambda_1..m]. At an equilibrium y_i^p = -F_i, minus the total force on
// links i..n (N), y_i^q the moment they carry in quaternion form, and lambda_k the contact
// forces of eq. (8).
#pragma once

#include <vector>

#include <Eigen/Core>

#include "model/kinematics.h"
#include "model/model.h"

namespace cathplan {

class LiftedNlp {
 public:
  using Vec4 = Eigen::Vector4d;
  using Mat4 = Eigen::Matrix4d;

  /// The problem of `model` at currents u (3 per actuator). Both must outlive it.
  LiftedNlp(const Model& model, const VectorXd& u);

  int num_joints() const { return n_; }
  int num_variables() const { return 10 * n_; }
  int num_equalities() const { return 7 * n_; }
  int num_constraints() const { return 7 * n_ + m_; }
  /// Indices of joint i's variables (i = 1..n) and of contact k's constraint row.
  static int PhiIndex(int i) { return 10 * (i - 1); }
  static int QuatIndex(int i) { return 10 * (i - 1) + 3; }
  static int PosIndex(int i) { return 10 * (i - 1) + 7; }
  int ContactRow(int k) const { return 7 * n_ + k; }

  /// The fixed sparsity: C-style triplets of the constraint Jacobian and of the lower
  /// triangle (row >= column) of the Lagrangian's Hessian, each entry once.
  const std::vector<int>& jacobian_rows() const { return jac_rows_; }
  const std::vector<int>& jacobian_cols() const { return jac_cols_; }
  const std::vector<int>& hessian_rows() const { return hess_rows_; }
  const std::vector<int>& hessian_cols() const { return hess_cols_; }

  /// The point of configuration theta (3n) by forward kinematics: every equality holds.
  VectorXd Lift(const VectorXd& theta) const;
  /// theta (3n) of a point: its phi variables.
  VectorXd Theta(const Eigen::Ref<const VectorXd>& x) const;

  /// Sets the point x (10n) of every evaluation below: the half-angle functions of every
  /// joint, the contact points and h, grad h, Hess h there. O(n + contacts).
  void SetPoint(const Eigen::Ref<const VectorXd>& x);

  /// U (J) at the point: absolute, as Energy() at the configuration when x = Lift(theta).
  double Objective() const;
  void ObjectiveGradient(Eigen::Ref<VectorXd> grad) const;
  /// c (7n equalities, then h_k (m) per contact point).
  void Constraints(Eigen::Ref<VectorXd> g) const;
  /// The values of the Jacobian's triplets, in the order of jacobian_rows().
  void JacobianValues(Eigen::Ref<VectorXd> values) const;
  /// The values of the lower triangle of obj_factor Hess U + sum_r y_r Hess c_r, in the
  /// order of hessian_rows(); y has num_constraints() entries.
  void HessianValues(double obj_factor, const Eigen::Ref<const VectorXd>& y,
                     Eigen::Ref<VectorXd> values) const;

  /// The multipliers y (num_constraints()) that, with the contact forces lambda (m), make
  /// the Lagrangian stationary in every q_i and p_i at the point: one backward pass from
  /// the tip, O(n). The Lagrangian's gradient in phi is then the reduced gradient of eq. (8),
  /// grad U(theta) + sum_k lambda_k grad h_k(theta), when the equalities hold.
  VectorXd EqualityMultipliers(const VectorXd& lambda) const;

 private:
  /// Calls put(row, col, value) for every Jacobian entry, in one fixed order.
  template <typename Put>
  void ForEachJacobianEntry(Put&& put) const;
  /// The same for the Hessian's lower triangle.
  template <typename Put>
  void ForEachHessianEntry(double obj_factor, const Eigen::Ref<const VectorXd>& y,
                           Put&& put) const;

  Vec4 q(int i) const { return i == 0 ? q_base_ : Vec4(x_.segment<4>(QuatIndex(i))); }
  Vec3 p(int i) const { return i == 0 ? model_.p_base : Vec3(x_.segment<3>(PosIndex(i))); }

  const Model& model_;
  int n_, m_;
  Vec4 q_base_;
  std::vector<Vec3> force_;         // f_j (N), j = 0..n
  std::vector<Mat3> pose_load_;     // G_j (N m)
  std::vector<Mat4> pose_form_;     // Q(G_j): <G_j, R(q)> = q^T Q(G_j) q
  double base_energy_ = 0.0;        // the loads' energy on link 0 (J)
  std::vector<std::vector<int>> contacts_on_link_;  // k of every contact point, per link
  bool curved_ = false;             // the surface has a Hessian

  // The point (SetPoint).
  VectorXd x_;
  struct Joint {
    Vec4 e;                          // e(phi_i)
    Eigen::Matrix<double, 4, 3> De;  // de/dphi
    double dc, ds, ddc, dds;         // the half-angle functions' derivatives in t^2
  };
  std::vector<Joint> joint_;         // i = 1..n (slot 0 unused)
  std::vector<Vec3> contact_point_;  // q_k (m)
  std::vector<SurfaceValue> contact_;

  std::vector<int> jac_rows_, jac_cols_, hess_rows_, hess_cols_;
};

}  // namespace cathplan
