// Every hand-written derivative of model/kinematics.h against central differences, at
// random configurations up to |phi| = 2.5 rad, on a model with gravity, point forces,
// rest angles, two actuators and a plane.
#include <random>

#include "model/kinematics.h"
#include "tests/fixtures.h"

namespace cathplan {
namespace {

using testing::CentralDifference;
using testing::RelativeError;

// Central differences with step h have truncation error ~h^2 |f'''| and round-off
// ~eps |f| / h; h = 1e-6 balances them near 1e-10 relative for these O(1) angles.
constexpr double kStep = 1e-6;
constexpr double kTolerance = 1e-6;  // the bound, relative to the largest entry

class DerivativesTest : public ::testing::TestWithParam<int> {
 protected:
  void SetUp() override {
    model_ = testing::Validated(testing::RichProto(6));
    std::mt19937 rng(1234 + GetParam());
    // Joint rotation vectors of random direction and norm up to 2.5 rad; config 0 is the
    // straight catheter and config 1 tiny angles (the series branch of so3.h).
    theta_ = VectorXd(model_.num_dofs());
    std::uniform_real_distribution<double> norm_dist(0.0, 2.5);
    for (int i = 0; i < model_.num_joints(); ++i) {
      Vec3 dir = testing::RandomVector(3, 1.0, rng);
      const double norm = GetParam() == 0 ? 0.0 : GetParam() == 1 ? 1e-3 * norm_dist(rng) : norm_dist(rng);
      theta_.segment<3>(3 * i) = dir.normalized() * norm;
    }
    u_ = testing::RandomVector(model_.num_currents(), 0.3, rng);
  }

