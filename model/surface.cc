#include "model/surface.h"

#include <algorithm>
#include <cmath>

namespace cathplan {
namespace {

// h on the surface is zero to this (m) after a projection: far below kContactTolerance.
constexpr double kProjectionTolerance = 1e-13;

class PlaneSurface final : public Surface {
 public:
  PlaneSurface(const Vec3& point, const Vec3& normal) : p0_(point), n_(normal) {}
  SurfaceValue Evaluate(const Vec3& x) const override {
    SurfaceValue v;
    v.h = n_.dot(p0_ - x);
    v.grad = -n_;
    return v;
  }
  double Value(const Vec3& x) const override { return n_.dot(p0_ - x); }
  const char* kind() const override { return "plane"; }
  bool is_flat() const override { return true; }

 private:
  Vec3 p0_, n_;
};

// Sphere and cylinder: h = s (rho^2 - r^2) / 2r, rho the distance from the centre or the
// axis. On the surface it is the signed distance to first order (h = 0, grad h the unit
// normal); unlike the distance itself (whose Hessian grows as 1 / rho towards the centre or
// the axis, which made Ipopt cycle on a rod in a tube) it is smooth everywhere. The zero
// set, grad h on it, the reduced Hessian of the Lagrangian and the Jacobians are the same
// as with the exact distance: only Hess h along the normal differs.
class SphereSurface final : public Surface {
 public:
  SphereSurface(const Vec3& c, double r, bool inside) : c_(c), r_(r), s_(inside ? 1.0 : -1.0) {}
  SurfaceValue Evaluate(const Vec3& x) const override {
    SurfaceValue v;
    const Vec3 d = x - c_;
    v.h = s_ * (d.squaredNorm() - r_ * r_) / (2.0 * r_);
    v.grad = (s_ / r_) * d;
    v.hess = (s_ / r_) * Mat3::Identity();
    return v;
  }
  double Value(const Vec3& x) const override {
    return s_ * ((x - c_).squaredNorm() - r_ * r_) / (2.0 * r_);
  }
  const char* kind() const override { return "sphere"; }

 private:
  Vec3 c_;
  double r_, s_;
};

class CylinderSurface final : public Surface {
 public:
  CylinderSurface(const Vec3& p, const Vec3& a, double r, bool inside)
      : p_(p), a_(a), r_(r), s_(inside ? 1.0 : -1.0) {}
  SurfaceValue Evaluate(const Vec3& x) const override {
    SurfaceValue v;
    const Vec3 d = x - p_;
    const Vec3 radial = d - a_ * a_.dot(d);
    v.h = s_ * (radial.squaredNorm() - r_ * r_) / (2.0 * r_);
    v.grad = (s_ / r_) * radial;
    v.hess = (s_ / r_) * (Mat3::Identity() - a_ * a_.transpose());
    return v;
  }
  const char* kind() const override { return "cylinder"; }

 private:
  Vec3 p_, a_;
  double r_, s_;
};

// h = s g / |G| with g = (|z|^2 - 1) / 2, z = D^-1 R^T (x - c), G = grad g = M (x - c),
// M = R D^-2 R^T. g is quadratic, so h is smooth wherever G != 0 (everywhere but the
// centre); on the surface grad h = s G / |G| is the unit normal.
class EllipsoidSurface final : public Surface {
 public:
  EllipsoidSurface(const Vec3& c, const Mat3& R, const Vec3& radii, bool inside)
      : c_(c), s_(inside ? 1.0 : -1.0) {
    M_ = R * radii.cwiseInverse().cwiseAbs2().asDiagonal() * R.transpose();
  }
  SurfaceValue Evaluate(const Vec3& x) const override {
    SurfaceValue v;
    const Vec3 d = x - c_;
    const Vec3 G = M_ * d;
    const double g = 0.5 * (d.dot(G) - 1.0);
    const double s = G.norm();
    if (!(s > 0.0)) {
      v.h = -s_ * 1e300;  // the centre: as far from the surface as it gets
      return v;
    }
    const Vec3 ds = M_ * G / s;                                    // grad |G|
    const Mat3 dds = (M_ * M_ - ds * ds.transpose()) / s;          // Hess |G|
    v.h = s_ * g / s;
    v.grad = s_ * (G / s - g * ds / (s * s));
    v.hess = s_ * (M_ / s - (G * ds.transpose() + ds * G.transpose()) / (s * s) +
                   2.0 * g * ds * ds.transpose() / (s * s * s) - g * dds / (s * s));
    return v;
  }
  const char* kind() const override { return "ellipsoid"; }

