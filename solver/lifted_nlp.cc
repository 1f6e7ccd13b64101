#include "solver/lifted_nlp.h"

#include <cassert>
#include <cmath>

#include <Eigen/Geometry>

namespace cathplan {
namespace {

using Vec4 = LiftedNlp::Vec4;
using Mat4 = LiftedNlp::Mat4;
using Mat34 = Eigen::Matrix<double, 3, 4>;

/// L(q) with q (x) r = L(q) r.
Mat4 LeftProduct(const Vec4& q) {
  Mat4 L;
  L << q[0], -q[1], -q[2], -q[3],
       q[1], q[0], -q[3], q[2],
       q[2], q[3], q[0], -q[1],
       q[3], -q[2], q[1], q[0];
  return L;
}

/// M(r) with q (x) r = M(r) q.
Mat4 RightProduct(const Vec4& r) {
  Mat4 M;
  M << r[0], -r[1], -r[2], -r[3],
       r[1], r[0], r[3], -r[2],
       r[2], -r[3], r[0], r[1],
       r[3], r[2], -r[1], r[0];
  return M;
}

/// C = diag(1, -1, -1, -1): conj(q) = C q.
Vec4 Conjugate(const Vec4& q) { return {q[0], -q[1], -q[2], -q[3]}; }
Mat4 ConjugateRows(Mat4 A) {  // C A
  A.bottomRows<3>() *= -1.0;
  return A;
}

/// Q(G), symmetric, with <G, R(q)> = q^T Q(G) q for R(q) of lifted_nlp.h (Davenport's form).
Mat4 RotationForm(const Mat3& G) {
  Mat4 Q;
  Q(0, 0) = G.trace();
  Q(1, 1) = G(0, 0) - G(1, 1) - G(2, 2);
  Q(2, 2) = -G(0, 0) + G(1, 1) - G(2, 2);
  Q(3, 3) = -G(0, 0) - G(1, 1) + G(2, 2);
  Q(0, 1) = Q(1, 0) = G(2, 1) - G(1, 2);
  Q(0, 2) = Q(2, 0) = G(0, 2) - G(2, 0);
  Q(0, 3) = Q(3, 0) = G(1, 0) - G(0, 1);
  Q(1, 2) = Q(2, 1) = G(0, 1) + G(1, 0);
  Q(1, 3) = Q(3, 1) = G(0, 2) + G(2, 0);
  Q(2, 3) = Q(3, 2) = G(1, 2) + G(2, 1);
  return Q;
}

/// d(q) = R(q) e3 and its Jacobian dd/dq (3 x 4).
Vec3 Direction(const Vec4& q) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  return {2.0 * (x * z + w * y), 2.0 * (y * z - w * x), w * w - x * x - y * y + z * z};
}

Mat34 DirectionJacobian(const Vec4& q) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  Mat34 D;
  D << 2 * y, 2 * z, 2 * w, 2 * x,
       -2 * x, -2 * w, 2 * z, 2 * y,
       2 * w, -2 * x, -2 * y, 2 * z;
  return D;
}

/// The Rayleigh quotient rho(q) = q^T A q / |q|^2 of a symmetric A, with its gradient
/// 2 (A q - rho q) / |q|^2 and Hessian 2 (A - rho I - q g^T - g q^T) / |q|^2: every load and
/// position term of the formulation is one, <G, R(q)> / |q|^2 = rho(q; Q(G)).
struct Rayleigh {
  double value;
  Vec4 grad;
};

Rayleigh RayleighQuotient(const Mat4& A, const Vec4& q) {
  const double N = q.squaredNorm();
  const Vec4 Aq = A * q;
  const double rho = q.dot(Aq) / N;
  return {rho, 2.0 * (Aq - rho * q) / N};
}

Mat4 RayleighHessian(const Mat4& A, const Vec4& q) {
  const Rayleigh r = RayleighQuotient(A, q);
  Mat4 H = A - r.value * Mat4::Identity() - q * r.grad.transpose() - r.grad * q.transpose();
  return 2.0 / q.squaredNorm() * H;
}

/// The unit direction dhat(q) = R(q) e3 / |q|^2 (link i's axis) and its Jacobian
/// (dd/dq - 2 dhat q^T) / |q|^2.
Vec3 UnitDirection(const Vec4& q) { return Direction(q) / q.squaredNorm(); }

Mat34 UnitDirectionJacobian(const Vec4& q) {
  const double N = q.squaredNorm();
  return (DirectionJacobian(q) - 2.0 * UnitDirection(q) * q.transpose()) / N;
}

