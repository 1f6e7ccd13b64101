#include "kkt/kkt_system.h"

#include "kkt/small_cholesky.h"

#include <cmath>
#include <limits>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <suitesparse/umfpack.h>

namespace cathplan {

// ------------------------------------------------------------------------------ border
// The constraint columns A and the curvature factors U, L of the header's bordered system:
// B = [U A], D = diag(-1 / L, 0). Column c is non-zero in its first rows[c] rows only (the
// joints up to its contact point's link).
struct KktSystem::Border {
  MatrixXd A;             // N x a
  MatrixXd B;             // N x (r + a)
  VectorXd D;             // r + a
  VectorXd L;             // r
  std::vector<int> rows;  // r + a
  int r = 0, a = 0;

  void Build(const Model& model, const Data& data, const std::vector<int>& active,
             bool curvature, double hessian_scale) {
    const int N = model.num_dofs(), n = model.num_joints();
    ContactGradients(model, data, active, &A);
    a = static_cast<int>(active.size());
    std::vector<VectorXd> u_cols;
    std::vector<double> l_vals;
    std::vector<int> u_rows;
    if (curvature && HasContactCurvature(model, data)) {
      MatrixXd J(3, N);
      for (int k = 0; k < model.num_contacts(); ++k) {
        const double lk = data.contact_lambda[k];
        if (lk == 0.0) continue;
        const int cols = 3 * std::min(model.contacts[k].link, n);
        if (cols == 0) continue;
        ContactPointJacobian(model, data, k, J);
        const Eigen::SelfAdjointEigenSolver<Mat3> eig(lk * data.contact[k].hess);
        const double emax = eig.eigenvalues().cwiseAbs().maxCoeff();
        for (int e = 0; e < 3; ++e) {
          const double ev = eig.eigenvalues()[e];
          if (!(std::abs(ev) > 1e-12 * emax)) continue;
          VectorXd col = J.transpose() * eig.eigenvectors().col(e);
          // A term below round-off of the Hessian is left out (a contact force ~0).
          if (std::abs(ev) * col.squaredNorm() <= 1e-15 * hessian_scale) continue;
          u_cols.push_back(std::move(col));
          l_vals.push_back(ev);
          u_rows.push_back(cols);
        }
      }
    }
    r = static_cast<int>(u_cols.size());
    B.resize(N, r + a);
    D.resize(r + a);
    L.resize(r);
    rows.assign(r + a, 0);
    for (int c = 0; c < r; ++c) {
      B.col(c) = u_cols[c];
      L[c] = l_vals[c];
      D[c] = -1.0 / l_vals[c];
      rows[c] = u_rows[c];
    }
    for (int c = 0; c < a; ++c) {
      B.col(r + c) = A.col(c);
      D[r + c] = 0.0;
      rows[r + c] = 3 * std::min(model.contacts[active[c]].link, n);
    }
  }
};

// ------------------------------------------------------------------------------- dense
namespace {

// Whether every entry is finite, without Eigen's allFinite() (which builds x - x twice):
// x * 0 is 0 for a finite x and NaN otherwise.
bool AllFinite(const MatrixXd& M) {
  double acc = 0.0;
  const double* x = M.data();
  for (Eigen::Index k = 0; k < M.size(); ++k) acc += x[k] * 0.0;
  return acc == 0.0;
}

}  // namespace

struct KktSystem::Dense {
  MatrixXd H;              // H_L
  SmallCholesky llt;       // of H_L, or of H_L + rho A A^T
  Eigen::FullPivLU<MatrixXd> lu;  // of the whole KKT matrix, when H_L is indefinite
  bool use_lu = false;
  double rho = 0.0;
  // The factor f of rho = f max|H_ii| / |A|^2 that made the last factorisation positive
  // definite (0: H_L alone was): tried first, since successive Newton iterates and
  // equilibria of a sequence need the same shift (each failed Cholesky costs a whole one).
  double last_f = 0.0;
  MatrixXd Minv_A;         // (H + rho A A^T)^-1 A
  MatrixXd S;              // A^T (H + rho A A^T)^-1 A
  Eigen::LLT<MatrixXd> schur;  // of S
  VectorXd r, y;           // scratch of Solve
  MatrixXd R, Y;
};

// ------------------------------------------------------------------------------ sparse
struct KktSystem::Sparse {
  // CSC of the lifted matrix; unknowns per joint i: [dtheta_i, W_i, V_i], then dlambda.
  std::vector<SuiteSparse_long> Ap, Ai;
  std::vector<double> Ax;
  int dim = 0;
  bool have_pattern = false;
  void* symbolic = nullptr;
  void* numeric = nullptr;
  double control[UMFPACK_CONTROL];
  double info[UMFPACK_INFO];
  std::vector<double> b, x;
  // Triplets before compression: kept to reuse the sort order.
  std::vector<long> slot;  // position in Ax of each assembled triplet, in assembly order
  std::vector<long> rows, cols;  // the triplets of the last assembly
  std::vector<double> vals;
  std::vector<int> border_rows;  // the border's pattern the symbolic analysis is of
  int border_r = 0;

