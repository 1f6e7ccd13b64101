// The planner's only view of the surface: its chart (model.md § Surface constraint,
// contact.md § Surface coordinates on any surface). On the plane the chart is exact:
// origin p0, axes e1, e2 = n x e1, normal n.
#pragma once

#include <Eigen/Core>

#include "model/model.h"

namespace cathplan {

/// The chart coordinates y = [e1 e2]^T (x - o) of a spatial point x (m).
inline Eigen::Vector2d ChartCoordinates(const Model& model, const Vec3& x) {
  const Plane& p = *model.plane;
  return {p.e1.dot(x - p.point), p.e2.dot(x - p.point)};
}

/// The surface point with chart coordinates y (m).
inline Vec3 ChartPoint(const Model& model, const Eigen::Vector2d& y) {
  const Plane& p = *model.plane;
  return p.point + p.e1 * y[0] + p.e2 * y[1];
}

/// The unit normal at the chart origin, towards the free side.
inline Vec3 ChartNormal(const Model& model) { return model.plane->normal; }

}  // namespace cathplan
