// Parameter derivatives of the equilibrium tip (calibration/parameters.h) against central
// differences of re-solved equilibria, free and in contact, on several catheters and
// surfaces; the fitted model file against the internal model.
#include <gtest/gtest.h>

#include "calibration/calibrate.h"
#include "kkt/solve.h"
#include "model/model_io.h"
#include "tests/calibration/calibration_fixtures.h"

namespace cathplan {
namespace {

using testing::Pressing;

struct Case {
  const char* name;
  v1::Model proto;
  std::vector<std::string> groups;
  double current_scale;  // of Pressing(); 0.1: free space
  bool expect_contact;
};

// The tip of the equilibrium at p re-solved from the equilibrium `from` (the same branch).
Vec3 Tip(const CalibrationParameters& params, const VectorXd& p, const VectorXd& u,
         const EquilibriumResult& from) {
  Model model;
  params.Apply(p, &model);
  const EquilibriumResult r = SolveEquilibrium(model, u, from.theta, EquilibriumOptions(), from.lambda());
  EXPECT_TRUE(r.is_success()) << r.message;
  EXPECT_EQ(r.active_contacts(), from.active_contacts()) << "the contact set changed";
  return r.tip;
}

void ExpectDerivativesMatch(const Case& c) {
  SCOPED_TRACE(c.name);
  const Model model = testing::Validated(c.proto);
  CalibrationParameters params;
  std::string why;
  ASSERT_TRUE(CalibrationParameters::Create(c.proto, model, c.groups, &params, &why)) << why;
  // Away from the nominal point, so that every parameter's derivative is taken where it
  // is not at its initial value (rotations with J_l != I, scales != 1).
  VectorXd p = params.initial();
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> uni(-0.3, 0.3);
  for (int j = 0; j < p.size(); ++j) p[j] += uni(rng) * params.info()[j].scale;
  const VectorXd u = Pressing(model, c.current_scale);
  std::vector<TipObservation> obs(1);
  obs[0].u = u;
  obs[0].sigma = 1e-4;
  Simulation sim;
  ASSERT_TRUE(Simulate(params, p, obs, true, EquilibriumOptions(), &sim, &why)) << why;
  EXPECT_EQ(sim.in_contact[0], c.expect_contact);
  MatrixXd fd(3, p.size());
  for (int j = 0; j < p.size(); ++j) {
    const double h = 1e-3 * params.info()[j].scale;
    VectorXd pp = p, pm = p;
    pp[j] += h;
    pm[j] -= h;
    fd.col(j) = (Tip(params, pp, u, sim.equilibria[0]) - Tip(params, pm, u, sim.equilibria[0])) / (2.0 * h);
  }
  // Column by column in parameter scales: every parameter's derivative checked at its own size.
  const MatrixXd A = sim.dtip_dp[0], B = fd;
  const double norm = B.cwiseAbs().maxCoeff();
  for (int j = 0; j < p.size(); ++j) {
    const double scale = params.info()[j].scale;
    EXPECT_LE((A.col(j) - B.col(j)).norm() * scale, 1e-6 * std::max(norm * scale, 1e-6) + 1e-12)
        << params.info()[j].name << ": analytic " << A.col(j).transpose() << " vs " << B.col(j).transpose();
  }
}

TEST(CalibrationDerivatives, PlaneFreeAndInContact) {
  const std::vector<std::string> all = {"rest-curvature", "surface", "stiffness", "moment", "field", "base"};
  ExpectDerivativesMatch({"plane, free", testing::RodBesidePlane(), all, 0.1, false});
  ExpectDerivativesMatch({"plane, contact", testing::RodBesidePlane(), all, 1.0, true});
  ExpectDerivativesMatch({"plane, contact, rest per joint", testing::RodBesidePlane(5), {"rest", "surface"}, 1.0, true});
}

TEST(CalibrationDerivatives, SphereAndEllipsoidInContact) {
  const std::vector<std::string> g = {"surface", "stiffness", "moment", "field", "base"};
  ExpectDerivativesMatch({"sphere, contact", testing::RodBesideSphere(), g, 1.0, true});
  ExpectDerivativesMatch({"ellipsoid, contact", testing::RodBesideEllipsoid(), g, 1.0, true});
}

TEST(CalibrationDerivatives, MeshPoseInContact) {
  // The mesh's pose moves the constraint: its translation and rotation (model/posed_surface.h)
  // against re-solves, on the ellipsoid mesh (curved) and on the box's face (flat).
  const std::vector<std::string> g = {"surface", "stiffness", "moment", "base"};
  ExpectDerivativesMatch({"ellipsoid mesh, contact", testing::RodBesideEllipsoidMesh(), g, 1.0, true});
  ExpectDerivativesMatch({"ellipsoid mesh, free", testing::RodBesideEllipsoidMesh(), g, 0.1, false});
  ExpectDerivativesMatch({"box mesh, contact", testing::RodBesideBoxMesh(), {"surface", "rest", "stiffness"}, 1.0, true});
}

TEST(CalibrationDerivatives, CylinderWithBodyContacts) {
  // Gravity lays the rod on the tube's wall: several contact points, curved surface.
  ExpectDerivativesMatch({"tube, body contacts", testing::RodInTube(), {"surface", "stiffness", "base", "rest-curvature"}, 0.0, true});
}

TEST(CalibrationParametersTest, FittedFileIsTheModelFitted) {
  // ApplyToProto (the file written) and Apply (what the fit simulates) agree.
  for (const v1::Model& proto : {testing::RodBesidePlane(), testing::RodBesideSphere(), testing::RodBesideEllipsoid(),
                                 testing::RodInTube(), testing::RodBesideEllipsoidMesh(), testing::RodBesideBoxMesh()}) {
    const Model model = testing::Validated(proto);
    CalibrationParameters params;
    std::string why;
    ASSERT_TRUE(CalibrationParameters::Create(proto, model, {"rest-curvature", "surface", "stiffness", "moment", "field", "base"}, &params, &why)) << why;
    VectorXd p = params.initial();
    for (int j = 0; j < p.size(); ++j) p[j] += 0.5 * params.info()[j].scale * ((j % 3) - 1);
    const v1::Model fitted = params.ApplyToProto(p);
    Model reread;
    ASSERT_TRUE(ModelFromProto(fitted, &reread, &why)) << proto.name() << ": " << why;
    Model applied;
    params.Apply(p, &applied);
    const VectorXd u = Pressing(model);
    const EquilibriumResult a = SolveEquilibrium(applied, u, VectorXd::Zero(model.num_dofs()), EquilibriumOptions());
    const EquilibriumResult b = SolveEquilibrium(reread, u, VectorXd::Zero(model.num_dofs()), EquilibriumOptions());
    ASSERT_TRUE(a.is_success() && b.is_success()) << proto.name();
    EXPECT_LT((a.tip - b.tip).norm(), 1e-10) << proto.name();
  }
}

}  // namespace
}  // namespace cathplan
