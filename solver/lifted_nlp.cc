#include "solver/lifted_nlp.h"

#include <cassert>
#include <cmath>

#include <Eigen/Geometry>

namespace cathplan {
namespace {

using Vec4 = LiftedNlp::Vec4;
using Mat4 = LiftedNlp::Mat4;
using Mat34 = Eigen::Matrix<double, 3, 4>;

/// C(u) = cos(t/2) and S(u) = sin(t/2) / t with u = t^2, and their first two derivatives
/// in u. Below u = 1 from their Taylor series (the closed forms of the derivatives lose
/// about eps / t^4 to cancellation there); 14 terms leave an error below 1e-20 at u = 1.
struct HalfAngle {
  double c, s, dc, ds, ddc, dds;
};

HalfAngle ComputeHalfAngle(double u) {
  HalfAngle f{};
  if (u < 1.0) {
    // C = sum a_k u^k, a_k = (-1)^k / (4^k (2k)!); S = sum b_k u^k,
    // b_k = (-1)^k / (2^(2k+1) (2k+1)!); term by term for the derivatives.
    constexpr int kTerms = 14;
    double pw[kTerms];
    pw[0] = 1.0;
    for (int k = 1; k < kTerms; ++k) pw[k] = pw[k - 1] * u;
    double a = 1.0, b = 0.5;
    for (int k = 0; k < kTerms; ++k) {
      f.c += a * pw[k];
      f.s += b * pw[k];
      if (k >= 1) {
        f.dc += k * a * pw[k - 1];
        f.ds += k * b * pw[k - 1];
      }
      if (k >= 2) {
        f.ddc += k * (k - 1) * a * pw[k - 2];
        f.dds += k * (k - 1) * b * pw[k - 2];
      }
      a *= -1.0 / (4.0 * (2 * k + 1) * (2 * k + 2));
      b *= -1.0 / (4.0 * (2 * k + 2) * (2 * k + 3));
    }
    return f;
  }
  const double t = std::sqrt(u);
  const double sh = std::sin(0.5 * t), ch = std::cos(0.5 * t);
  f.c = ch;
  f.s = sh / t;
  f.ds = (0.5 * t * ch - sh) / (2.0 * u * t);
  f.dds = (-0.25 * u * sh - 1.5 * t * ch + 3.0 * sh) / (4.0 * u * u * t);
  f.dc = -0.25 * f.s;
  f.ddc = -0.25 * f.ds;
  return f;
}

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

/// Q(G), symmetric, with <G, R(q)> = q^T Q(G) q for R(q) of lifted_nlp.h (Davenport's form).
Mat4 RotationForm(const Mat3& G) {
  Mat4 Q;
  const double wx = G(2, 1) - G(1, 2), wy = G(0, 2) - G(2, 0), wz = G(1, 0) - G(0, 1);
  Q(0, 0) = G.trace();
  Q(1, 1) = G(0, 0) - G(1, 1) - G(2, 2);
  Q(2, 2) = -G(0, 0) + G(1, 1) - G(2, 2);
  Q(3, 3) = -G(0, 0) - G(1, 1) + G(2, 2);
  Q(0, 1) = Q(1, 0) = wx;
  Q(0, 2) = Q(2, 0) = wy;
  Q(0, 3) = Q(3, 0) = wz;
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

Vec4 Quaternion(const Mat3& R) {
  const Eigen::Quaterniond q(R);
  return {q.w(), q.x(), q.y(), q.z()};
}

}  // namespace

LiftedNlp::LiftedNlp(const Model& model, const VectorXd& u)
    : model_(model), n_(model.num_joints()), m_(model.num_contacts()),
      q_base_(Quaternion(model.R_base)) {
  AffineLoadCoefficients(model, u, &force_, &pose_load_);
  pose_form_.resize(n_ + 1);
  for (int j = 0; j <= n_; ++j) pose_form_[j] = RotationForm(pose_load_[j]);
  base_energy_ = -force_[0].dot(model.p_base) - (pose_load_[0].array() * model.R_base.array()).sum();
  contacts_on_link_.assign(n_ + 1, {});
  if (model.surface) {
    for (int k = 0; k < m_; ++k) contacts_on_link_[model.contacts[k].link].push_back(k);
    curved_ = !model.surface->is_flat();
  }
  joint_.resize(n_ + 1);
  contact_point_.assign(m_, Vec3::Zero());
  contact_.assign(m_, SurfaceValue());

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
    const Vec3 phi = theta.segment<3>(3 * (i - 1));
    const HalfAngle f = ComputeHalfAngle(phi.squaredNorm());
    Vec4 e;
    e << f.c, f.s * phi;
    const Vec4 q_i = LeftProduct(q_prev) * e;
    const Vec3 p_i = p_prev + model_.link_length[i - 1] * Direction(q_prev);
    x.segment<3>(PhiIndex(i)) = phi;
    x.segment<4>(QuatIndex(i)) = q_i;
    x.segment<3>(PosIndex(i)) = p_i;
    q_prev = q_i;
    p_prev = p_i;
  }
  return x;
}

VectorXd LiftedNlp::Theta(const Eigen::Ref<const VectorXd>& x) const {
  VectorXd theta(3 * n_);
  for (int i = 1; i <= n_; ++i) theta.segment<3>(3 * (i - 1)) = x.segment<3>(PhiIndex(i));
  return theta;
}

void LiftedNlp::SetPoint(const Eigen::Ref<const VectorXd>& x) {
  assert(x.size() == num_variables());
  x_ = x;
  for (int i = 1; i <= n_; ++i) {
    const Vec3 phi = x.segment<3>(PhiIndex(i));
    const HalfAngle f = ComputeHalfAngle(phi.squaredNorm());
    Joint& J = joint_[i];
    J.e << f.c, f.s * phi;
    J.De.row(0) = 2.0 * f.dc * phi.transpose();
    J.De.bottomRows<3>() = f.s * Mat3::Identity() + 2.0 * f.ds * phi * phi.transpose();
    J.dc = f.dc;
    J.ds = f.ds;
    J.ddc = f.ddc;
    J.dds = f.dds;
  }
  if (model_.surface) {
    for (int k = 0; k < m_; ++k) {
      const ContactPoint& c = model_.contacts[k];
      contact_point_[k] = c.link == 0 ? Vec3(model_.p_base + model_.R_base.col(2) * c.distance)
                                      : Vec3(p(c.link) + c.distance * Direction(q(c.link)));
      contact_[k] = model_.surface->Evaluate(contact_point_[k]);
    }
  }
}

double LiftedNlp::Objective() const {
  double U = base_energy_;
  for (int i = 1; i <= n_; ++i) {
    const Vec3 d = x_.segment<3>(PhiIndex(i)) - model_.rest[i - 1];
    const Vec4 q_i = q(i);
    U += 0.5 * d.dot(model_.stiffness[i - 1].cwiseProduct(d)) - force_[i].dot(p(i)) -
         q_i.dot(pose_form_[i] * q_i);
  }
  return U;
}

void LiftedNlp::ObjectiveGradient(Eigen::Ref<VectorXd> grad) const {
  for (int i = 1; i <= n_; ++i) {
    const Vec3 d = x_.segment<3>(PhiIndex(i)) - model_.rest[i - 1];
    grad.segment<3>(PhiIndex(i)) = model_.stiffness[i - 1].cwiseProduct(d);
    grad.segment<4>(QuatIndex(i)) = -2.0 * (pose_form_[i] * q(i));
    grad.segment<3>(PosIndex(i)) = -force_[i];
  }
}

void LiftedNlp::Constraints(Eigen::Ref<VectorXd> g) const {
  for (int i = 1; i <= n_; ++i) {
    const Vec4 q_prev = q(i - 1);
    g.segment<4>(7 * (i - 1)) = LeftProduct(q_prev) * joint_[i].e - q(i);
    g.segment<3>(7 * (i - 1) + 4) =
        p(i - 1) + model_.link_length[i - 1] * Direction(q_prev) - p(i);
  }
  for (int k = 0; k < m_; ++k) g[ContactRow(k)] = model_.surface ? contact_[k].h : 0.0;
}

template <typename Put>
void LiftedNlp::ForEachJacobianEntry(Put&& put) const {
  for (int i = 1; i <= n_; ++i) {
    const int rq = 7 * (i - 1), rp = rq + 4;
    const Joint& J = joint_[i];
    const Vec4 q_prev = q(i - 1);
    // c^q_i = M(e_i) q_{i-1} - q_i
    if (i >= 2) {
      const Mat4 M = RightProduct(J.e);
      for (int a = 0; a < 4; ++a)
        for (int b = 0; b < 4; ++b) put(rq + a, QuatIndex(i - 1) + b, M(a, b));
    }
    const Eigen::Matrix<double, 4, 3> Lde = LeftProduct(q_prev) * J.De;
    for (int a = 0; a < 4; ++a)
      for (int c = 0; c < 3; ++c) put(rq + a, PhiIndex(i) + c, Lde(a, c));
    for (int a = 0; a < 4; ++a) put(rq + a, QuatIndex(i) + a, -1.0);
    // c^p_i = p_{i-1} + l_{i-1} d(q_{i-1}) - p_i
    if (i >= 2) {
      const Mat34 D = model_.link_length[i - 1] * DirectionJacobian(q_prev);
      for (int a = 0; a < 3; ++a) {
        put(rp + a, PosIndex(i - 1) + a, 1.0);
        for (int b = 0; b < 4; ++b) put(rp + a, QuatIndex(i - 1) + b, D(a, b));
      }
    }
    for (int a = 0; a < 3; ++a) put(rp + a, PosIndex(i) + a, -1.0);
  }
  // h(p_j + s d(q_j)): grad h on p_j, s dd/dq^T grad h on q_j (none on the clamped link 0).
  for (int k = 0; k < m_; ++k) {
    const int j = model_.contacts[k].link;
    if (j == 0 || !model_.surface) continue;
    const Vec3& g = contact_[k].grad;
    const Vec4 gq = model_.contacts[k].distance * (DirectionJacobian(q(j)).transpose() * g);
    for (int b = 0; b < 4; ++b) put(ContactRow(k), QuatIndex(j) + b, gq[b]);
    for (int a = 0; a < 3; ++a) put(ContactRow(k), PosIndex(j) + a, g[a]);
  }
}

template <typename Put>
void LiftedNlp::ForEachHessianEntry(double obj_factor, const Eigen::Ref<const VectorXd>& y,
                                    Put&& put) const {
  auto put_lower = [&](int r0, int c0, const auto& block, bool diagonal) {
    for (int r = 0; r < block.rows(); ++r)
      for (int c = 0; c < (diagonal ? r + 1 : block.cols()); ++c) put(r0 + r, c0 + c, block(r, c));
  };
  for (int i = 1; i <= n_; ++i) {
    const Joint& J = joint_[i];
    const Vec3 phi = x_.segment<3>(PhiIndex(i));
    const Vec4 yq = y.segment<4>(7 * (i - 1));
    // phi_i, phi_i: the spring and sum_a z_a Hess e_a(phi), z = L(q_{i-1})^T y^q_i.
    const Vec4 z = LeftProduct(q(i - 1)).transpose() * yq;
    const Vec3 zv = z.tail<3>();
    const double zphi = zv.dot(phi);
    Mat3 H = (2.0 * J.dc * z[0] + 2.0 * J.ds * zphi) * Mat3::Identity() +
             (4.0 * J.ddc * z[0] + 4.0 * J.dds * zphi) * phi * phi.transpose() +
             2.0 * J.ds * (zv * phi.transpose() + phi * zv.transpose());
    H.diagonal() += obj_factor * model_.stiffness[i - 1];
    put_lower(PhiIndex(i), PhiIndex(i), H, true);
    // phi_i, q_{i-1}: d/dq [y^T (q (x) de/dphi_c)] = M(de/dphi_c)^T y.
    if (i >= 2) {
      Eigen::Matrix<double, 3, 4> C;
      for (int c = 0; c < 3; ++c) C.row(c) = (RightProduct(J.De.col(c)).transpose() * yq).transpose();
      put_lower(PhiIndex(i), QuatIndex(i - 1), C, false);
    }
    // q_i, q_i: the loads, the next joint's position constraint and the contacts, all of the
    // form v^T d(q) or <G, R(q)>; with a curved surface also s^2 D^T (lambda Hess h) D.
    Mat3 G = -obj_factor * pose_load_[i];
    if (i < n_) G.col(2) += model_.link_length[i] * y.segment<3>(7 * i + 4);
    const Vec4 q_i = q(i);
    const Mat34 D = DirectionJacobian(q_i);
    Mat3 Hpp = Mat3::Zero();
    Eigen::Matrix<double, 3, 4> Hpq = Eigen::Matrix<double, 3, 4>::Zero();
    Mat4 Hqq_curv = Mat4::Zero();
    for (int k : contacts_on_link_[i]) {
      const double l = y[ContactRow(k)], s = model_.contacts[k].distance;
      G.col(2) += l * s * contact_[k].grad;
      if (curved_) {
        const Mat3 lH = l * contact_[k].hess;
        Hpp += lH;
        Hpq += s * lH * D;
        Hqq_curv += s * s * D.transpose() * lH * D;
      }
    }
    const Mat4 Hqq = 2.0 * RotationForm(G) + Hqq_curv;
    put_lower(QuatIndex(i), QuatIndex(i), Hqq, true);
    if (curved_ && !contacts_on_link_[i].empty()) {
      put_lower(PosIndex(i), QuatIndex(i), Hpq, false);
      put_lower(PosIndex(i), PosIndex(i), Hpp, true);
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
  Vec4 yq_next = Vec4::Zero();
  Vec3 yp_next = Vec3::Zero();
  for (int j = n_; j >= 1; --j) {
    const Vec4 q_j = q(j);
    const Mat34 D = DirectionJacobian(q_j);
    // dL/dp_j = -f_j + sum_k lambda_k grad h_k - y^p_j + y^p_{j+1} = 0
    Vec3 yp = yp_next - force_[j];
    // dL/dq_j = -2 Q(G_j) q_j + sum_k lambda_k s_k D^T grad h_k - y^q_j
    //           + M(e_{j+1})^T y^q_{j+1} + l_j D^T y^p_{j+1} = 0
    Vec3 v = Vec3::Zero();
    for (int k : contacts_on_link_[j]) {
      yp += lambda[k] * contact_[k].grad;
      v += lambda[k] * model_.contacts[k].distance * contact_[k].grad;
    }
    Vec4 yq = -2.0 * (pose_form_[j] * q_j) + D.transpose() * v;
    if (j < n_) {
      yq += RightProduct(joint_[j + 1].e).transpose() * yq_next +
            model_.link_length[j] * (D.transpose() * yp_next);
    }
    y.segment<4>(7 * (j - 1)) = yq;
    y.segment<3>(7 * (j - 1) + 4) = yp;
    yq_next = yq;
    yp_next = yp;
  }
  return y;
}

}  // namespace cathplan
