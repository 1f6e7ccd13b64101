// SO(3) helpers in exponential coordinates: Exp, the right Jacobian and its derivative.
// Conventions follow Sola et al., "A micro Lie theory" (2018): for a rotation vector phi,
// Exp(phi + dphi) = Exp(phi) Exp(J_r(phi) dphi) to first order.
#pragma once

#include <algorithm>
#include <cmath>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <Eigen/LU>

namespace cathplan::so3 {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

/// hat(w) v = w x v.
inline Mat3 Hat(const Vec3& w) {
  Mat3 m;
  m << 0.0, -w.z(), w.y(), w.z(), 0.0, -w.x(), -w.y(), w.x(), 0.0;
  return m;
}

/// Coefficients of J_r(phi) = I - a hat(phi) + b hat(phi)^2 and of their derivatives,
/// a' / theta and b' / theta (theta = |phi|), with series near zero so that no
/// cancellation spoils them. Exp(phi) = I + s hat(phi) + a hat(phi)^2 uses s = sin/theta.
struct Coefficients {
  double s;      // sin(t) / t
  double a;      // (1 - cos t) / t^2
  double b;      // (t - sin t) / t^3
  double da_t;   // a'(t) / t
  double db_t;   // b'(t) / t
};

inline Coefficients ComputeCoefficients(double t2) {
  Coefficients c;
  // Below t = 0.05 the series' first omitted term is < 1e-15 relative, while the closed
  // forms of da_t, db_t lose about eps / t^4 to cancellation.
  if (t2 < 2.5e-3) {
    c.s = 1.0 - t2 / 6.0 * (1.0 - t2 / 20.0 * (1.0 - t2 / 42.0));
    c.a = 0.5 - t2 / 24.0 * (1.0 - t2 / 30.0 * (1.0 - t2 / 56.0));
    c.b = 1.0 / 6.0 - t2 / 120.0 * (1.0 - t2 / 42.0 * (1.0 - t2 / 72.0));
    c.da_t = -1.0 / 12.0 + t2 / 180.0 - t2 * t2 / 6720.0 + t2 * t2 * t2 / 453600.0;
    c.db_t = -1.0 / 60.0 + t2 / 1260.0 - t2 * t2 / 60480.0 + t2 * t2 * t2 / 4989600.0;
    return c;
  }
  const double t = std::sqrt(t2);
  const double st = std::sin(t), ct = std::cos(t);
  c.s = st / t;
  c.a = (1.0 - ct) / t2;
  c.b = (t - st) / (t2 * t);
  c.da_t = (t * st - 2.0 * (1.0 - ct)) / (t2 * t2);
  c.db_t = (1.0 - ct) / (t2 * t2) - 3.0 * (t - st) / (t2 * t2 * t);
  return c;
}

/// Exp(phi) (Rodrigues).
inline Mat3 Exp(const Vec3& phi, const Coefficients& c) {
  const Mat3 K = Hat(phi);
  return Mat3::Identity() + c.s * K + c.a * K * K;
}

inline Mat3 Exp(const Vec3& phi) { return Exp(phi, ComputeCoefficients(phi.squaredNorm())); }

/// J_r(phi) = I - a hat(phi) + b hat(phi)^2; J_l(phi) = J_r(phi)^T.
inline Mat3 RightJacobian(const Vec3& phi, const Coefficients& c) {
  const Mat3 K = Hat(phi);
  return Mat3::Identity() - c.a * K + c.b * K * K;
}

/// d/dphi [J_r(phi) v] for a fixed v: the curvature term of a rotation's second
/// derivative.
inline Mat3 RightJacobianTimesVectorDerivative(const Vec3& phi, const Vec3& v,
                                               const Coefficients& c) {
  const Vec3 pxv = phi.cross(v);
  const double pv = phi.dot(v);
  const double t2 = phi.squaredNorm();
  // -a phi x v:  -(phi x v) a'/t phi^T + a hat(v)
  Mat3 d = -c.da_t * pxv * phi.transpose() + c.a * Hat(v);
  // b phi x (phi x v) = b (phi (phi.v) - v t^2)
  const Vec3 w = phi * pv - v * t2;
  d += c.db_t * w * phi.transpose();
  d += c.b * (phi * v.transpose() + pv * Mat3::Identity() - 2.0 * v * phi.transpose());
  return d;
}

/// Log: the rotation vector of R, |phi| <= pi.
inline Vec3 Log(const Mat3& R) {
  const double ct = std::clamp((R.trace() - 1.0) * 0.5, -1.0, 1.0);
  const double t = std::acos(ct);
  const Vec3 w(R(2, 1) - R(1, 2), R(0, 2) - R(2, 0), R(1, 0) - R(0, 1));
  if (t < 1e-6) return 0.5 * w;
  if (t > M_PI - 1e-6) {
    // Near pi: read the axis from the symmetric part.
    const Mat3 B = 0.5 * (R + Mat3::Identity());
    int k;
    B.diagonal().maxCoeff(&k);
    Vec3 axis = B.col(k) / std::sqrt(std::max(B(k, k), 1e-300));
    if (axis.dot(w) < 0.0) axis = -axis;
    return t * axis.normalized();
  }
  return t / (2.0 * std::sin(t)) * w;
}

}  // namespace cathplan::so3
