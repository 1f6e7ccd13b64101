// A Cholesky factorisation for the dense KKT backend's sizes (kkt_system.h), shared by the
// solves that factorise small Hessians of their own (kkt/sequence.cc's pinned stick test).
#pragma once

#include <cmath>

#include "model/kinematics.h"

namespace cathplan {

// H = L L^T of a small symmetric positive definite matrix of 3 x 3 blocks (N = 3n, the
// joints' blocks), in place in the lower triangle: a right-looking block Cholesky whose
// block products are fixed-size (unrolled) 3 x 3 ones. At the dense backend's sizes (n < 20)
// this is several times cheaper than Eigen's dynamic-size LLT (which also computes the
// matrix's L1 norm), and nothing is allocated after the first call of a size.
struct SmallCholesky {
  MatrixXd L;  // the lower triangle holds the factor; the strict upper part is stale

  using Block = Eigen::Block<MatrixXd, 3, 3>;
  Block B(int I, int J) { return L.block<3, 3>(3 * I, 3 * J); }
  auto B(int I, int J) const { return L.block<3, 3>(3 * I, 3 * J); }

  // The lower Cholesky factor of the 3 x 3 block D (its lower triangle) in place; false
  // when a pivot is not positive (or not a number).
  static bool Chol3(Block D) {
    const double d0 = D(0, 0);
    if (!(d0 > 0.0)) return false;
    const double l00 = std::sqrt(d0), l10 = D(1, 0) / l00, l20 = D(2, 0) / l00;
    const double d1 = D(1, 1) - l10 * l10;
    if (!(d1 > 0.0)) return false;
    const double l11 = std::sqrt(d1), l21 = (D(2, 1) - l20 * l10) / l11;
    const double d2 = D(2, 2) - l20 * l20 - l21 * l21;
    if (!(d2 > 0.0)) return false;
    D << l00, 0.0, 0.0, l10, l11, 0.0, l20, l21, std::sqrt(d2);
    return true;
  }

  // The inverse of a lower triangular 3 x 3 block (non-zero diagonal).
  static Mat3 LowerInverse(const Eigen::Block<MatrixXd, 3, 3>& D) {
    const double i00 = 1.0 / D(0, 0), i11 = 1.0 / D(1, 1), i22 = 1.0 / D(2, 2);
    const double i10 = -D(1, 0) * i00 * i11;
    const double i21 = -D(2, 1) * i11 * i22;
    const double i20 = -(D(2, 0) * i00 + D(2, 1) * i10) * i22;
    Mat3 inv;
    inv << i00, 0.0, 0.0, i10, i11, 0.0, i20, i21, i22;
    return inv;
  }

