// The contact layer's shapes: the one place that knows what a surface is (contact.md).
//
// A Surface is a constraint function of a point in space, h(x) (m):
//   h(x) <= 0 on the free side, h = 0 on the surface, |grad h| = 1 on the surface,
//   smooth (C^2) in a band around it.
// With such an h the multiplier of h(q) <= 0 at a contact point q is the normal contact
// force in newtons. The solvers, the KKT module and the planner see only h, grad h and the
// Hessian of h at contact points (model/kinematics.h), never a shape.
//
// Shapes (contact.md § One surface, any shape):
//   plane      h = n^T (p0 - x)                             (the exact signed distance)
//   sphere     h = s (rho^2 - r^2) / 2r,  rho = |x - c|
//   cylinder   h = s (rho^2 - r^2) / 2r,  rho = |(I - a a^T)(x - p)|
//   ellipsoid  h = s g / |grad g|,  g = (|D^-1 R^T (x - c)|^2 - 1) / 2
// The curved ones are signed distances to first order at the surface (h = 0, |grad h| = 1
// there) and smooth everywhere but the ellipsoid's centre; contact.md allows any such h, and
// the exact distance to a sphere's centre or a cylinder's axis is not smooth there (see
// surface.cc). Nothing a result reports depends on the choice: the zero set, the normal,
// the contact force, the reduced Hessian and the Jacobians are the same.
//   mesh       model/mesh_surface.h
// with s = +1 when the free side is inside the shape (`inside`), -1 when it is outside.
#pragma once

#include <memory>
#include <string>

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace cathplan {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;

/// h and its first two derivatives in space at one point.
struct SurfaceValue {
  double h = 0.0;              // (m)
  Vec3 grad = Vec3::Zero();    // dh/dx (1)
  Mat3 hess = Mat3::Zero();    // d2h/dx2 (1/m), symmetric
};

class Surface {
 public:
  virtual ~Surface() = default;

  /// h, grad h and Hess h at x.
  virtual SurfaceValue Evaluate(const Vec3& x) const = 0;
  /// h alone (may be cheaper).
  virtual double Value(const Vec3& x) const { return Evaluate(x).h; }
  /// "plane", "sphere", "ellipsoid", "cylinder", "mesh".
  virtual const char* kind() const = 0;
  /// True when Hess h = 0 everywhere (the plane): hot paths skip the curvature term.
  virtual bool is_flat() const { return false; }
  /// The largest distance (m) between the zero set of h and the shape it stands for (a
  /// mesh's triangles); 0 for the analytic shapes.
  virtual double approximation_error() const { return 0.0; }

  /// The point of the surface reached from x along grad h (Newton on h, a few steps). False
  /// when it does not converge or grad h vanishes on the way.
  bool Project(const Vec3& x, Vec3* on_surface) const;
  /// The unit normal at x pointing to the free side: -grad h / |grad h|.
  Vec3 FreeNormal(const Vec3& x) const;
};

/// Constructors of the analytic shapes; arguments as in contact.md (validated by the
/// caller: model/model_io.cc). `inside`: the free side is inside the closed shape.
std::unique_ptr<Surface> MakePlane(const Vec3& point, const Vec3& normal);
std::unique_ptr<Surface> MakeSphere(const Vec3& center, double radius, bool inside);
/// `rotation` R maps the ellipsoid's axes to space; `radii` its semi-axes (m).
std::unique_ptr<Surface> MakeEllipsoid(const Vec3& center, const Mat3& rotation,
                                       const Vec3& radii, bool inside);
/// An infinite cylinder: a point on its axis, the unit axis direction, the radius (m).
std::unique_ptr<Surface> MakeCylinder(const Vec3& point, const Vec3& direction, double radius,
                                      bool inside);

/// Surface coordinates (contact.md § Surface coordinates on any surface): the orthographic
/// chart onto the tangent plane at `origin`, y = [e1 e2]^T (x - o). `normal` is the free-side
/// normal at the origin, e2 = normal x e1.
struct SurfaceChart {
  Vec3 origin = Vec3::Zero();
  Vec3 normal = Vec3::UnitZ();
  Vec3 e1 = Vec3::UnitX();
  Vec3 e2 = Vec3::UnitY();

  /// y (m) of a point in space.
  Eigen::Vector2d Coordinates(const Vec3& x) const {
    const Vec3 d = x - origin;
    return {e1.dot(d), e2.dot(d)};
  }
  /// [e1 e2]^T (2 x 3): dy/dx.
  Eigen::Matrix<double, 2, 3> Tangents() const {
    Eigen::Matrix<double, 2, 3> E;
    E.row(0) = e1.transpose();
    E.row(1) = e2.transpose();
    return E;
  }
};

/// Builds the chart of `surface` from a user's origin and axis: the origin is projected
/// onto the surface, the axis onto the tangent plane there. False with *why when the origin
/// cannot be projected, lies farther than `max_distance` (m) from the surface, or the axis
/// is (nearly) normal to it.
bool MakeChart(const Surface& surface, const Vec3& origin, const Vec3& axis, double max_distance,
               SurfaceChart* chart, std::string* why);

/// The surface point with chart coordinates y nearest the origin along the chart's normal:
/// h(o + e1 y1 + e2 y2 + t n) = 0 for the root t of least |t| (contact.md). False when the
/// line through that chart point along n does not meet the surface within `reach` (m).
bool ChartPoint(const Surface& surface, const SurfaceChart& chart, const Eigen::Vector2d& y,
                double reach, Vec3* x);

}  // namespace cathplan
