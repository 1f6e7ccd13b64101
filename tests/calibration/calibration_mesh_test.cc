// Fitting a mesh surface's pose (issue #12): the surface group on a mesh is a rigid offset
// and rotation of the mesh (model/posed_surface.h), recovered on synthetic truth within the
// reported standard errors; the posed mesh against the same triangles moved before the
// build, its bad poses named.
#include <gtest/gtest.h>

#include <cmath>

#include "model/model_io.h"
#include "model/posed_surface.h"
#include "tests/calibration/calibration_fixtures.h"

namespace cathplan {
namespace {

constexpr double kNoise = 1e-4;

struct MeshCase {
  testing::Truth truth;
  std::vector<std::string> undetermined;  // the parameters the data cannot see
};

void ExpectPoseRecovered(const MeshCase& c) {
  const testing::Truth& t = c.truth;
  SCOPED_TRACE(t.name);
  testing::SyntheticExperiment e(t, 31);
  const CalibrationParameters& params = e.params;
  const VectorXd& p_true = e.p_true;
  const Model& nominal = e.nominal;
  ASSERT_STREQ(nominal.surface->kind(), "mesh");
  const auto obs = e.Observed(50, kNoise);
  const auto held_out = e.Observed(20, kNoise);
  CalibrationOptions options;
  options.groups = t.groups;
  const CalibrationResult r = Calibrate(t.nominal, nominal, obs, options);
  ASSERT_EQ(r.status, Status::kOk) << r.message;
  const int contacts = std::count(r.in_contact.begin(), r.in_contact.end(), true);
  EXPECT_GT(contacts, 5);
  EXPECT_LT(contacts, 45);
  for (int j = 0; j < params.size(); ++j) {
    const std::string& name = r.info[j].name;
    const bool blind = std::find(c.undetermined.begin(), c.undetermined.end(), name) != c.undetermined.end();
    EXPECT_EQ(r.identifiable[j], !blind) << name;
    if (!r.identifiable[j]) {
      EXPECT_EQ(r.value[j], r.initial[j]) << "held: " << name;
      continue;
    }
    EXPECT_LE(std::abs(r.value[j] - p_true[j]), 3.0 * r.standard_error[j])
        << name << ": fitted " << r.value[j] << " +- " << r.standard_error[j] << ", true " << p_true[j];
  }
  for (const std::string& name : c.undetermined) {
    bool named = false;
    for (const auto& d : r.unidentifiable)
      for (const auto& p : d.parameters()) named = named || p == name;
    EXPECT_TRUE(named) << name << " is not named in a reported direction";
  }
  // The fitted file carries the pose in Mesh.position and Mesh.rotation.
  const Model fitted = testing::Validated(r.fitted);
  ASSERT_NE(dynamic_cast<const PosedSurface*>(fitted.surface.get()), nullptr);
  const double nominal_rms = testing::PredictionRms(t.nominal, held_out);
  const double fitted_rms = testing::PredictionRms(r.fitted, held_out);
  std::printf("[ %s ] held-out rms nominal %.3f mm, fitted %.4f mm; %d in contact; %zu directions held; %.0f ms\n",
              t.name, 1e3 * nominal_rms, 1e3 * fitted_rms, contacts, r.unidentifiable.size(), 1e3 * r.solve_seconds);
  EXPECT_GT(nominal_rms, 1e-3);
  EXPECT_LT(fitted_rms, 1.5 * kNoise);
}

TEST(CalibrationMesh, PoseOfAnEllipsoidMeshRecovered) {
  ExpectPoseRecovered({{"ellipsoid mesh", testing::Weighted(testing::RodBesideEllipsoidMesh()),
                        {"rest-curvature", "surface", "stiffness"},
                        {{"rest-curvature.y", 0.5}, {"surface.translation.x", -0.002},
                         {"surface.rotation.y", 3.0 * M_PI / 180.0}, {"stiffness.bending", 0.85}},
                        0.006, 1.0},
                       {}});
}

TEST(PosedMesh, IsTheMeshMovedAndItsDerivativesAreExact) {
  // The posed mesh (Mesh.position, Mesh.rotation) against the same triangles moved before
  // the build (an independent surface: its own grid), and its gradient and Hessian against
  // central differences of its values.
  const testing::TriMesh local = testing::EllipsoidMesh(2, Vec3(0.03, 0.02, 0.025));
  const Mat3 R = Eigen::AngleAxisd(0.7, Vec3(1, -2, 0.5).normalized()).toRotationMatrix();
  const Vec3 t(0.01, -0.02, 0.05);
  const double smoothing = 3e-4;
  v1::Model posed = testing::SteerableRod(), moved = testing::SteerableRod();
  testing::SetPosedMesh(&posed, local, smoothing, t, R, false);
  testing::TriMesh world = local;
  for (auto& v : world.vertices) v = R * v + t;
  *moved.mutable_surface()->mutable_mesh() = world.ToProto(smoothing);
  const Model a = testing::Validated(posed), b = testing::Validated(moved);
  std::mt19937 rng(5);
  std::normal_distribution<double> g;
  for (int k = 0; k < 40; ++k) {
    // Points within 2 mm of the surface.
    const Vec3 dir = Vec3(g(rng), g(rng), g(rng)).normalized();
    const Vec3 x = R * Vec3(0.03, 0.02, 0.025).cwiseProduct(dir) + t + 2e-3 * std::tanh(g(rng)) * (R * dir);
    const SurfaceValue va = a.surface->Evaluate(x), vb = b.surface->Evaluate(x);
    EXPECT_NEAR(va.h, vb.h, 2.0 * smoothing) << x.transpose();
    EXPECT_NEAR(va.h, a.surface->Value(x), 1e-15);
    EXPECT_LT((va.grad - vb.grad).norm(), 0.05) << "normals within 3 degrees";
    const double e = 1e-6;
    for (int c = 0; c < 3; ++c) {
      const Vec3 d = e * Vec3::Unit(c);
      EXPECT_NEAR(va.grad[c], (a.surface->Value(x + d) - a.surface->Value(x - d)) / (2 * e), 1e-6);
      const Vec3 gd = (a.surface->Evaluate(x + d).grad - a.surface->Evaluate(x - d).grad) / (2 * e);
      EXPECT_LT((va.hess.col(c) - gd).norm(), 1e-4 * (1.0 + va.hess.norm())) << c;
    }
  }
  EXPECT_STREQ(a.surface->kind(), "mesh");
  EXPECT_EQ(a.surface->approximation_error(), testing::Validated(posed).surface->approximation_error());
}

TEST(PosedMesh, BadPoseIsNamed) {
  v1::Model m = testing::SteerableRod();
  testing::SetPosedMesh(&m, testing::EllipsoidMesh(1, Vec3(0.03, 0.02, 0.025)), 3e-4, Vec3(0.05, 0, 0.05),
                        Mat3::Identity(), false);
  Model model;
  std::string why;
  v1::Model bad = m;
  bad.mutable_surface()->mutable_mesh()->mutable_position()->RemoveLast();
  EXPECT_FALSE(ModelFromProto(bad, &model, &why));
  EXPECT_NE(why.find("surface.mesh.position must have exactly 3 numbers"), std::string::npos) << why;
  bad = m;
  bad.mutable_surface()->mutable_mesh()->set_rotation(0, 2.0);
  EXPECT_FALSE(ModelFromProto(bad, &model, &why));
  EXPECT_NE(why.find("surface.mesh.rotation must be orthonormal"), std::string::npos) << why;
  auto set_rotation = [](v1::Model* target, const Mat3& R) {
    for (int k = 0; k < 9; ++k) target->mutable_surface()->mutable_mesh()->set_rotation(k, R(k / 3, k % 3));
  };
  bad = m;
  set_rotation(&bad, Vec3(-1, -1, 1).asDiagonal());  // a rotation (half a turn about z)
  EXPECT_TRUE(ModelFromProto(bad, &model, &why)) << why;
  set_rotation(&bad, Vec3(-1, 1, 1).asDiagonal());  // a reflection
  EXPECT_FALSE(ModelFromProto(bad, &model, &why));
  EXPECT_NE(why.find("determinant +1"), std::string::npos) << why;
  bad = m;
  bad.mutable_surface()->mutable_mesh()->set_position(1, std::nan(""));
  EXPECT_FALSE(ModelFromProto(bad, &model, &why));
  EXPECT_NE(why.find("surface.mesh.position"), std::string::npos) << why;
}

}  // namespace
}  // namespace cathplan
