// The KKT matrix of eq. (8) at a point (theta, lambda), factorised once, solved for many
// right-hand sides: the Newton step and the quasistatic Jacobian share it.
//
//   free:     H_L dtheta = r                                  (N = 3n unknowns)
//   contact:  [ H_L  a ] [dtheta ]   [r]                      a = grad h
//             [ a^T  0 ] [dlambda] = [s]                      (N + 1 unknowns)
//
// H_L = Hess U + lambda Hess h: Data must hold ComputeLoads(f_tip = lambda n).
//
// Two backends behind one interface:
//  - kDense: the N x N Hessian, Cholesky of H_L + rho a a^T (which also proves the reduced
//    Hessian positive definite), or a full-pivot LU when it is indefinite. O(n^3).
//  - kStructured: the same lifted system solved by block elimination from base to tip
//    (block-tridiagonal in per-joint 9-vectors z_i = [dtheta_i, W_i, V_i], 9 x 9 pivots),
//    and the contact row by bordering: O(n), no allocation after the first call.
//  - kSparse: the Hessian's nested structure H_ij = -S_i^T T_max(i,j)^(T) S_j lifted into
//    per-joint unknowns W_i = sum_{j<i} S_j dtheta_j and V_i = sum_{j>i} T_j S_j dtheta_j,
//    which makes the system block-banded plus one dense row and column: O(n) non-zeros,
//    factorised by UMFPACK (unsymmetric LU; the lifted system is not symmetric) with its
//    symbolic analysis cached across factorisations of the same pattern.
#pragma once

#include <memory>
#include <string>

#include "model/kinematics.h"

namespace cathplan {

enum class KktBackend { kAuto, kDense, kSparse, kStructured };

const char* KktBackendName(KktBackend backend);
/// "auto", "dense", "structured", "sparse" -> backend; false if unknown.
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

  /// Assembles and factorises at `data`. `active`: the contact row is in. Returns false
  /// when the matrix is singular (to working precision).
  bool Factorize(const Model& model, const Data& data, bool active);

  /// Whether the point is a strict minimum (H_L, or the reduced Hessian in contact,
  /// positive definite), proven by a factorisation; false when it cannot be proven. May
  /// replace the current factorisation.
  bool ProveStable(const Model& model, const Data& data, bool active);

  /// Solves for the columns of rhs ((N + active) x k) into *x (same shape).
  void Solve(const MatrixXd& rhs, MatrixXd* x);
  void Solve(const VectorXd& rhs, VectorXd* x);

  /// Whether H_L (free) or the reduced Hessian (contact) is positive definite, proven by
  /// the factorisation: dense by Cholesky, structured by the inertia of a block LDL^T.
  /// Sparse path: unknown (returns false).
  bool known_positive_definite() const { return known_pd_; }
  bool active() const { return active_; }
  /// Whether the last Factorize (or ProveStable) left a factorisation that Solve can use
  /// at the point it was given (ProveStable's free-space structured path does not).
  bool factorized() const { return factorized_; }
  KktBackend backend() const { return backend_; }
  /// Non-zeros of the matrix factorised last (dense: (N + active)^2).
  long nonzeros() const { return nonzeros_; }

 private:
  bool FactorizeAt(const Model& model, const Data& data, bool active);
  struct Dense;
  struct Sparse;
  struct Structured;
  KktBackend backend_;
  int N_;
  bool active_ = false;
  bool known_pd_ = false;
  bool factorized_ = false;
  long nonzeros_ = 0;
  std::unique_ptr<Dense> dense_;
  std::unique_ptr<Sparse> sparse_;
  std::unique_ptr<Structured> structured_;
};

}  // namespace cathplan
