// The contact layer's shapes (model/surface.h) against central differences and their
// defining properties: h < 0 on the free side, h = 0 and |grad h| = 1 on the surface.
#include "model/surface.h"

#include <random>

#include <gtest/gtest.h>

#include "model/so3.h"
#include "tests/fixtures.h"

namespace cathplan {
namespace {

struct ShapeCase {
  std::string name;
  std::function<std::unique_ptr<Surface>()> make;
  Vec3 near;      // a point the surface passes near (for sampling)
  Vec3 inward;    // a direction that points to the free side at `near`
};

Mat3 SomeRotation() { return so3::Exp(Vec3(0.3, -0.5, 0.7)); }

std::vector<ShapeCase> Shapes() {
  const Vec3 c(0.01, -0.02, 0.03);
  return {
      {"plane", [] { return MakePlane(Vec3(0, 0, -0.05), Vec3(0.6, 0, 0.8)); },
       Vec3(0, 0, -0.05), Vec3(0.6, 0, 0.8)},
      {"sphere_outside", [c] { return MakeSphere(c, 0.02, false); }, c + Vec3(0.02, 0, 0),
       Vec3(1, 0, 0)},
      {"sphere_inside", [c] { return MakeSphere(c, 0.02, true); }, c + Vec3(0, 0.02, 0),
       Vec3(0, -1, 0)},
      {"ellipsoid_outside", [c] { return MakeEllipsoid(c, SomeRotation(), Vec3(0.03, 0.02, 0.015), false); },
       c + SomeRotation() * Vec3(0.03, 0, 0), SomeRotation() * Vec3(1, 0, 0)},
      {"ellipsoid_inside", [c] { return MakeEllipsoid(c, SomeRotation(), Vec3(0.03, 0.02, 0.015), true); },
       c + SomeRotation() * Vec3(0, 0, 0.015), SomeRotation() * Vec3(0, 0, -1)},
      {"cylinder_outside", [c] { return MakeCylinder(c, Vec3(0, 0.6, 0.8), 0.01, false); },
       c + Vec3(0.01, 0, 0), Vec3(1, 0, 0)},
      {"cylinder_inside", [c] { return MakeCylinder(c, Vec3(0, 0.6, 0.8), 0.01, true); },
       c + Vec3(-0.01, 0, 0), Vec3(1, 0, 0)},
  };
}

void PrintTo(const ShapeCase& c, std::ostream* os) { *os << c.name; }

class SurfaceShape : public ::testing::TestWithParam<ShapeCase> {};

TEST_P(SurfaceShape, DerivativesMatchCentralDifferences) {
  const std::unique_ptr<Surface> s = GetParam().make();
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> d(-0.004, 0.004);
  constexpr double kStep = 1e-6;  // m: O(h^2) error ~ 1e-12 relative to a curvature of 1/cm
  for (int trial = 0; trial < 20; ++trial) {
    const Vec3 x = GetParam().near + Vec3(d(rng), d(rng), d(rng));
    const SurfaceValue v = s->Evaluate(x);
    EXPECT_DOUBLE_EQ(v.h, s->Value(x));
    auto h = [&](const VectorXd& p) { return VectorXd::Constant(1, s->Value(p)); };
    auto g = [&](const VectorXd& p) { return VectorXd(s->Evaluate(p).grad); };
    const MatrixXd grad_fd = testing::CentralDifference(h, VectorXd(x), 0.2 * kStep);
    const MatrixXd hess_fd = testing::CentralDifference(g, VectorXd(x), kStep);
    EXPECT_LT((grad_fd.transpose() - v.grad).norm(), 1e-8) << "trial " << trial;
    EXPECT_LT((hess_fd - v.hess).norm(), 1e-6 * std::max(1.0, v.hess.norm())) << "trial " << trial;
    EXPECT_LT((v.hess - v.hess.transpose()).norm(), 1e-12 * std::max(1.0, v.hess.norm()));
  }
}

TEST_P(SurfaceShape, IsASignedDistanceToFirstOrderOnTheSurfaceAndNegativeOnTheFreeSide) {
  const std::unique_ptr<Surface> s = GetParam().make();
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> d(-0.003, 0.003);
  for (int trial = 0; trial < 20; ++trial) {
    Vec3 on;
    ASSERT_TRUE(s->Project(GetParam().near + Vec3(d(rng), d(rng), d(rng)), &on));
    const SurfaceValue v = s->Evaluate(on);
    EXPECT_LT(std::abs(v.h), 1e-13);
    // |grad h| = 1 on the zero set; the projection leaves |h| <= 1e-13 m, where the curvature
    // of these shapes (<= 1 / 1.5 mm) moves |grad h| by at most ~1e-10.
    EXPECT_NEAR(v.grad.norm(), 1.0, 1e-10);
    // A step to the free side lowers h by the step, to first order.
    const Vec3 n = s->FreeNormal(on);
    EXPECT_NEAR(s->Value(on + 1e-6 * n), -1e-6, 1e-9);
    EXPECT_GT(s->Value(on - 1e-6 * n), 0.0);
  }
  // The free side is the one the case names.
  EXPECT_LT(s->Value(GetParam().near + 1e-3 * GetParam().inward), 0.0);
  EXPECT_GT(s->Value(GetParam().near - 1e-3 * GetParam().inward), 0.0);
}

TEST_P(SurfaceShape, ChartPointsHaveTheirCoordinatesAndLieOnTheSurface) {
  const std::unique_ptr<Surface> s = GetParam().make();
  SurfaceChart chart;
  std::string why;
  // An axis not along the normal: project a fixed direction.
  const Vec3 axis = GetParam().inward.cross(Vec3(0.3, 0.4, 0.5)).normalized();
  ASSERT_TRUE(MakeChart(*s, GetParam().near + 1e-4 * GetParam().inward, axis, 0.01, &chart, &why))
      << why;
  EXPECT_NEAR(chart.e1.dot(chart.normal), 0.0, 1e-12);
  EXPECT_NEAR(chart.e2.dot(chart.e1), 0.0, 1e-12);
  EXPECT_LT((chart.normal - s->FreeNormal(chart.origin)).norm(), 1e-12);
  for (const Eigen::Vector2d& y : {Eigen::Vector2d(0.002, -0.001), Eigen::Vector2d(-0.004, 0.003)}) {
    Vec3 x;
    ASSERT_TRUE(ChartPoint(*s, chart, y, 0.05, &x));
    EXPECT_LT((chart.Coordinates(x) - y).norm(), 1e-12);
    EXPECT_LT(std::abs(s->Value(x)), 1e-12);
  }
}

INSTANTIATE_TEST_SUITE_P(Shapes, SurfaceShape, ::testing::ValuesIn(Shapes()),
                         [](const auto& p) { return p.param.name; });

TEST(SurfaceChartTest, AnOriginFarFromTheSurfaceIsRefused) {
  const std::unique_ptr<Surface> s = MakeSphere(Vec3::Zero(), 0.02, true);
  SurfaceChart chart;
  std::string why;
  EXPECT_FALSE(MakeChart(*s, Vec3(0.0, 0.0, 0.05), Vec3::UnitX(), 0.01, &chart, &why));
  EXPECT_NE(why.find("from the surface"), std::string::npos) << why;
  // An axis along the normal cannot give a tangent.
  EXPECT_FALSE(MakeChart(*s, Vec3(0.0, 0.0, 0.02), Vec3::UnitZ(), 0.01, &chart, &why));
  EXPECT_NE(why.find("normal"), std::string::npos) << why;
}

}  // namespace
}  // namespace cathplan