  Model model_;
  VectorXd theta_, u_;
};

TEST_P(DerivativesTest, GradientMatchesEnergyDifferences) {
  Data data(model_);
  auto energy = [&](const VectorXd& th) {
    ForwardKinematics(model_, th, data);
    return VectorXd::Constant(1, Energy(model_, u_, data));
  };
  const MatrixXd fd = CentralDifference(energy, theta_, kStep).transpose();
  ForwardKinematics(model_, theta_, data);
  ComputeLoads(model_, u_, Vec3::Zero(), data);
  VectorXd g(model_.num_dofs());
  Gradient(model_, data, g);
  EXPECT_LT(RelativeError(g, fd), kTolerance);
}

TEST_P(DerivativesTest, HessianMatchesGradientDifferencesWithContactForce) {
  // The Lagrangian's Hessian: loads with the tip force lambda n.
  const Vec3 f_tip = 0.004 * model_.chart->normal;
  Data data(model_);
  auto gradient = [&](const VectorXd& th) {
    ForwardKinematics(model_, th, data);
    ComputeLoads(model_, u_, f_tip, data);
    VectorXd g(model_.num_dofs());
    Gradient(model_, data, g);
    return g;
  };
  const MatrixXd fd = CentralDifference(gradient, theta_, kStep);
  ForwardKinematics(model_, theta_, data);
  ComputeLoads(model_, u_, f_tip, data);
  MatrixXd H(model_.num_dofs(), model_.num_dofs());
  Hessian(model_, data, H);
  EXPECT_LT(RelativeError(H, fd), kTolerance);
  // Exactly symmetric by construction, and symmetric as a second derivative must be.
  EXPECT_LT(RelativeError(H, H.transpose()), 1e-12);
  // HessianDiagonalBlock (what the structured and sparse KKT systems use) against the
  // differences themselves, not against Hessian(), which is built from it; relative to
  // the largest entry of the whole Hessian, as above.
  const double scale = fd.cwiseAbs().maxCoeff();
  for (int j = 1; j <= model_.num_joints(); ++j) {
    const Mat3 fd_jj = fd.block<3, 3>(3 * (j - 1), 3 * (j - 1));
    EXPECT_LT((HessianDiagonalBlock(model_, data, j) - fd_jj).cwiseAbs().maxCoeff(), kTolerance * scale)
        << "joint " << j;
  }
}

TEST_P(DerivativesTest, ActuationMatrixMatchesCurrentDifferences) {
  Data data(model_);
  auto gradient_of_u = [&](const VectorXd& u) {
    ForwardKinematics(model_, theta_, data);
    ComputeLoads(model_, u, Vec3::Zero(), data);
    VectorXd g(model_.num_dofs());
    Gradient(model_, data, g);
    return g;
  };
  const MatrixXd fd = CentralDifference(gradient_of_u, u_, 1e-3);  // linear in u: exact
  ForwardKinematics(model_, theta_, data);
  MatrixXd B(model_.num_dofs(), model_.num_currents());
  ActuationMatrix(model_, data, B);
  EXPECT_LT(RelativeError(B, fd), 1e-9);
}

TEST_P(DerivativesTest, TipJacobianAndContactGradientMatchKinematicsDifferences) {
  Data data(model_);
  auto tip = [&](const VectorXd& th) {
    ForwardKinematics(model_, th, data);
    return VectorXd(data.tip);
  };
  auto contact = [&](const VectorXd& th) {
    ForwardKinematics(model_, th, data);
    return VectorXd::Constant(1, ContactFunction(model_, data));
  };
  const MatrixXd fd_tip = CentralDifference(tip, theta_, kStep);
  const MatrixXd fd_h = CentralDifference(contact, theta_, kStep).transpose();
  ForwardKinematics(model_, theta_, data);
  MatrixXd J(3, model_.num_dofs());
  TipJacobian(model_, data, J);
  VectorXd a(model_.num_dofs());
  ContactGradient(model_, data, a);
  EXPECT_LT(RelativeError(J, fd_tip), 1e-7);
  EXPECT_LT(RelativeError(a, fd_h), 1e-7);
  // grad h = -J^T n, as model.md states.
  EXPECT_LT(RelativeError(a, -J.transpose() * model_.chart->normal), 1e-13);
}

INSTANTIATE_TEST_SUITE_P(RandomConfigurations, DerivativesTest, ::testing::Range(0, 8));

TEST(KinematicsTest, StraightCatheterTipAndEnergyAreAbsolute) {
  // Straight rod along the base z axis: tip at p_0 + R_0 [0 0 L]; energy counts gravity
  // at absolute heights (no constant dropped).
  v1::Model proto = testing::UniformRodProto(4, 0.1);
  testing::SetVec(proto.mutable_base()->mutable_position(), {0.0, 0.0, 1.0});
  for (int j = 0; j <= 4; ++j) proto.mutable_links(j)->set_mass(0.001);
  testing::SetVec(proto.mutable_gravity(), {0, 0, -10.0});
  const Model model = testing::Validated(proto);
  Data data(model);
  ForwardKinematics(model, VectorXd::Zero(model.num_dofs()), data);
  EXPECT_NEAR((data.tip - Vec3(0, 0, 1.1)).norm(), 0.0, 1e-15);
  // Links' centres: z = 1 + midpoints; U = sum m g z.
  double expected = 0.0, z = 1.0;
  for (int j = 0; j <= 4; ++j) {
    expected += 0.001 * 10.0 * (z + 0.5 * model.link_length[j]);
    z += model.link_length[j];
  }
  EXPECT_NEAR(Energy(model, VectorXd(), data), expected, 1e-15);
}

TEST(KinematicsTest, JointRotationIsExpressedInTheParentLinkFrame) {
  // One joint rotated by pi/2 about its parent's x axis with a base rotated about z:
  // the tip direction is R_0 Rx(pi/2) e3.
  v1::Model proto = testing::UniformRodProto(1, 0.2);
  testing::SetVec(proto.mutable_base()->mutable_rotation(), {0, -1, 0, 1, 0, 0, 0, 0, 1});
  const Model model = testing::Validated(proto);
  Data data(model);
  VectorXd theta(3);
  theta << M_PI / 2, 0, 0;
  ForwardKinematics(model, theta, data);
  // Rz(90) Rx(90) e3 = Rz(90) (0,-1,0) = (1, 0, 0).
  const Vec3 expected = model.p_base + model.R_base.col(2) * 0.1 + Vec3(1, 0, 0) * 0.1;
  EXPECT_NEAR((data.tip - expected).norm(), 0.0, 1e-15);
}

}  // namespace
}  // namespace cathplan