Vec4 Quaternion(const Mat3& R) {
  const Eigen::Quaterniond q(R);
  return {q.w(), q.x(), q.y(), q.z()};
}

/// e(phi) = (cos(t/2), sin(t/2) phi / t), t = |phi|: the unit quaternion of Exp(phi).
Vec4 HalfAngleQuaternion(const Vec3& phi) {
  const double t = phi.norm();
  const double s = t < 1e-4 ? 0.5 - t * t / 48.0 : std::sin(0.5 * t) / t;
  Vec4 e;
  e << std::cos(0.5 * t), s * phi;
  return e;
}

}  // namespace

LiftedNlp::LiftedNlp(const Model& model, const VectorXd& u)
    : model_(model), n_(model.num_joints()), m_(model.num_contacts()),
      positions_(model.has_surface()), var_stride_(positions_ ? 7 : 4),
      row_stride_(positions_ ? 4 : 1), q_base_(Quaternion(model.R_base)) {
  std::vector<Vec3> force;
  std::vector<Mat3> pose;
  AffineLoadCoefficients(model, u, &force, &pose);
  // F_i = sum_{j >= i} f_j; G'_i = G_i + l_i F_{i+1} e3^T.
  std::vector<Vec3> distal(n_ + 2, Vec3::Zero());
  for (int j = n_; j >= 0; --j) distal[j] = distal[j + 1] + force[j];
  load_form_.assign(n_ + 1, Mat4::Zero());
  for (int i = 1; i <= n_; ++i) {
    Mat3 G = pose[i];
    G.col(2) += model.link_length[i] * distal[i + 1];
    load_form_[i] = RotationForm(G);
  }
  base_energy_ = -distal[0].dot(model.p_base) -
                 model.link_length[0] * distal[1].dot(model.R_base.col(2)) -
                 (pose[0].array() * model.R_base.array()).sum();
  contacts_on_link_.assign(n_ + 1, {});
  if (model.surface) {
    for (int k = 0; k < m_; ++k) contacts_on_link_[model.contacts[k].link].push_back(k);
    curved_ = !model.surface->is_flat();
  }
  joint_.resize(n_ + 1);
  contact_point_.assign(m_, Vec3::Zero());
  contact_.assign(m_, SurfaceValue());
  diagonal_.assign(n_ + 1, Mat4::Zero());

  // The structure, from the entries at the straight configuration.
  SetPoint(Lift(VectorXd::Zero(3 * n_)));
  ForEachJacobianEntry([&](int r, int c, double) {
    jac_rows_.push_back(r);
    jac_cols_.push_back(c);
  });
  ForEachHessianEntry(1.0, VectorXd::Zero(num_constraints()), [&](int r, int c, double) {
    assert(r >= c);
    hess_rows_.push_back(r);
    hess_cols_.push_back(c);
  });
}

VectorXd LiftedNlp::Lift(const VectorXd& theta) const {
  assert(theta.size() == 3 * n_);
  VectorXd x(num_variables());
  Vec4 q_prev = q_base_;
  Vec3 p_prev = model_.p_base;
  for (int i = 1; i <= n_; ++i) {
    const Vec4 q_i = (LeftProduct(q_prev) * HalfAngleQuaternion(theta.segment<3>(3 * (i - 1)))).normalized();
    x.segment<4>(QuatIndex(i)) = q_i;
    if (positions_) {
      const Vec3 p_i = p_prev + model_.link_length[i - 1] * Direction(q_prev);
      x.segment<3>(PosIndex(i)) = p_i;
      p_prev = p_i;
    }
    q_prev = q_i;
  }
  return x;
}