  // False when a pivot is not positive (or not a number): not positive definite. Reads
  // M's lower triangle only (and the diagonal blocks' lower parts).
  bool Compute(const MatrixXd& M) {
    L = M;
    return FactorInPlace();
  }
  // The same of the matrix already in L (a caller that assembles it there saves a copy).
  bool FactorInPlace() {
    const int n = static_cast<int>(L.rows()) / 3;
    for (int K = 0; K < n; ++K) {
      if (!Chol3(B(K, K))) return false;
      // L_IK = A_IK L_KK^-T.
      const Mat3 LKK_inv_t = LowerInverse(B(K, K)).transpose();
      for (int I = K + 1; I < n; ++I) B(I, K) = B(I, K) * LKK_inv_t;
      // The trailing blocks: A_IJ -= L_IK L_JK^T, I >= J > K.
      for (int J = K + 1; J < n; ++J) {
        const Mat3 LJK_t = B(J, K).transpose();
        for (int I = J; I < n; ++I) B(I, J).noalias() -= B(I, K) * LJK_t;
      }
    }
    return true;
  }
  // A pivot ratio beyond 1/eps is singular to working precision.
  bool WellConditioned() const {
    const auto diag = L.diagonal();
    const double lo = diag.minCoeff(), hi = diag.maxCoeff();
    return !(lo * lo < 1e-14 * hi * hi);
  }
  // x <- (L L^T)^-1 x, x of N entries.
  void SolveInPlace(double* px) const {
    const int n = static_cast<int>(L.rows()) / 3;
    Eigen::Map<VectorXd> x(px, 3 * n);
    for (int K = 0; K < n; ++K) {  // L y = x
      Vec3 y = x.segment<3>(3 * K);
      const auto D = B(K, K);
      y[0] /= D(0, 0);
      y[1] = (y[1] - D(1, 0) * y[0]) / D(1, 1);
      y[2] = (y[2] - D(2, 0) * y[0] - D(2, 1) * y[1]) / D(2, 2);
      x.segment<3>(3 * K) = y;
      for (int I = K + 1; I < n; ++I) x.segment<3>(3 * I).noalias() -= B(I, K) * y;
    }
    for (int K = n - 1; K >= 0; --K) {  // L^T x = y
      Vec3 z = x.segment<3>(3 * K);
      for (int I = K + 1; I < n; ++I) z.noalias() -= B(I, K).transpose() * x.segment<3>(3 * I);
      const auto D = B(K, K);
      z[2] /= D(2, 2);
      z[1] = (z[1] - D(2, 1) * z[2]) / D(1, 1);
      z[0] = (z[0] - D(1, 0) * z[1] - D(2, 0) * z[2]) / D(0, 0);
      x.segment<3>(3 * K) = z;
    }
  }
  // X <- (L L^T)^-1 X, all columns at once: each block of L is loaded once for every
  // column rather than once per column (the Jacobians' right-hand sides, one per current).
  // The block products are of fixed size (3 x 3 times 3 x k, unrolled) for the column
  // counts of actuators (k <= 12), of dynamic size beyond.
  void SolveInPlace(MatrixXd* X) const {
    switch (X->cols()) {
      case 0: return;
      case 1: SolveInPlace(X->data()); return;
      case 2: SolveColumns<2>(X); return;
      case 3: SolveColumns<3>(X); return;
      case 4: SolveColumns<4>(X); return;
      case 5: SolveColumns<5>(X); return;
      case 6: SolveColumns<6>(X); return;
      case 7: SolveColumns<7>(X); return;
      case 8: SolveColumns<8>(X); return;
      case 9: SolveColumns<9>(X); return;
      case 10: SolveColumns<10>(X); return;
      case 11: SolveColumns<11>(X); return;
      case 12: SolveColumns<12>(X); return;
      default: SolveColumns<Eigen::Dynamic>(X); return;
    }
  }

 private:
  template <int Cols>
  void SolveColumns(MatrixXd* X) const {
    const int n = static_cast<int>(L.rows()) / 3;
    Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, Cols>> x(X->data(), X->rows(), X->cols());
    for (int K = 0; K < n; ++K) {  // L Y = X
      auto y = x.template middleRows<3>(3 * K);
      const auto D = B(K, K);
      y.row(0) /= D(0, 0);
      y.row(1) = (y.row(1) - D(1, 0) * y.row(0)) / D(1, 1);
      y.row(2) = (y.row(2) - D(2, 0) * y.row(0) - D(2, 1) * y.row(1)) / D(2, 2);
      const Eigen::Matrix<double, 3, Cols> yK = y;
      for (int I = K + 1; I < n; ++I) x.template middleRows<3>(3 * I).noalias() -= B(I, K) * yK;
    }
    for (int K = n - 1; K >= 0; --K) {  // L^T X = Y
      Eigen::Matrix<double, 3, Cols> z = x.template middleRows<3>(3 * K);
      for (int I = K + 1; I < n; ++I) z.noalias() -= B(I, K).transpose() * x.template middleRows<3>(3 * I);
      const auto D = B(K, K);
      z.row(2) /= D(2, 2);
      z.row(1) = (z.row(1) - D(2, 1) * z.row(2)) / D(1, 1);
      z.row(0) = (z.row(0) - D(1, 0) * z.row(1) - D(2, 0) * z.row(2)) / D(0, 0);
      x.template middleRows<3>(3 * K) = z;
    }
  }
};

}  // namespace cathplan