  Sparse() { umfpack_dl_defaults(control); }
  ~Sparse() { Release(true); }
  void Release(bool symbolic_too) {
    if (numeric) umfpack_dl_free_numeric(&numeric);
    numeric = nullptr;
    if (symbolic_too && symbolic) umfpack_dl_free_symbolic(&symbolic);
    if (symbolic_too) symbolic = nullptr;
  }
};

// --------------------------------------------------------------------------- structured
// Unknowns z_i = [dtheta_i; W_i; V_i] (9), rows as in AssembleLifted:
//   A_i z_{i-1} + B_i z_i + C_i z_{i+1} = d_i,
// A_i only in the W rows (-S_{i-1} on dtheta_{i-1}, -I on W_{i-1}), C_i only in the V rows
// (-T_{i+1} S_{i+1} on dtheta_{i+1}, -I on V_{i+1}). Block Thomas elimination with
// partially pivoted 9 x 9 LUs of the Schur complements M_i = B_i - A_i M_{i-1}^-1 C_{i-1}.
struct KktSystem::Structured {
  using Mat9 = Eigen::Matrix<double, 9, 9>;
  using Vec9 = Eigen::Matrix<double, 9, 1>;
  using Mat6 = Eigen::Matrix<double, 6, 6>;
  // M_i's V rows are always [0 0 I] (no update reaches them), so M_i z = d is solved as
  // z_V = d_V, then the 6 x 6 system of its [dtheta, W] rows.
  std::vector<Eigen::PartialPivLU<Mat6>> lu;  // of M_i's leading 6 x 6 block
  std::vector<Eigen::Matrix<double, 6, 3>> M12;  // M_i's [dtheta, W] rows, V columns

  Vec9 SolveM(int i, const Vec9& d) const {
    Vec9 out;
    out.tail<3>() = d.tail<3>();
    out.head<6>() = lu[i].solve(d.head<6>() - M12[i] * d.tail<3>());
    return out;
  }
  std::vector<Mat9> Cp;                       // M_i^-1 C_i
  std::vector<Mat3> S_prev;                   // S_{i-1} (the A_i block), i >= 2
  std::vector<Mat3> H_diag;                   // H_ii
  std::vector<Vec9> dp;                       // forward-substituted right-hand side
  std::vector<Vec9> z;
  MatrixXd Y;                                 // H_0^-1 B
  MatrixXd schur_vectors;                     // of the border's Schur complement D - B^T Y
  VectorXd schur_values;
  VectorXd y, t;                              // scratch of Solve
  int n = 0;

  // x = H_0^-1 r (3n), by the elimination.
  void SolveH0(const Eigen::Ref<const VectorXd>& r, Eigen::Ref<VectorXd> x) {
    Forward(r);
    for (int i = 1; i <= n; ++i) x.segment<3>(3 * (i - 1)) = z[i].head<3>();
  }