namespace {

// phi = Log(r) = g(w, u) v with u = |v|^2, g = 2 atan2(|v|, w) / |v|, and g's derivatives.
// g_w, g_ww, g_wu have closed forms without cancellation (N = |r|^2):
//   g_w = -2 / N,  g_ww = 4 w / N^2,  g_wu = 2 / N^2;
// g, g_u = (w / N - g / 2) / u and g_uu = -(w / N^2 + 3/2 g_u) / u lose about eps w^2 / u
// to cancellation, so below u = 0.1 w^2 (w > 0) they come from the series of atan:
// g = (2 / w) sum_k (-1)^k e^k / (2k + 1), e = u / w^2 (18 terms: below 1e-18).
struct LogMap {
  Vec3 phi;
  Mat34 D;
  double g_w, g_u, g_ww, g_wu, g_uu;
};

bool ComputeLog(const Vec4& r, LogMap* L) {
  const double w = r[0];
  const Vec3 v = r.tail<3>();
  const double u = v.squaredNorm(), N = w * w + u;
  if (!(N > 0.0) || !std::isfinite(N)) return false;
  double g = 0.0, g_u = 0.0, g_uu = 0.0;
  if (w > 0.0 && u < 0.1 * w * w) {
    const double e = u / (w * w);
    double ek = 1.0;  // e^k
    double s0 = 0.0, s1 = 0.0, s2 = 0.0;
    for (int k = 0; k < 18; ++k) {
      const double c = (k % 2 ? -1.0 : 1.0) / (2 * k + 1);
      s0 += c * ek;
      if (k + 1 < 18) {
        const double c1 = ((k + 1) % 2 ? -1.0 : 1.0) / (2 * k + 3);
        s1 += (k + 1) * c1 * ek;
      }
      if (k + 2 < 18) {
        const double c2 = ((k + 2) % 2 ? -1.0 : 1.0) / (2 * k + 5);
        s2 += (k + 2) * (k + 1) * c2 * ek;
      }
      ek *= e;
    }
    const double w2 = w * w;
    g = 2.0 / w * s0;
    g_u = 2.0 / (w * w2) * s1;
    g_uu = 2.0 / (w * w2 * w2) * s2;
  } else {
    if (!(u > 0.0)) return false;  // w <= 0 and v = 0: a turn by 2 pi, no direction
    const double s = std::sqrt(u);
    g = 2.0 * std::atan2(s, w) / s;
    g_u = (w / N - 0.5 * g) / u;
    g_uu = -(w / (N * N) + 1.5 * g_u) / u;
  }
  L->g_w = -2.0 / N;
  L->g_ww = 4.0 * w / (N * N);
  L->g_wu = 2.0 / (N * N);
  L->g_u = g_u;
  L->g_uu = g_uu;
  L->phi = g * v;
  L->D.col(0) = L->g_w * v;
  L->D.rightCols<3>() = g * Mat3::Identity() + 2.0 * g_u * v * v.transpose();
  return L->phi.allFinite();
}

}  // namespace

VectorXd LiftedNlp::Theta(const Eigen::Ref<const VectorXd>& x) const {
  VectorXd theta(3 * n_);
  Vec4 q_prev = q_base_;
  for (int i = 1; i <= n_; ++i) {
    const Vec4 q_i = x.segment<4>(QuatIndex(i));
    LogMap L;
    if (ComputeLog(LeftProduct(Conjugate(q_prev)) * q_i, &L)) {
      theta.segment<3>(3 * (i - 1)) = L.phi;
    } else {
      theta.segment<3>(3 * (i - 1)).setConstant(std::nan(""));
    }
    q_prev = q_i;
  }
  return theta;
}

bool LiftedNlp::SetPoint(const Eigen::Ref<const VectorXd>& x) {
  assert(x.size() == num_variables());
  x_ = x;
  bool ok = true;
  for (int i = 1; i <= n_; ++i) {
    Joint& J = joint_[i];
    J.r = LeftProduct(Conjugate(q(i - 1))) * q(i);
    LogMap L;
    if (!ComputeLog(J.r, &L)) {
      ok = false;
      L.phi.setConstant(std::nan(""));
    }
    J.phi = L.phi;
    J.D = L.D;
    J.g_w = L.g_w;
    J.g_u = L.g_u;
    J.g_ww = L.g_ww;
    J.g_wu = L.g_wu;
    J.g_uu = L.g_uu;
    J.mu = model_.stiffness[i - 1].cwiseProduct(J.phi - model_.rest[i - 1]);
    J.gamma = J.D.transpose() * J.mu;
  }
  if (model_.surface) {
    for (int k = 0; k < m_; ++k) {
      const ContactPoint& c = model_.contacts[k];
      contact_point_[k] = c.link == 0 ? Vec3(model_.p_base + model_.R_base.col(2) * c.distance)
                                      : Vec3(p(c.link) + c.distance * UnitDirection(q(c.link)));
      contact_[k] = model_.surface->Evaluate(contact_point_[k]);
    }
  }
  return ok;
}

double LiftedNlp::Objective() const {
  double U = base_energy_;
  for (int i = 1; i <= n_; ++i) {
    const Joint& J = joint_[i];
    const Vec4 q_i = q(i);
    U += 0.5 * (J.phi - model_.rest[i - 1]).dot(J.mu) - RayleighQuotient(load_form_[i], q_i).value;
  }
  return U;
}

