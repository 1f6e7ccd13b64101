// Eq. (3) in lifted variables: a formulation whose constraint Jacobian and Lagrangian
// Hessian are sparse, so that an interior-point iteration costs O(n) (Ipopt's "ipopt";
// ipopt_solver.cc adapts it, and it holds no Ipopt type so that tests can check it).
//
// Variables, per link i = 1..n:
//   q_i (4)  a quaternion (w, x, y, z) of the link's rotation R_i
//   p_i (3)  with a surface only: the proximal end of link i (m)
// Constraints:
//   (|q_i|^2 - 1) / 2                        = 0   (1 per link)
//   p_{i-1} + l_{i-1} dhat(q_{i-1}) - p_i    = 0   (3 per link, with a surface)  p_i of eq. (2)
//   h(p_j + s_k dhat(q_j))                  <= 0   (1 per contact point k on link j, eq. 3b)
// minimising
//   U = 1/2 sum_i (phi_i - rest_i)^T K_i (phi_i - rest_i) - sum_i <G'_i, Rhat(q_i)> + U_0,
//   phi_i = Log(conj(q_{i-1}) (x) q_i)      the joint's rotation vector in link i-1's frame
// with q_0, p_0 the clamp, (x) the Hamilton product, Rhat(q) = R(q) / |q|^2 the rotation of q,
// R(q) = (w^2 - |v|^2) I + 2 v v^T + 2 w hat(v), dhat(q) = Rhat(q) e3, and Log(r) =
// 2 atan2(|v|, w) v / |v| (the rotation vector of r / |r|, |phi| < 2 pi: the quaternion's
// sign follows the joint past pi). Every function of q_i is invariant to |q_i| (each load
// and position term a Rayleigh quotient q^T A q / q^T q), so the norm constraints only fix
// the scale: an iterate off them gains nothing, and their multipliers are zero. The loads
// are affine in every pose (model/kinematics.h AffineLoadCoefficients); with
// p_j = p_0 + sum_{i<j} l_i dhat(q_i) they fold into G'_i = G_i + l_i F_{i+1} e3^T, F_{i+1}
// the total force on links i+1..n, and U_0, the constant of link 0. So U is a sum of one
// term per joint in (q_{i-1}, q_i) and one per link, the equalities couple neighbours, and a
// contact touches one link's (p_j, q_j).
//
// Why this lifting and not phi, R_i (9) and p_i with R_i = R_{i-1} Exp(phi_i) as equalities:
// MUMPS's cost here is per row of the KKT matrix, not per flop (measured: about 5,000
// instructions a row and factorisation on these chains). In free space this is 5 rows a
// joint (4 variables, 1 equality) against 27 (15 and 12), or 17 with quaternions in place of
// matrices (phi, q, p: 10 and 7); with a surface, 11. theta is read back as phi_i =
// Log(conj(q_{i-1}) (x) q_i), exact for |phi_i| < 2 pi.
//
// Multipliers (Ipopt's sign: the Lagrangian is obj_factor U + y^T c): y = [nu_1 (, y^p_1),
// ..., nu_n (, y^p_n), lambda_1..m], lambda_k the contact forces of eq. (8) (N).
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

  /// The problem of `model` at currents u (3 per actuator). The model must outlive it.
  LiftedNlp(const Model& model, const VectorXd& u);

  int num_joints() const { return n_; }
  /// Whether the positions p_i are variables (the model has a surface).
  bool has_positions() const { return positions_; }
  int num_variables() const { return var_stride_ * n_; }
  int num_equalities() const { return row_stride_ * n_; }
  int num_constraints() const { return row_stride_ * n_ + m_; }
  /// Indices of link i's variables (i = 1..n) and rows, and of contact k's row.
  int QuatIndex(int i) const { return var_stride_ * (i - 1); }
  int PosIndex(int i) const { return var_stride_ * (i - 1) + 4; }
  int NormRow(int i) const { return row_stride_ * (i - 1); }
  int PosRow(int i) const { return row_stride_ * (i - 1) + 1; }
  int ContactRow(int k) const { return row_stride_ * n_ + k; }

  /// The fixed sparsity: C-style triplets of the constraint Jacobian and of the lower
  /// triangle (row >= column) of the Lagrangian's Hessian, each entry once.
  const std::vector<int>& jacobian_rows() const { return jac_rows_; }
  const std::vector<int>& jacobian_cols() const { return jac_cols_; }
  const std::vector<int>& hessian_rows() const { return hess_rows_; }
  const std::vector<int>& hessian_cols() const { return hess_cols_; }

  /// The point of configuration theta (3n) by forward kinematics: unit quaternions, every
  /// equality holds.
  VectorXd Lift(const VectorXd& theta) const;
  /// theta (3n) of a point: phi_i = Log(conj(q_{i-1}) (x) q_i).
  VectorXd Theta(const Eigen::Ref<const VectorXd>& x) const;

  /// Sets the point x of every evaluation below: every joint's Log and its derivatives, the
  /// contact points and h, grad h, Hess h there. O(n + contacts). False when a Log is not
  /// defined there (a quaternion at zero, or a joint turned by 2 pi).
  bool SetPoint(const Eigen::Ref<const VectorXd>& x);

  /// U (J) at the point: absolute, as Energy() at theta when x = Lift(theta).
  double Objective() const;
  void ObjectiveGradient(Eigen::Ref<VectorXd> grad) const;
  /// c (the equalities, then h_k (m) per contact point).
  void Constraints(Eigen::Ref<VectorXd> g) const;
  /// The values of the Jacobian's triplets, in the order of jacobian_rows().
  void JacobianValues(Eigen::Ref<VectorXd> values) const;
  /// The values of the lower triangle of obj_factor Hess U + sum_r y_r Hess c_r, in the
  /// order of hessian_rows(); y has num_constraints() entries.
  void HessianValues(double obj_factor, const Eigen::Ref<const VectorXd>& y,
                     Eigen::Ref<VectorXd> values) const;

  /// The multipliers y (num_constraints()) that, with the contact forces lambda (m), make
  /// the Lagrangian stationary in every p_i (one backward pass from the tip: y^p_i is the
  /// total contact force on links i..n) and in the radial direction of every q_i (nu_i, 0).
  /// What is left of its gradient is tangent to the unit quaternions: the reduced gradient
  /// of eq. (8) in the lifted coordinates. O(n).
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
  bool positions_;
  int var_stride_, row_stride_;
  Vec4 q_base_;
  std::vector<Mat4> load_form_;  // Q(G'_i): <G'_i, R(q)> = q^T Q(G'_i) q, i = 1..n
  double base_energy_ = 0.0;     // U_0 (J)
  std::vector<std::vector<int>> contacts_on_link_;  // k of every contact point, per link
  bool curved_ = false;          // the surface has a Hessian

  // The point (SetPoint).
  VectorXd x_;
  struct Joint {
    Vec4 r;                             // conj(q_{i-1}) (x) q_i
    Vec3 phi;                           // Log(r)
    Eigen::Matrix<double, 3, 4> D;      // dphi/dr
    double g_w, g_u, g_ww, g_wu, g_uu;  // phi = g(w, |v|^2) v: g's derivatives
    Vec3 mu;                            // K (phi - rest) (N m)
    Vec4 gamma;                         // dE/dr = D^T mu
  };
  std::vector<Joint> joint_;            // i = 1..n (slot 0 unused)
  std::vector<Vec3> contact_point_;     // q_k (m)
  std::vector<SurfaceValue> contact_;
  mutable std::vector<Mat4> diagonal_;  // scratch: the Hessian's (q_i, q_i) blocks

  std::vector<int> jac_rows_, jac_cols_, hess_rows_, hess_cols_;
};

}  // namespace cathplan
