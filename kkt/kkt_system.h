// The KKT matrix of eq. (8) at a point (theta, lambda), factorised once, solved for many
// right-hand sides: the Newton step and the quasistatic Jacobian share it.
//
//   free:     H_L dtheta = r                                  (N = 3n unknowns)
//   contact:  [ H_L  A ] [dtheta ]   [r]                      A = [grad h_k], k active
//             [ A^T  0 ] [dlambda] = [s]                      (N + a unknowns)
//
// H_L = Hess U + sum_k lambda_k Hess h_k: Data must hold ComputeLagrangianLoads(lambda). On a curved
// surface H_L has the curvature term sum_k lambda_k J_k^T (Hess h)(q_k) J_k, of rank at most
// 3 per contact (contact.md); it is carried as a border: with the eigen-decomposition
// lambda_k Hess h(q_k) = Q_k L_k Q_k^T (non-zero eigenvalues only), U = [J_k^T Q_k] and
// L = diag(L_k), the symmetric system
//
//   [ H_0  U       A ] [dtheta]   [r]      H_0: H_L without the curvature term
//   [ U^T -L^-1    0 ] [w     ] = [0]      (w = L U^T dtheta)
//   [ A^T  0       0 ] [dlambda]  [s]
//
// has the same dtheta and dlambda, and In(KKT) = In(H_0) + In(S) - In(-L^-1) with S its
// Schur complement on the border (Sylvester), which proves stability in O(n).
//
// Three backends behind one interface:
//  - kDense: the N x N Hessian of the Lagrangian (curvature included), Cholesky of
//    H_L + rho A A^T (which also proves the reduced Hessian positive definite, Finsler), or
//    a full-pivot LU of the whole matrix when it is indefinite. O(n^3).
//  - kStructured: H_0 solved by block elimination from base to tip (block-tridiagonal in
//    per-joint 9-vectors z_i = [dtheta_i, W_i, V_i], 6 x 6 pivots), the border by its
//    Schur complement: O(n (1 + border)), no allocation after the first call.
//  - kSparse: the Hessian's nested structure H_ij = -S_i^T T_max(i,j)^(T) S_j lifted into
//    per-joint unknowns W_i = sum_{j<i} S_j dtheta_j and V_i = sum_{j>i} T_j S_j dtheta_j,
//    which makes H_0 block-banded, plus the border's rows and columns: O(n) non-zeros,
//    factorised by UMFPACK (unsymmetric LU; the lifted system is not symmetric) with its
//    symbolic analysis cached across factorisations of the same pattern.
#pragma once

#include <memory>
#include <vector>

#include "model/kinematics.h"

namespace cathplan {

enum class KktBackend { kAuto, kDense, kSparse, kStructured };

const char* KktBackendName(KktBackend backend);
/// "auto", "dense", "sparse", "structured" -> backend; false if unknown.
bool ParseKktBackendName(const std::string& name, KktBackend* backend);

/// From this many joints on kAuto picks the structured path, below it the dense one.
/// Measured (README § Benchmarks): at n = 9 dense is faster (Jacobians 9.5 vs 16 us), at
/// n = 25 and beyond structured. The sparse (UMFPACK) path is never the fastest: it is kept
/// as the general-purpose reference that the structured elimination is checked against.
inline constexpr int kStructuredKktMinJoints = 20;

class KktSystem {
 public:
  explicit KktSystem(const Model& model, KktBackend backend = KktBackend::kAuto);
  ~KktSystem();
  KktSystem(const KktSystem&) = delete;
  KktSystem& operator=(const KktSystem&) = delete;

  /// Assembles and factorises at `data` with the constraint rows of the contact points
  /// `active` (in this order). Returns false when the matrix is singular (to working
  /// precision), e.g. for dependent constraint gradients.
  bool Factorize(const Model& model, const Data& data, const std::vector<int>& active);
  /// The tip's contact alone, or free space.
  bool Factorize(const Model& model, const Data& data, bool tip_active) {
    return Factorize(model, data, tip_active ? std::vector<int>{0} : std::vector<int>{});
  }

  /// Whether the point is a strict minimum (H_L, or the reduced Hessian on the tangent space
  /// of the active constraints, positive definite), proven by a factorisation; false when
  /// it cannot be proven. May replace the current factorisation.
  bool ProveStable(const Model& model, const Data& data, const std::vector<int>& active);
  bool ProveStable(const Model& model, const Data& data, bool tip_active) {
    return ProveStable(model, data, tip_active ? std::vector<int>{0} : std::vector<int>{});
  }

  /// Solves for the columns of rhs ((N + a) x k) into *x (same shape).
  void Solve(const MatrixXd& rhs, MatrixXd* x);
  void Solve(const VectorXd& rhs, VectorXd* x);

  /// Whether H_L (free) or the reduced Hessian (contact) is positive definite, proven by
  /// the factorisation: dense by Cholesky, structured by the inertia. Sparse path: unknown
  /// (returns false).
  bool known_positive_definite() const { return known_pd_; }
  /// The number of constraint rows a of the last factorisation.
  int num_active() const { return static_cast<int>(active_.size()); }
  bool active() const { return !active_.empty(); }
  const std::vector<int>& active_contacts() const { return active_; }
  KktBackend backend() const { return backend_; }
  /// Non-zeros of the matrix factorised last (dense: (N + a)^2).
  long nonzeros() const { return nonzeros_; }
  /// Whether the last Factorize succeeded (Solve may be called), and the configuration
  /// theta it was at: a caller may solve with it at a nearby point (a chord step).
  bool factorized() const { return factorized_; }
  const VectorXd& factorized_theta() const { return factorized_theta_; }

 private:
  bool FactorizeImpl(const Model& model, const Data& data, const std::vector<int>& active);
  struct Border;
  struct Dense;
  struct Sparse;
  struct Structured;
  KktBackend backend_;
  int N_;
  std::vector<int> active_;
  bool known_pd_ = false;
  bool factorized_ = false;
  VectorXd factorized_theta_;
  long nonzeros_ = 0;
  std::unique_ptr<Border> border_;
  std::unique_ptr<Dense> dense_;
  std::unique_ptr<Sparse> sparse_;
  std::unique_ptr<Structured> structured_;
};

}  // namespace cathplan