void LiftedNlp::ObjectiveGradient(Eigen::Ref<VectorXd> grad) const {
  grad.setZero();
  for (int i = 1; i <= n_; ++i) {
    const Joint& J = joint_[i];
    // E_i(q_{i-1}, q_i), r = conj(q_{i-1}) (x) q_i = L(C q_{i-1}) q_i = M(q_i) C q_{i-1}.
    grad.segment<4>(QuatIndex(i)) +=
        LeftProduct(Conjugate(q(i - 1))).transpose() * J.gamma - RayleighQuotient(load_form_[i], q(i)).grad;
    if (i >= 2) {
      grad.segment<4>(QuatIndex(i - 1)) += Conjugate(RightProduct(q(i)).transpose() * J.gamma);
    }
  }
}

void LiftedNlp::Constraints(Eigen::Ref<VectorXd> g) const {
  for (int i = 1; i <= n_; ++i) {
    g[NormRow(i)] = 0.5 * (q(i).squaredNorm() - 1.0);
    if (positions_) {
      g.segment<3>(PosRow(i)) = p(i - 1) + model_.link_length[i - 1] * UnitDirection(q(i - 1)) - p(i);
    }
  }
  for (int k = 0; k < m_; ++k) g[ContactRow(k)] = model_.surface ? contact_[k].h : 0.0;
}

template <typename Put>
void LiftedNlp::ForEachJacobianEntry(Put&& put) const {
  for (int i = 1; i <= n_; ++i) {
    const Vec4 q_i = q(i);
    for (int a = 0; a < 4; ++a) put(NormRow(i), QuatIndex(i) + a, q_i[a]);
    if (!positions_) continue;
    // p_{i-1} + l_{i-1} d(q_{i-1}) - p_i
    if (i >= 2) {
      const Mat34 D = model_.link_length[i - 1] * UnitDirectionJacobian(q(i - 1));
      for (int a = 0; a < 3; ++a) {
        for (int b = 0; b < 4; ++b) put(PosRow(i) + a, QuatIndex(i - 1) + b, D(a, b));
        put(PosRow(i) + a, PosIndex(i - 1) + a, 1.0);
      }
    }
    for (int a = 0; a < 3; ++a) put(PosRow(i) + a, PosIndex(i) + a, -1.0);
  }
  // h(p_j + s d(q_j)): s dd/dq^T grad h on q_j, grad h on p_j (none on the clamped link 0).
  for (int k = 0; k < m_; ++k) {
    const int j = model_.contacts[k].link;
    if (j == 0 || !model_.surface) continue;
    const Vec3& g = contact_[k].grad;
    const Vec4 gq = model_.contacts[k].distance * (UnitDirectionJacobian(q(j)).transpose() * g);
    for (int b = 0; b < 4; ++b) put(ContactRow(k), QuatIndex(j) + b, gq[b]);
    for (int a = 0; a < 3; ++a) put(ContactRow(k), PosIndex(j) + a, g[a]);
  }
}

