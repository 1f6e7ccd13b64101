// A via-point file's 'x,y,z' form (contact.md, planner/planner.h ProjectViaPoints): points in
// space are projected onto the surface and read in its chart. Against the closed form on a
// sphere (the radial projection) and a cylinder (the projection onto the axis' normal
// plane), inside and out; on an ellipsoid the projection lies on it, near its normal line.
#include <random>

#include <gtest/gtest.h>

#include "planner/planner.h"
#include "tests/contact_fixtures.h"

namespace cathplan {
namespace {

v1::Model RodWith(const std::function<void(v1::Model*)>& surface, const Vec3& origin) {
  v1::Model m = testing::UniformRodProto(6);
  surface(&m);
  testing::SetChart(&m, origin, Vec3(1, 0, 0));
  return m;
}

TEST(ViaPointProjection, MatchesTheClosedFormOnSpheresAndCylinders) {
  const Vec3 c(0.01, -0.02, 0.15);
  const double r = 0.03;
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> off(-0.002, 0.002), ang(-0.6, 0.6);
  for (bool inside : {false, true}) {
    SCOPED_TRACE(inside ? "inside" : "outside");
    // The sphere: the chart at its lowest point, the points around it.
    const Model sphere = testing::Validated(RodWith(
        [&](v1::Model* m) { testing::SetSphere(m, c, r, inside); }, c - Vec3(0, 0, r)));
    // The cylinder along y through c: the chart at its lowest line.
    const Model cylinder = testing::Validated(RodWith(
        [&](v1::Model* m) { testing::SetCylinder(m, c, Vec3(0, 1, 0), r, inside); }, c - Vec3(0, 0, r)));
    std::vector<Vec3> points, on_sphere, on_cylinder;
    for (int k = 0; k < 12; ++k) {
      const double a = ang(rng), b = ang(rng);
      const Vec3 dir(std::sin(a) * std::cos(b), std::sin(b), -std::cos(a) * std::cos(b));
      const Vec3 x = c + (r + off(rng)) * dir;
      points.push_back(x);
      on_sphere.push_back(c + r * (x - c).normalized());
      Vec3 radial = x - c;
      radial.y() = 0.0;
      on_cylinder.push_back(c + Vec3(0, x.y() - c.y(), 0) + r * radial.normalized());
    }
    for (const auto& [model, truth] : {std::make_pair(&sphere, &on_sphere), std::make_pair(&cylinder, &on_cylinder)}) {
      std::vector<Eigen::Vector2d> via;
      std::string why;
      ASSERT_TRUE(ProjectViaPoints(*model, points, &via, &why)) << why;
      ASSERT_EQ(via.size(), points.size());
      for (size_t k = 0; k < points.size(); ++k) {
        EXPECT_LT((via[k] - model->chart->Coordinates((*truth)[k])).norm(), 1e-10) << "point " << k;
      }
    }
  }
}

TEST(ViaPointProjection, OnAnEllipsoidLandsOnItNearItsNormal) {
  const Vec3 c(0.0, 0.0, 0.15), radii(0.03, 0.025, 0.02);
  const Model m = testing::Validated(RodWith(
      [&](v1::Model* p) { testing::SetEllipsoid(p, c, Mat3::Identity(), radii, true); }, c - Vec3(0, 0, 0.02)));
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-0.008, 0.008), off(-0.0015, 0.0015);
  std::vector<Vec3> points;
  for (int k = 0; k < 10; ++k) {
    const Vec3 s = c + Vec3(u(rng), u(rng), 0) - Vec3(0, 0, 0.02);
    points.push_back(s + Vec3(0, 0, off(rng)));
  }
  std::vector<Eigen::Vector2d> via;
  std::string why;
  ASSERT_TRUE(ProjectViaPoints(m, points, &via, &why)) << why;
  for (size_t k = 0; k < points.size(); ++k) {
    // The chart: origin the floor point, n = +z (inside free), e1 = x, e2 = n x e1 = y. The
    // floor point with these coordinates, from the ellipsoid's equation:
    const double x = via[k].x(), y = via[k].y();
    const Vec3 p(x, y, c.z() - radii.z() * std::sqrt(1.0 - std::pow(x / radii.x(), 2) - std::pow(y / radii.y(), 2)));
    EXPECT_LT(std::abs(m.surface->Value(p)), 1e-12) << "point " << k;
    // The input lies near the surface's normal line there: the projection follows grad h
    // (Newton steps on h), which on an ellipsoid (h = g / |grad g|, not a distance) leaves
    // the nearest point by ~1e-4 of the offset here (measured); on the sphere and the
    // cylinder above it is exact.
    const Vec3 normal = m.surface->Evaluate(p).grad.normalized();
    const Vec3 along = points[k] - p;
    EXPECT_LT(along.cross(normal).norm(), 1e-3 * along.norm()) << "point " << k;
  }
}

}  // namespace
}  // namespace cathplan