 private:
  Vec3 c_;
  Mat3 M_;
  double s_;
};

}  // namespace

bool Surface::Project(const Vec3& x, Vec3* on_surface) const {
  Vec3 p = x;
  for (int k = 0; k < 60; ++k) {
    const SurfaceValue v = Evaluate(p);
    if (!std::isfinite(v.h)) return false;
    if (std::abs(v.h) <= kProjectionTolerance) {
      *on_surface = p;
      return true;
    }
    const double gg = v.grad.squaredNorm();
    if (!(gg > 0.0)) return false;
    p -= v.grad * (v.h / gg);
  }
  return false;
}

Vec3 Surface::FreeNormal(const Vec3& x) const {
  const Vec3 g = Evaluate(x).grad;
  const double norm = g.norm();
  return norm > 0.0 ? Vec3(-g / norm) : Vec3::Zero();
}

std::unique_ptr<Surface> MakePlane(const Vec3& point, const Vec3& normal) {
  return std::make_unique<PlaneSurface>(point, normal);
}
std::unique_ptr<Surface> MakeSphere(const Vec3& center, double radius, bool inside) {
  return std::make_unique<SphereSurface>(center, radius, inside);
}
std::unique_ptr<Surface> MakeEllipsoid(const Vec3& center, const Mat3& rotation,
                                       const Vec3& radii, bool inside) {
  return std::make_unique<EllipsoidSurface>(center, rotation, radii, inside);
}
std::unique_ptr<Surface> MakeCylinder(const Vec3& point, const Vec3& direction, double radius,
                                      bool inside) {
  return std::make_unique<CylinderSurface>(point, direction, radius, inside);
}

bool MakeChart(const Surface& surface, const Vec3& origin, const Vec3& axis, double max_distance,
               SurfaceChart* chart, std::string* why) {
  Vec3 o;
  if (!surface.Project(origin, &o)) {
    *why = "cannot be projected onto the surface";
    return false;
  }
  const double dist = (o - origin).norm();
  if (dist > max_distance) {
    char buf[160];
    std::snprintf(buf, sizeof buf, "lies %.4g m from the surface (more than %.4g m)", dist,
                  max_distance);
    *why = buf;
    return false;
  }
  const Vec3 n = surface.FreeNormal(o);
  const Vec3 t = axis - n * n.dot(axis);
  if (!(t.norm() > 1e-6 * axis.norm())) {
    *why = "axis is normal to the surface at the origin";
    return false;
  }
  chart->origin = o;
  chart->normal = n;
  chart->e1 = t.normalized();
  chart->e2 = n.cross(chart->e1);
  return true;
}

bool ChartPoint(const Surface& surface, const SurfaceChart& chart, const Eigen::Vector2d& y,
                double reach, Vec3* x) {
  const Vec3 base = chart.origin + chart.e1 * y[0] + chart.e2 * y[1];
  auto f = [&](double t) { return surface.Value(base + chart.normal * t); };
  double f0 = f(0.0);
  if (!std::isfinite(f0)) return false;
  // The nearest sign change of f along the line, scanning outwards from t = 0 both ways.
  double lo = 0.0, hi = 0.0, f_lo = f0, f_hi = f0;
  bool found = f0 == 0.0;
  const int kScan = 256;
  for (int k = 1; k <= kScan && !found; ++k) {
    for (double sign : {1.0, -1.0}) {
      const double t_prev = sign * reach * (k - 1) / kScan, t = sign * reach * k / kScan;
      const double fp = f(t_prev), ft = f(t);
      if (std::isfinite(fp) && std::isfinite(ft) && (fp <= 0.0) != (ft <= 0.0)) {
        lo = t_prev;
        hi = t;
        f_lo = fp;
        f_hi = ft;
        found = true;
        break;
      }
    }
  }
  if (!found) return false;
  // Illinois regula falsi on [lo, hi].
  double t = lo;
  int side = 0;
  for (int k = 0; k < 200 && f_lo != 0.0; ++k) {
    t = lo - f_lo * (hi - lo) / (f_hi - f_lo);
    const double ft = f(t);
    if (std::abs(ft) <= kProjectionTolerance) break;
    if ((ft <= 0.0) == (f_lo <= 0.0)) {
      lo = t;
      f_lo = ft;
      if (side == -1) f_hi *= 0.5;
      side = -1;
    } else {
      hi = t;
      f_hi = ft;
      if (side == 1) f_lo *= 0.5;
      side = 1;
    }
  }
  *x = base + chart.normal * t;
  return std::abs(surface.Value(*x)) <= 1e-12;
}

}  // namespace cathplan