  void Forward(const Eigen::Ref<const VectorXd>& r) {
    for (int i = 1; i <= n; ++i) {
      Vec9 d = Vec9::Zero();
      d.head<3>() = r.segment<3>(3 * (i - 1));
      if (i > 1) {
        // d_i - A_i d'_{i-1}: only the W rows of A_i are non-zero.
        d.segment<3>(3) += S_prev[i] * dp[i - 1].head<3>() + dp[i - 1].segment<3>(3);
      }
      dp[i] = SolveM(i, d);
    }
    z[n] = dp[n];
    for (int i = n - 1; i >= 1; --i) {
      // Cp's W columns are zero.
      z[i] = dp[i] - Cp[i].leftCols<3>() * z[i + 1].head<3>() - Cp[i].rightCols<3>() * z[i + 1].tail<3>();
    }
  }
};

namespace {

// Inertia of H, by Sylvester's law, from a symmetric block LDL^T of H itself eliminated
// from the tip inwards: with u_j = S_j and v_j = T_j S_j (H_ij = -u_i^T v_j, i < j), the
// Schur complements stay of that form with v'_j = v_j + P u_j and pivots
// D'_j = H_jj - u_j^T P u_j, where P accumulates v' D'^-1 v'^T. O(n), 3 x 3 pivots.
void StructuredInertia(const Data& data, const std::vector<Mat3>& H_diag, int* negative,
                       bool* singular) {
  const int n = static_cast<int>(H_diag.size()) - 1;
  *negative = 0;
  *singular = false;
  Mat3 P = Mat3::Zero();
  for (int j = n; j >= 1; --j) {
    const Mat3& u = data.S[j];
    Mat3 Dp = H_diag[j] - u.transpose() * P * u;
    Dp = 0.5 * (Dp + Dp.transpose());
    const Mat3 vp = data.T[j] * u + P * u;
    // Pivoted LDL^T of the 3 x 3 pivot: its D has the pivot's inertia (Sylvester).
    const Eigen::LDLT<Mat3> ldlt(Dp);
    const Eigen::Vector3d dv = ldlt.vectorD();
    const double scale = std::max(1e-300, Dp.cwiseAbs().maxCoeff());
    for (int k = 0; k < 3; ++k) {
      if (!(std::abs(dv[k]) > 1e-12 * scale)) *singular = true;
      if (dv[k] < 0.0) ++*negative;
    }
    if (*singular) return;
    P += vp * ldlt.solve(vp.transpose());
  }
}

}  // namespace

const char* KktBackendName(KktBackend backend) {
  switch (backend) {
    case KktBackend::kAuto: return "auto";
    case KktBackend::kDense: return "dense";
    case KktBackend::kSparse: return "sparse";
    case KktBackend::kStructured: return "structured";
  }
  return "unknown";
}

bool ParseKktBackendName(const std::string& name, KktBackend* backend) {
  for (KktBackend b : {KktBackend::kAuto, KktBackend::kDense, KktBackend::kSparse,
                       KktBackend::kStructured}) {
    if (name == KktBackendName(b)) {
      *backend = b;
      return true;
    }
  }
  return false;
}

KktSystem::KktSystem(const Model& model, KktBackend backend)
    : backend_(backend), N_(model.num_dofs()), border_(std::make_unique<Border>()) {
  if (backend_ == KktBackend::kAuto) {
    backend_ = model.num_joints() < kStructuredKktMinJoints ? KktBackend::kDense : KktBackend::kStructured;
  }
  if (backend_ == KktBackend::kDense) {
    dense_ = std::make_unique<Dense>();
  } else if (backend_ == KktBackend::kStructured) {
    structured_ = std::make_unique<Structured>();
    const int n = model.num_joints();
    Structured& st = *structured_;
    st.n = n;
    st.lu.resize(n + 1);
    st.M12.assign(n + 1, Eigen::Matrix<double, 6, 3>::Zero());
    st.H_diag.assign(n + 1, Mat3::Zero());
    st.Cp.assign(n + 1, Structured::Mat9::Zero());
    st.S_prev.assign(n + 1, Mat3::Zero());
    st.dp.assign(n + 1, Structured::Vec9::Zero());
    st.z.assign(n + 1, Structured::Vec9::Zero());
  } else {
    sparse_ = std::make_unique<Sparse>();
  }
}

KktSystem::~KktSystem() = default;

namespace {

// Assembles the lifted matrix as (row, col, value) in a fixed order, so that the pattern
// and the order are the same on every call with the same n and border pattern. The border
// (columns B, diagonal D) follows the 9n lifted unknowns.
template <typename Emit>
void AssembleLifted(const Model& model, const Data& data, const MatrixXd& B, const VectorXd& D,
                    const std::vector<int>& border_rows, Emit&& emit) {
  const int n = model.num_joints();
  auto th = [](int i) { return 9 * (i - 1); };      // dtheta_i
  auto W = [](int i) { return 9 * (i - 1) + 3; };   // W_i
  auto V = [](int i) { return 9 * (i - 1) + 6; };   // V_i
  auto block = [&](int r0, int c0, const Mat3& M) {
    for (int c = 0; c < 3; ++c)
      for (int r = 0; r < 3; ++r) emit(r0 + r, c0 + c, M(r, c));
  };
  const Mat3 I = Mat3::Identity();
  for (int i = 1; i <= n; ++i) {
    const Mat3 St = data.S[i].transpose();
    // Row dtheta_i: H_ii dtheta_i - S_i^T V_i - S_i^T T_i^T W_i + B_i z = r_i.
    block(th(i), th(i), HessianDiagonalBlock(model, data, i));
    block(th(i), V(i), -St);
    block(th(i), W(i), -St * data.T[i].transpose());
    // Row W_i: W_i - W_{i-1} - S_{i-1} dtheta_{i-1} = 0  (W_1 = 0).
    block(W(i), W(i), I);
    if (i > 1) {
      block(W(i), W(i - 1), -I);
      block(W(i), th(i - 1), -data.S[i - 1]);
    }
    // Row V_i: V_i - V_{i+1} - T_{i+1} S_{i+1} dtheta_{i+1} = 0  (V_n = 0).
    block(V(i), V(i), I);
    if (i < n) {
      block(V(i), V(i + 1), -I);
      block(V(i), th(i + 1), -data.T[i + 1] * data.S[i + 1]);
    }
  }
  const int base = 9 * n;
  for (int c = 0; c < B.cols(); ++c) {
    for (int row = 0; row < border_rows[c]; ++row) {
      const int lifted = 9 * (row / 3) + row % 3;
      emit(lifted, base + c, B(row, c));
      emit(base + c, lifted, B(row, c));
    }
    emit(base + c, base + c, D[c]);
  }
}

// The inertia (negative, zero counts) of a small symmetric matrix from its eigenvalues, and
// whether it is singular to working precision.
void SmallInertia(const VectorXd& eigenvalues, int* negative, bool* singular) {
  const double scale = eigenvalues.size() ? eigenvalues.cwiseAbs().maxCoeff() : 0.0;
  *negative = 0;
  *singular = false;
  for (int k = 0; k < eigenvalues.size(); ++k) {
    if (!(std::abs(eigenvalues[k]) > 1e-13 * scale)) *singular = true;
    if (eigenvalues[k] < 0.0) ++*negative;
  }
}

}  // namespace

bool KktSystem::Factorize(const Model& model, const Data& data, const std::vector<int>& active) {
  factorized_ = FactorizeImpl(model, data, active);
  if (factorized_) factorized_theta_ = data.theta;
  return factorized_;
}

bool KktSystem::FactorizeImpl(const Model& model, const Data& data, const std::vector<int>& active) {
  active_ = active;
  known_pd_ = false;
  const int a = static_cast<int>(active.size());
  Border& bd = *border_;

  if (dense_) {
    Dense& d = *dense_;
    d.H.resize(N_, N_);
    Hessian(model, data, d.H);  // the curvature term included
    bd.Build(model, data, active, /*curvature=*/false, 0.0);
    const MatrixXd& A = bd.A;
    nonzeros_ = static_cast<long>(N_ + a) * (N_ + a);
    if (!AllFinite(d.H) || !AllFinite(A)) return false;
    d.use_lu = false;
    d.rho = 0.0;
    // H_L positive definite, or, in contact, H_L + rho A A^T for a rho that makes it so
    // when the reduced Hessian is (Finsler's lemma): both prove stability.
    const double scale = std::max(1e-300, d.H.diagonal().cwiseAbs().maxCoeff());
    const double AA = a > 0 ? A.squaredNorm() : 0.0;
    // H + rho A A^T, assembled in the factor's storage, its lower triangle only (all the
    // factorisation reads): column c of A is non-zero in its first rows[c] rows.
    auto try_shift = [&](double f) {
      d.rho = f * scale / AA;
      MatrixXd& M = d.llt.L;
      M = d.H;
      for (int c = 0; c < a; ++c) {
        const int rows = bd.rows[bd.r + c];
        for (int j = 0; j < rows; ++j) {
          const double s = d.rho * A(j, c);
          if (s == 0.0) continue;
          for (int i = j; i < rows; ++i) M(i, j) += s * A(i, c);
        }
      }
      return d.llt.FactorInPlace();
    };
    bool pd = false;
    if (d.last_f > 0.0 && a > 0 && AA > 0.0) pd = try_shift(d.last_f);
    if (!pd) {
      d.rho = 0.0;
      pd = d.llt.Compute(d.H);
      d.last_f = 0.0;
    }
    // Finsler: some rho makes H + rho A A^T positive definite exactly when the reduced
    // Hessian is; try a few, each a hundred times the last.
    for (double f = 1e2; !pd && a > 0 && AA > 0.0 && f <= 1e8; f *= 1e2) {
      pd = try_shift(f);
      if (pd) d.last_f = f;
    }
    if (pd) {
      if (!d.llt.WellConditioned()) return false;
      if (a > 0) {
        d.Minv_A = A;
        d.llt.SolveInPlace(&d.Minv_A);
        d.S.resize(a, a);
        d.S.noalias() = A.transpose() * d.Minv_A;
        d.schur.compute(d.S);
        if (d.schur.info() != Eigen::Success) return false;
        const auto sd = d.schur.matrixLLT().diagonal();
        if (sd.minCoeff() * sd.minCoeff() < 1e-14 * sd.maxCoeff() * sd.maxCoeff()) return false;
      }
      known_pd_ = true;
      return true;
    }
    // Indefinite: factorise the whole KKT matrix.
    d.use_lu = true;
    MatrixXd K = MatrixXd::Zero(N_ + a, N_ + a);
    K.topLeftCorner(N_, N_) = d.H;
    if (a > 0) {
      K.topRightCorner(N_, a) = A;
      K.bottomLeftCorner(a, N_) = A.transpose();
    }
    d.lu.compute(K);
    d.lu.setThreshold(1e-12);
    return d.lu.isInvertible();
  }

  if (structured_) {
    Structured& st = *structured_;
    const int n = st.n;
    using Mat9 = Structured::Mat9;
    const Mat3 I = Mat3::Identity();
    nonzeros_ = 0;
    double hessian_scale = 0.0;
    for (int i = 1; i <= n; ++i) {
      // B_i.
      Mat9 M = Mat9::Zero();
      const Mat3 St = data.S[i].transpose();
      st.H_diag[i] = HessianDiagonalBlock(model, data, i);
      hessian_scale = std::max(hessian_scale, st.H_diag[i].cwiseAbs().maxCoeff());
      M.block<3, 3>(0, 0) = st.H_diag[i];
      M.block<3, 3>(0, 3) = -St * data.T[i].transpose();
      M.block<3, 3>(0, 6) = -St;
      M.block<3, 3>(3, 3) = I;
      M.block<3, 3>(6, 6) = I;
      if (i > 1) {
        // - A_i C'_{i-1}: A_i's W rows are [-S_{i-1}, -I, 0].
        st.S_prev[i] = data.S[i - 1];
        M.middleRows<3>(3) += st.S_prev[i] * st.Cp[i - 1].topRows<3>() + st.Cp[i - 1].middleRows<3>(3);
      }
      st.lu[i].compute(M.topLeftCorner<6, 6>());
      st.M12[i] = M.topRightCorner<6, 3>();
      // A pivot ratio beyond 1/eps is singular to working precision.
      const auto& LU = st.lu[i].matrixLU();
      const double dmax = LU.diagonal().cwiseAbs().maxCoeff(), dmin = LU.diagonal().cwiseAbs().minCoeff();
      if (!(dmin > 1e-13 * dmax) || !std::isfinite(dmax)) return false;
      if (i < n) {
        // C_i: V rows [-T_{i+1} S_{i+1}, 0, -I] in the columns of z_{i+1}, so
        // M_i^-1 C_i = [-X TS, 0, -X] with X = M_i^-1 [0; 0; I]: three solves, not nine.
        Eigen::Matrix<double, 9, 3> X;
        X.bottomRows<3>() = I;
        X.topRows<6>() = -st.lu[i].solve(st.M12[i]);
        st.Cp[i].leftCols<3>() = -X * (data.T[i + 1] * data.S[i + 1]);
        st.Cp[i].middleCols<3>(3).setZero();
        st.Cp[i].rightCols<3>() = -X;
      } else {
        st.Cp[i].setZero();
      }
      nonzeros_ += 9 * 9 + 2 * 9 * 3;
    }
    int negative = 0;
    bool singular = false;
    StructuredInertia(data, st.H_diag, &negative, &singular);
    bd.Build(model, data, active, /*curvature=*/true, hessian_scale);
    const int nb = bd.r + bd.a;
    if (nb == 0) {
      known_pd_ = !singular && negative == 0;
      return true;
    }
    if (!bd.B.allFinite()) return false;
    // The border: Y = H_0^-1 B, Schur complement D - B^T Y (symmetric, (r + a) square).
    st.Y.resize(N_, nb);
    for (int c = 0; c < nb; ++c) st.SolveH0(bd.B.col(c), st.Y.col(c));
    MatrixXd S = -bd.B.transpose() * st.Y;
    S.diagonal() += bd.D;
    S = 0.5 * (S + S.transpose());
    const Eigen::SelfAdjointEigenSolver<MatrixXd> eig(S);
    if (eig.info() != Eigen::Success) return false;
    st.schur_vectors = eig.eigenvectors();
    st.schur_values = eig.eigenvalues();
    int s_negative = 0;
    bool s_singular = false;
    SmallInertia(st.schur_values, &s_negative, &s_singular);
    if (s_singular || !st.schur_values.allFinite()) return false;
    // In(KKT) = In(H_0) + In(S) - In(-L^-1): the reduced Hessian is positive definite
    // exactly when the KKT matrix has a negative eigenvalues (one per constraint row).
    int l_positive = 0;
    for (int c = 0; c < bd.r; ++c) l_positive += bd.L[c] > 0.0;
    known_pd_ = !singular && negative + s_negative - l_positive == a;
    nonzeros_ += 2L * N_ * nb + static_cast<long>(nb) * nb;
    return true;
  }

  Sparse& s = *sparse_;
  bd.Build(model, data, active, /*curvature=*/true, 1.0);
  if (!bd.B.allFinite()) return false;
  const int n = model.num_joints();
  const int nb = bd.r + bd.a;
  const int dim = 9 * n + nb;
  const bool same_pattern = s.have_pattern && s.dim == dim && s.border_rows == bd.rows &&
                            s.border_r == bd.r;
  // Triplets, then CSC. The assembly order is fixed, so the permutation into CSC is too.
  // The triplet buffers are kept between calls: no allocation after the first.
  std::vector<long>& rows = s.rows;
  std::vector<long>& cols = s.cols;
  std::vector<double>& vals = s.vals;
  rows.clear();
  cols.clear();
  vals.clear();
  AssembleLifted(model, data, bd.B, bd.D, bd.rows, [&](int r, int c, double v) {
    rows.push_back(r);
    cols.push_back(c);
    vals.push_back(v);
  });
  for (double v : vals)
    if (!std::isfinite(v)) return false;
  if (!same_pattern) {
    s.Release(true);
    s.dim = dim;
    s.border_rows = bd.rows;
    s.border_r = bd.r;
    // Counting sort by column, rows kept in assembly order within a column, then sorted.
    const long nnz = static_cast<long>(vals.size());
    std::vector<long> order(nnz);
    for (long k = 0; k < nnz; ++k) order[k] = k;
    std::stable_sort(order.begin(), order.end(), [&](long x, long y) {
      return cols[x] != cols[y] ? cols[x] < cols[y] : rows[x] < rows[y];
    });
    s.Ap.assign(dim + 1, 0);
    s.Ai.clear();
    s.slot.assign(nnz, 0);
    long prev_r = -1, prev_c = -1;
    for (long k : order) {
      if (rows[k] != prev_r || cols[k] != prev_c) {
        s.Ai.push_back(rows[k]);
        ++s.Ap[cols[k] + 1];
        prev_r = rows[k];
        prev_c = cols[k];
      }
      s.slot[k] = static_cast<long>(s.Ai.size()) - 1;
    }
    for (int c = 0; c < dim; ++c) s.Ap[c + 1] += s.Ap[c];
    s.Ax.assign(s.Ai.size(), 0.0);
    s.have_pattern = true;
  }
  std::fill(s.Ax.begin(), s.Ax.end(), 0.0);
  for (size_t k = 0; k < vals.size(); ++k) s.Ax[s.slot[k]] += vals[k];
  nonzeros_ = static_cast<long>(s.Ax.size());
  s.Release(false);
  if (!s.symbolic) {
    if (umfpack_dl_symbolic(dim, dim, s.Ap.data(), s.Ai.data(), s.Ax.data(), &s.symbolic,
                            s.control, s.info) != UMFPACK_OK) {
      s.symbolic = nullptr;
      return false;
    }
  }
  const SuiteSparse_long status =
      umfpack_dl_numeric(s.Ap.data(), s.Ai.data(), s.Ax.data(), s.symbolic, &s.numeric,
                         s.control, s.info);
  if (status != UMFPACK_OK) {  // includes UMFPACK_WARNING_singular_matrix
    s.Release(false);
    return false;
  }
  // Reciprocal condition estimate of the LU's diagonal.
  if (s.info[UMFPACK_RCOND] < 1e-14) return false;
  s.b.assign(dim, 0.0);
  s.x.assign(dim, 0.0);
  return true;
}

bool KktSystem::ProveStable(const Model& model, const Data& data, const std::vector<int>& active) {
  if (structured_ && active.empty() && !HasContactCurvature(model, data)) {
    // Free space needs only the inertia, not the elimination.
    Structured& st = *structured_;
    for (int i = 1; i <= st.n; ++i) st.H_diag[i] = HessianDiagonalBlock(model, data, i);
    int negative = 0;
    bool singular = false;
    StructuredInertia(data, st.H_diag, &negative, &singular);
    return !singular && negative == 0;
  }
  return Factorize(model, data, active) && known_pd_;
}

void KktSystem::Solve(const VectorXd& rhs, VectorXd* x) {
  const int a = num_active();
  const int m = N_ + a;
  x->resize(m);
  const Border& bd = *border_;
  if (dense_) {
    Dense& d = *dense_;
    if (d.use_lu) {
      *x = d.lu.solve(rhs);
      return;
    }
    // (H + rho A A^T) dtheta + A y = r + rho A s;  A^T dtheta = s.
    d.r = rhs.head(N_);
    if (a > 0 && d.rho != 0.0) d.r.noalias() += d.rho * (bd.A * rhs.tail(a));
    d.llt.SolveInPlace(d.r.data());  // (H + rho A A^T)^-1 r
    if (a == 0) {
      *x = d.r;
      return;
    }
    d.y = -rhs.tail(a);
    d.y.noalias() += bd.A.transpose() * d.r;
    d.schur.solveInPlace(d.y);
    x->head(N_) = d.r;
    x->head(N_).noalias() -= d.Minv_A * d.y;
    x->tail(a) = d.y;
    return;
  }
  if (structured_) {
    Structured& st = *structured_;
    const int nb = bd.r + bd.a;
    st.y.resize(N_);
    st.SolveH0(rhs.head(N_), st.y);
    if (nb == 0) {
      x->head(N_) = st.y;
      return;
    }
    // z = S^-1 (t - B^T y), t = [0; s];  dtheta = y - Y z.
    st.t.setZero(nb);
    st.t.tail(a) = rhs.tail(a);
    st.t -= bd.B.transpose() * st.y;
    const VectorXd z = st.schur_vectors *
                       (st.schur_values.cwiseInverse().asDiagonal() * (st.schur_vectors.transpose() * st.t));
    x->head(N_) = st.y - st.Y * z;
    x->tail(a) = z.tail(a);
    return;
  }
  Sparse& s = *sparse_;
  const int n = N_ / 3;
  std::fill(s.b.begin(), s.b.end(), 0.0);
  for (int i = 0; i < n; ++i)
    for (int r = 0; r < 3; ++r) s.b[9 * i + r] = rhs[3 * i + r];
  for (int c = 0; c < a; ++c) s.b[9 * n + bd.r + c] = rhs[N_ + c];
  umfpack_dl_solve(UMFPACK_A, s.Ap.data(), s.Ai.data(), s.Ax.data(), s.x.data(), s.b.data(),
                   s.numeric, s.control, s.info);
  for (int i = 0; i < n; ++i)
    for (int r = 0; r < 3; ++r) (*x)[3 * i + r] = s.x[9 * i + r];
  for (int c = 0; c < a; ++c) (*x)[N_ + c] = s.x[9 * n + bd.r + c];
}

void KktSystem::Solve(const MatrixXd& rhs, MatrixXd* x) {
  x->resize(rhs.rows(), rhs.cols());
  const int a = num_active();
  if (dense_ && !dense_->use_lu) {
    // All columns at once: one blocked triangular solve instead of k.
    Dense& d = *dense_;
    const MatrixXd& A = border_->A;
    // (The products are lazy, coefficient-wise: of a few contacts, GEMM's packing costs
    // more than they do.)
    d.R = rhs.topRows(N_);
    if (a > 0 && d.rho != 0.0 && !rhs.bottomRows(a).isZero(0.0)) {
      d.R.noalias() += d.rho * A.lazyProduct(rhs.bottomRows(a));
    }
    d.llt.SolveInPlace(&d.R);
    if (a == 0) {
      *x = d.R;
      return;
    }
    d.Y = -rhs.bottomRows(a);
    d.Y.noalias() += A.transpose().lazyProduct(d.R);
    for (Eigen::Index c = 0; c < d.Y.cols(); ++c) {  // a x a: a blocked solve's packing costs more
      auto column = d.Y.col(c);
      d.schur.solveInPlace(column);
    }
    x->topRows(N_) = d.R;
    x->topRows(N_).noalias() -= d.Minv_A.lazyProduct(d.Y);
    x->bottomRows(a) = d.Y;
    return;
  }
  VectorXd col;
  for (int c = 0; c < rhs.cols(); ++c) {
    Solve(VectorXd(rhs.col(c)), &col);
    x->col(c) = col;
  }
}

}  // namespace cathplan