template <typename Put>
void LiftedNlp::ForEachHessianEntry(double obj_factor, const Eigen::Ref<const VectorXd>& y,
                                    Put&& put) const {
  auto put_block = [&](int r0, int c0, const auto& block, bool lower) {
    for (int r = 0; r < block.rows(); ++r)
      for (int c = 0; c < (lower ? r + 1 : block.cols()); ++c) put(r0 + r, c0 + c, block(r, c));
  };
  // The (q_i, q_i) blocks first: joints i and i + 1 both add to them.
  for (int i = 1; i <= n_; ++i) {
    // Every term v^T dhat(q_i) or <G, R(q_i)> / |q_i|^2 of the Lagrangian: one Rayleigh
    // quotient of the sum of their forms.
    Mat3 G = Mat3::Zero();
    if (positions_ && i < n_) G.col(2) += model_.link_length[i] * y.segment<3>(PosRow(i + 1));
    for (int k : contacts_on_link_[i]) G.col(2) += y[ContactRow(k)] * model_.contacts[k].distance * contact_[k].grad;
    diagonal_[i] = RayleighHessian(RotationForm(G) - obj_factor * load_form_[i], q(i));
    diagonal_[i].diagonal().array() += y[NormRow(i)];
  }
  // The spring of joint i, E_i(r), r = conj(q_{i-1}) (x) q_i: with A = dr/dq_i = L(C q_{i-1})
  // and P = dr/dq_{i-1} = M(q_i) C, Hess E = [P A]^T Hr [P A] + the bilinear term of r,
  // Hr = D^T K D + sum_a mu_a Hess phi_a.
  std::vector<Mat4> off(n_ + 1);
  for (int i = 1; i <= n_; ++i) {
    const Joint& J = joint_[i];
    const Vec3 v = J.r.tail<3>();
    const Vec3& mu = J.mu;
    const double m = mu.dot(v);
    Mat4 T;
    T(0, 0) = J.g_ww * m;
    T.block<1, 3>(0, 1) = (2.0 * J.g_wu * m * v + J.g_w * mu).transpose();
    T.block<3, 1>(1, 0) = T.block<1, 3>(0, 1).transpose();
    T.block<3, 3>(1, 1) = 2.0 * J.g_u * (mu * v.transpose() + v * mu.transpose()) +
                          4.0 * J.g_uu * m * v * v.transpose() + 2.0 * J.g_u * m * Mat3::Identity();
    const Mat4 Hr =
        obj_factor * (J.D.transpose() * model_.stiffness[i - 1].asDiagonal() * J.D + T);
    const Mat4 A = LeftProduct(Conjugate(q(i - 1)));
    diagonal_[i] += A.transpose() * Hr * A;
    if (i >= 2) {
      const Mat4 P = RightProduct(q(i));
      const Mat4 CP = ConjugateRows(P.transpose()).transpose();  // P C
      diagonal_[i - 1] += CP.transpose() * Hr * CP;
      // d^2 (gamma^T ((C a) (x) b)) / da db = C B, B(:, c) = M(e_c)^T gamma.
      Mat4 B;
      for (int c = 0; c < 4; ++c) B.col(c) = RightProduct(Vec4::Unit(c)).transpose() * J.gamma;
      off[i] = A.transpose() * Hr * CP + obj_factor * ConjugateRows(B).transpose();
    }
  }
  for (int i = 1; i <= n_; ++i) {
    if (i >= 2) put_block(QuatIndex(i), QuatIndex(i - 1), off[i], false);
    // A curved surface: s^2 D^T (lambda Hess h) D, and the (p_i, q_i), (p_i, p_i) blocks.
    Mat4 Hqq = diagonal_[i];
    const bool curvature = curved_ && !contacts_on_link_[i].empty();
    Mat3 Hpp = Mat3::Zero();
    Mat34 Hpq = Mat34::Zero();
    if (curvature) {
      const Mat34 D = UnitDirectionJacobian(q(i));
      for (int k : contacts_on_link_[i]) {
        const double s = model_.contacts[k].distance;
        const Mat3 lH = y[ContactRow(k)] * contact_[k].hess;
        Hpp += lH;
        Hpq += s * lH * D;
        Hqq += s * s * D.transpose() * lH * D;
      }
    }
    put_block(QuatIndex(i), QuatIndex(i), Hqq, true);
    if (curvature) {
      put_block(PosIndex(i), QuatIndex(i), Hpq, false);
      put_block(PosIndex(i), PosIndex(i), Hpp, true);
    }
  }
}

void LiftedNlp::JacobianValues(Eigen::Ref<VectorXd> values) const {
  int e = 0;
  ForEachJacobianEntry([&](int, int, double v) { values[e++] = v; });
  assert(e == values.size());
}

void LiftedNlp::HessianValues(double obj_factor, const Eigen::Ref<const VectorXd>& y,
                              Eigen::Ref<VectorXd> values) const {
  assert(y.size() == num_constraints());
  int e = 0;
  ForEachHessianEntry(obj_factor, y, [&](int, int, double v) { values[e++] = v; });
  assert(e == values.size());
}

VectorXd LiftedNlp::EqualityMultipliers(const VectorXd& lambda) const {
  assert(lambda.size() == m_);
  VectorXd y = VectorXd::Zero(num_constraints());
  y.tail(m_) = lambda;
  VectorXd grad(num_variables());
  ObjectiveGradient(grad);
  Vec3 yp_next = Vec3::Zero();
  for (int j = n_; j >= 1; --j) {
    const Vec4 q_j = q(j);
    const Mat34 D = UnitDirectionJacobian(q_j);
    // dL/dp_j = sum_k lambda_k grad h_k - y^p_j + y^p_{j+1} = 0
    Vec3 yp = yp_next;
    Vec3 v = Vec3::Zero();  // the Lagrangian's terms v^T d(q_j)
    for (int k : contacts_on_link_[j]) {
      yp += lambda[k] * contact_[k].grad;
      v += lambda[k] * model_.contacts[k].distance * contact_[k].grad;
    }
    if (positions_ && j < n_) v += model_.link_length[j] * yp_next;
    // nu_j: the radial part of dL/dq_j vanishes (every other term is invariant to |q_j|,
    // so nu_j is 0 to round-off).
    const Vec4 g = grad.segment<4>(QuatIndex(j)) + D.transpose() * v;
    y[NormRow(j)] = -q_j.dot(g) / q_j.squaredNorm();
    if (positions_) y.segment<3>(PosRow(j)) = yp;
    yp_next = yp;
  }
  return y;
}

}  // namespace cathplan
