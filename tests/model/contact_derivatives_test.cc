// Derivatives of the contact terms (contact.md) against central differences, on every
// shape, inside and out, with contacts along the body: grad h_k, dq_k/dtheta, and the
// gradient and Hessian of the Lagrangian U + sum_k lambda_k h_k (the curvature term).
#include <random>

#include <gtest/gtest.h>

#include "model/so3.h"
#include "tests/contact_fixtures.h"

namespace cathplan {
namespace {

using testing::CentralDifference;
using testing::RelativeError;

struct ShapedModel {
  std::string name;
  std::function<void(v1::Model*)> surface;
};

std::vector<ShapedModel> Surfaces() {
  return {
      {"plane", [](v1::Model* m) { testing::SetPlane(m, Vec3(0, 0, 0.2), Vec3(0, 0.2, -0.98).normalized(), Vec3(1, 0, 0)); }},
      {"sphere_outside", [](v1::Model* m) { testing::SetSphere(m, Vec3(0.05, 0.0, 0.09), 0.03, false); }},
      {"sphere_inside", [](v1::Model* m) { testing::SetSphere(m, Vec3(0.0, -0.01, 0.05), 0.2, true); }},
      {"ellipsoid_outside", [](v1::Model* m) {
         testing::SetEllipsoid(m, Vec3(0.06, 0.02, 0.08), so3::Exp(Vec3(0.2, 0.4, -0.3)), Vec3(0.04, 0.03, 0.02), false); }},
      {"ellipsoid_inside", [](v1::Model* m) {
         testing::SetEllipsoid(m, Vec3(0.0, 0.0, 0.05), so3::Exp(Vec3(0.2, 0.4, -0.3)), Vec3(0.2, 0.15, 0.25), true); }},
      {"cylinder_outside", [](v1::Model* m) { testing::SetCylinder(m, Vec3(0.05, 0, 0), Vec3(0, 0.6, 0.8), 0.02, false); }},
      {"cylinder_inside", [](v1::Model* m) { testing::SetCylinder(m, Vec3(0.0, 0.0, 0.0), Vec3(0, 0.28, 0.96), 0.15, true); }},
  };
}

void PrintTo(const ShapedModel& c, std::ostream* os) { *os << c.name; }

class ContactDerivatives : public ::testing::TestWithParam<ShapedModel> {
 protected:
  void SetUp() override {
    v1::Model proto = testing::RichProto(6);
    proto.clear_surface();
    GetParam().surface(&proto);
    proto.mutable_surface()->set_contacts("body");
    proto.mutable_surface()->set_link_samples(1);
    model_ = testing::Validated(proto);
  }
  Model model_;
};

TEST_P(ContactDerivatives, ContactPointsAndTheirGradients) {
  const int N = model_.num_dofs();
  ASSERT_EQ(model_.num_contacts(), 1 + (6 - 1) + 6);  // tip, joints 2..6, one per link 1..6
  std::mt19937 rng(3);
  Data data(model_);
  for (int trial = 0; trial < 4; ++trial) {
    const VectorXd theta = testing::RandomVector(N, 0.6, rng);
    ForwardKinematics(model_, theta, data);
    for (int k = 0; k < model_.num_contacts(); ++k) {
      MatrixXd J(3, N);
      ContactPointJacobian(model_, data, k, J);
      VectorXd a(N);
      ContactGradient(model_, data, k, a);
      Data d2(model_);
      auto q = [&](const VectorXd& t) {
        ForwardKinematics(model_, t, d2);
        return VectorXd(d2.contact_point[k]);
      };
      auto h = [&](const VectorXd& t) {
        ForwardKinematics(model_, t, d2);
        return VectorXd::Constant(1, ContactFunction(model_, d2, k));
      };
      EXPECT_LT(RelativeError(J, CentralDifference(q, theta, 1e-6), 1e-9), 1e-7)
          << model_.contacts[k].name;
      EXPECT_LT(RelativeError(a.transpose(), CentralDifference(h, theta, 1e-6), 1e-9), 1e-6)
          << model_.contacts[k].name;
    }
  }
}

TEST_P(ContactDerivatives, LagrangianGradientAndHessianWithTheCurvatureTerm) {
  const int N = model_.num_dofs();
  std::mt19937 rng(5);
  const VectorXd u = testing::RandomVector(model_.num_currents(), 0.2, rng);
  for (int trial = 0; trial < 3; ++trial) {
    const VectorXd theta = testing::RandomVector(N, 0.6, rng);
    VectorXd lambda = testing::RandomVector(model_.num_contacts(), 0.01, rng).cwiseAbs();
    lambda[2] = 0.0;  // a contact without force adds nothing
    Data data(model_);
    ForwardKinematics(model_, theta, data);
    ComputeLagrangianLoads(model_, u, lambda, data);
    VectorXd g(N);
    Gradient(model_, data, g);
    MatrixXd H(N, N);
    Hessian(model_, data, H);
    EXPECT_EQ(HasContactCurvature(model_, data), std::string(model_.surface->kind()) != "plane");

    Data d2(model_);
    auto lagrangian = [&](const VectorXd& t) {
      ForwardKinematics(model_, t, d2);
      double L = Energy(model_, u, d2);
      for (int k = 0; k < model_.num_contacts(); ++k) L += lambda[k] * ContactFunction(model_, d2, k);
      return VectorXd::Constant(1, L);
    };
    auto gradient = [&](const VectorXd& t) {
      ForwardKinematics(model_, t, d2);
      ComputeLagrangianLoads(model_, u, lambda, d2);
      VectorXd out(N);
      Gradient(model_, d2, out);
      return out;
    };
    EXPECT_LT(RelativeError(g.transpose(), CentralDifference(lagrangian, theta, 1e-6), 1e-12), 1e-6);
    const MatrixXd H_fd = CentralDifference(gradient, theta, 1e-6);
    EXPECT_LT(RelativeError(H, H_fd), 1e-6) << "trial " << trial;
    // The curvature term is what the Hessian of the loads alone misses.
    MatrixXd H_loads(N, N);
    Data d3(model_);
    ForwardKinematics(model_, theta, d3);
    ComputeLagrangianLoads(model_, u, lambda, d3);
    d3.contact_lambda.setZero();  // the same loads, without their curvature term
    Hessian(model_, d3, H_loads);
    const double curvature = (H - H_loads).norm();
    if (model_.surface->is_flat()) {
      EXPECT_EQ(curvature, 0.0);
    } else {
      EXPECT_GT(curvature, 1e-4 * H.norm());
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Shapes, ContactDerivatives, ::testing::ValuesIn(Surfaces()),
                         [](const auto& p) { return p.param.name; });

TEST(ContactPoints, BodyContactsNameEveryJointAndSample) {
  v1::Model proto = testing::RodInTube(9.81, 2);
  const Model m = testing::Validated(proto);
  const int n = m.num_joints();
  ASSERT_EQ(m.num_contacts(), 1 + (n - 1) + 2 * n);
  EXPECT_EQ(m.contacts[0].name, "tip");
  EXPECT_EQ(m.contacts[0].link, n);
  EXPECT_EQ(m.contacts[1].name, "joint 2");
  EXPECT_EQ(m.contacts[n].name, "link 1 @ 0.3333");
  // Every point lies on its link.
  Data data(m);
  ForwardKinematics(m, VectorXd::Zero(m.num_dofs()), data);
  for (int k = 0; k < m.num_contacts(); ++k) {
    EXPECT_GE(data.contact_point[k].z(), 0.0);
    EXPECT_LE(data.contact_point[k].z(), 0.1 + 1e-15);
  }
}

}  // namespace
}  // namespace cathplan
