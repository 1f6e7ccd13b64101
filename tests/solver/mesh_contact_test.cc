// Equilibria on a mesh against the analytic shape it was made from: a catheter pressed onto
// the mesh of an ellipsoid (from inside a chamber, and onto an obstacle from outside) lands
// where it lands on the ellipsoid, within what the mesh's stated error allows, and closer
// as the mesh is refined. Both the default solver (Newton) and Ipopt.
#include <cstdio>

#include "kkt/solve.h"
#include "model/mesh_surface.h"
#include "tests/fixtures.h"
#include "tests/mesh_fixtures.h"

namespace cathplan {
namespace {

struct PressedRod {
  const char* name;
  bool inside;
  Vec3 center, radii;
  Mat3 R;
  Vec3 tip_force;  // (N) a dead load at the tip that presses it onto the ellipsoid
};

// A 20 mm rod of 8 joints clamped at (0, -5, 0) mm along +y.
v1::Model RodOnEllipsoid(const PressedRod& s) {
  v1::Model proto = testing::UniformRodProto(8, 0.02);
  testing::SetVec(proto.mutable_base()->mutable_position(), {0, -0.005, 0});
  testing::SetVec(proto.mutable_base()->mutable_rotation(), {1, 0, 0, 0, 0, 1, 0, -1, 0});
  auto* f = proto.add_forces();
  f->set_link(8);
  f->set_distance(proto.links(8).length());
  testing::SetVec(f->mutable_force(), {s.tip_force.x(), s.tip_force.y(), s.tip_force.z()});
  auto* e = proto.mutable_surface()->mutable_ellipsoid();
  testing::SetVec(e->mutable_center(), {s.center.x(), s.center.y(), s.center.z()});
  e->clear_rotation();
  for (int r = 0; r < 3; ++r) {
    for (int c = 0; c < 3; ++c) e->add_rotation(s.R(r, c));
  }
  testing::SetVec(e->mutable_radii(), {s.radii.x(), s.radii.y(), s.radii.z()});
  proto.mutable_surface()->set_inside(s.inside);
  return proto;
}

EquilibriumResult Solve(const Model& model, SolverKind solver) {
  EquilibriumOptions options;
  options.solver = solver;
  return SolveEquilibrium(model, VectorXd(), VectorXd::Zero(model.num_dofs()), options);
}

// The largest distance from points of the triangles (barycentric samples of every face) to
// the ellipsoid: how far the mesh itself is from the shape (its chords).
double ChordError(const testing::TriMesh& m, const Surface& ellipsoid) {
  double error = 0.0;
  for (const auto& f : m.faces) {
    for (const auto& [a, b] : {std::pair{1.0 / 3, 1.0 / 3}, {0.5, 0.0}, {0.0, 0.5}, {0.5, 0.5},
                               {0.25, 0.25}, {0.5, 0.25}, {0.25, 0.5}}) {
      const Vec3 p = m.vertices[f[0]] + a * (m.vertices[f[1]] - m.vertices[f[0]]) +
                     b * (m.vertices[f[2]] - m.vertices[f[0]]);
      Vec3 q;
      EXPECT_TRUE(ellipsoid.Project(p, &q));
      error = std::max(error, (q - p).norm());
    }
  }
  return error;
}

class MeshEquilibriumTest : public ::testing::TestWithParam<PressedRod> {};

TEST_P(MeshEquilibriumTest, AgreesWithTheAnalyticEllipsoidWithinTheMeshsErrorAndConverges) {
  const PressedRod& s = GetParam();
  const v1::Model proto = RodOnEllipsoid(s);
  const Model ellipsoid = testing::Validated(proto);
  const EquilibriumResult truth = Solve(ellipsoid, SolverKind::kDefault);
  ASSERT_EQ(truth.status, Status::kOk) << truth.message;
  ASSERT_TRUE(truth.in_contact);
  ASSERT_GT(truth.contact_force, 0.0);

  // The tip's sensitivity to a normal offset of the surface, on the analytic model: the
  // ellipsoid with every radius grown and shrunk by delta.
  constexpr double kDelta = 1e-5;
  double sensitivity = 0.0;
  {
    v1::Model grown = proto, shrunk = proto;
    for (int c = 0; c < 3; ++c) {
      grown.mutable_surface()->mutable_ellipsoid()->set_radii(c, s.radii[c] + kDelta);
      shrunk.mutable_surface()->mutable_ellipsoid()->set_radii(c, s.radii[c] - kDelta);
    }
    const EquilibriumResult a = Solve(testing::Validated(grown), SolverKind::kDefault);
    const EquilibriumResult b = Solve(testing::Validated(shrunk), SolverKind::kDefault);
    ASSERT_TRUE(a.is_success() && b.is_success());
    sensitivity = std::max(1.0, (a.tip - b.tip).norm() / (2 * kDelta));
  }

  double previous = std::numeric_limits<double>::infinity();
  for (int level : {2, 3, 4}) {
    SCOPED_TRACE("icosphere level " + std::to_string(level));
    const testing::TriMesh mesh = testing::EllipsoidMesh(level, s.radii, s.center, s.R);
    v1::Model mesh_proto = proto;
    *mesh_proto.mutable_surface()->mutable_mesh() = mesh.ToProto(1e-4);
    const Model on_mesh = testing::Validated(mesh_proto);
    // How far the smooth surface may be from the ellipsoid: its stated distance from the
    // triangles plus the triangles' own distance from the ellipsoid.
    const double stated = on_mesh.surface->approximation_error();
    const double surface_error = stated + ChordError(mesh, *ellipsoid.surface);
    double disagreement = 0.0;
    for (SolverKind solver : {SolverKind::kDefault, SolverKind::kIpopt}) {
      SCOPED_TRACE(SolverName(solver));
      const EquilibriumResult r = Solve(on_mesh, solver);
      ASSERT_EQ(r.status, Status::kOk) << r.message;
      EXPECT_TRUE(r.in_contact);
      EXPECT_LE(std::abs(r.contact_gap), kContactTolerance);
      // The tip moves with the surface: by at most the offset sensitivity times the surface's
      // error (the mesh's smoothing averages its facets, so that their slopes do not add).
      const double moved = (r.tip - truth.tip).norm();
      EXPECT_LE(moved, sensitivity * surface_error)
          << "sensitivity " << sensitivity << ", stated " << stated << " m, surface " << surface_error << " m";
      // Normal to the surface it moves by at most the surface's error itself.
      EXPECT_LE(std::abs(ellipsoid.surface->FreeNormal(truth.tip).dot(r.tip - truth.tip)), surface_error);
      disagreement = std::max(disagreement, moved);
      std::printf("[ measured ] %s level %d (%zu triangles) %s: stated %.1f um, surface %.1f um, "
                  "tip off by %.1f um, force off by %.2g%%\n",
                  s.name, level, mesh.faces.size(), SolverName(solver), 1e6 * stated, 1e6 * surface_error,
                  1e6 * moved, 100 * (r.contact_force - truth.contact_force) / truth.contact_force);
    }
    // Refined once (edges halved): the disagreement at least halves.
    EXPECT_LT(disagreement, 0.5 * previous);
    previous = disagreement;
  }
}

INSTANTIATE_TEST_SUITE_P(
    Ellipsoids, MeshEquilibriumTest,
    ::testing::Values(
        // Inside a 40 x 35 x 30 mm chamber, the tip pushed up and out onto its wall.
        PressedRod{"chamber", true, Vec3::Zero(), Vec3(0.020, 0.0175, 0.015), Mat3::Identity(),
              Vec3(0.01, 0.01, 0.2)},
        // Onto a small rotated obstacle (16 x 12 x 10 mm) beside the rod, from outside.
        PressedRod{"obstacle", false, Vec3(0.0115, 0.014, 0.0), Vec3(0.008, 0.006, 0.005),
              Eigen::AngleAxisd(0.5, Vec3(1, 2, 3).normalized()).toRotationMatrix(), Vec3(0.05, 0.01, 0.01)}),
    [](const ::testing::TestParamInfo<PressedRod>& p) { return std::string(p.param.name); });

// The bundled chamber model: Newton and Ipopt reach the same pressed equilibrium.
TEST(ChamberCatheter, NewtonAndIpoptAgreeOnThePressedTip) {
  v1::Model proto;
  Model model;
  std::string error;
  ASSERT_TRUE(LoadModel("chamber-catheter", &proto, &model, &error)) << error;
  for (const std::vector<double>& u : {std::vector<double>{-0.036, 0.133, 0.017, 0.036, -0.149, -0.050},
                                       std::vector<double>{0.05, -0.05, 0, 0.05, -0.05, 0.02}}) {
    const VectorXd currents = Eigen::Map<const VectorXd>(u.data(), 6);
    EquilibriumOptions options;
    options.solver = SolverKind::kNewton;
    const EquilibriumResult newton = SolveEquilibrium(model, currents, VectorXd::Zero(27), options);
    options.solver = SolverKind::kIpopt;
    const EquilibriumResult ipopt = SolveEquilibrium(model, currents, VectorXd::Zero(27), options);
    ASSERT_EQ(newton.status, Status::kOk) << newton.message;
    ASSERT_EQ(ipopt.status, Status::kOk) << ipopt.message;
    EXPECT_TRUE(newton.in_contact);
    EXPECT_TRUE(ipopt.in_contact);
    EXPECT_LT((newton.tip - ipopt.tip).norm(), 1e-8);
    EXPECT_NEAR(newton.contact_force, ipopt.contact_force, 1e-6 * newton.contact_force);
    EXPECT_LT(newton.kkt_residual, 1e-9);
  }
}

}  // namespace
}  // namespace cathplan
