// The lifted formulation (solver/lifted_nlp.h): its gradient, constraint Jacobian and
// Lagrangian Hessian against central differences at points off the constraints, its lift
// against forward kinematics and the energy, and its backward-pass multipliers against the
// reduced gradient of eq. (8) through the lift.
#include "solver/lifted_nlp.h"

#include <set>
#include <utility>

#include "tests/fixtures.h"
#include "tests/contact_fixtures.h"

namespace cathplan {
namespace {

// Central differences with step h on quantities of order 1 leave O(h^2) ~ 1e-12 truncation
// and eps / h ~ 1e-10 round-off: the 1e-6 relative is far above both.
constexpr double kStep = 1e-6;
constexpr double kDerivativeTolerance = 1e-6;
// A lifted point satisfies its equalities to round-off of a chain of n products.
constexpr double kLiftTolerance = 1e-14;

MatrixXd Dense(int rows, int cols, const std::vector<int>& r, const std::vector<int>& c,
               const VectorXd& v, bool symmetric) {
  MatrixXd A = MatrixXd::Zero(rows, cols);
  for (size_t e = 0; e < r.size(); ++e) {
    A(r[e], c[e]) += v[e];
    if (symmetric && r[e] != c[e]) A(c[e], r[e]) += v[e];
  }
  return A;
}

class LiftedNlpTest : public ::testing::TestWithParam<int> {
 protected:
  void SetUp() override {
    c_ = testing::CatheterCases()[GetParam()];
    model_ = testing::Validated(c_.proto);
    u_ = Eigen::Map<const VectorXd>(c_.u.data(), c_.u.size());
  }
  testing::CatheterCase c_;
  Model model_;
  VectorXd u_;
};

TEST_P(LiftedNlpTest, StructureIsLowerTriangularWithoutRepeats) {
  LiftedNlp nlp(model_, u_);
  std::set<std::pair<int, int>> jac, hess;
  for (size_t e = 0; e < nlp.jacobian_rows().size(); ++e) {
    EXPECT_TRUE(jac.insert({nlp.jacobian_rows()[e], nlp.jacobian_cols()[e]}).second);
    EXPECT_LT(nlp.jacobian_rows()[e], nlp.num_constraints());
    EXPECT_LT(nlp.jacobian_cols()[e], nlp.num_variables());
  }
  for (size_t e = 0; e < nlp.hessian_rows().size(); ++e) {
    EXPECT_GE(nlp.hessian_rows()[e], nlp.hessian_cols()[e]);
    EXPECT_TRUE(hess.insert({nlp.hessian_rows()[e], nlp.hessian_cols()[e]}).second);
  }
  // O(n): a bounded number of entries per joint and contact.
  const int n = model_.num_joints(), m = model_.num_contacts();
  EXPECT_LE(static_cast<int>(jac.size()), 25 * n + 7 * m);
  EXPECT_LE(static_cast<int>(hess.size()), 26 * n + 28 * m);
}

TEST_P(LiftedNlpTest, DerivativesMatchCentralDifferencesOffTheConstraints) {
  LiftedNlp nlp(model_, u_);
  std::mt19937 rng(17 + GetParam());
  const int N = nlp.num_variables(), M = nlp.num_constraints();
  // Joint angles below and above 1 rad: the half-angle functions' series and closed forms.
  for (double scale : {0.1, 0.6, 1.8}) {
    // A point where no equality holds: a lifted configuration, every variable moved.
    const VectorXd theta = testing::RandomVector(model_.num_dofs(), scale, rng);
    const VectorXd x = nlp.Lift(theta) + testing::RandomVector(N, 0.05, rng);
    VectorXd y = testing::RandomVector(M, 1e-2, rng);
    const double obj_factor = 0.7;

    auto objective = [&](const VectorXd& z) {
      nlp.SetPoint(z);
      return VectorXd::Constant(1, nlp.Objective());
    };
    auto gradient = [&](const VectorXd& z) {
      nlp.SetPoint(z);
      VectorXd g(N);
      nlp.ObjectiveGradient(g);
      return g;
    };
    auto constraints = [&](const VectorXd& z) {
      nlp.SetPoint(z);
      VectorXd g(M);
      nlp.Constraints(g);
      return g;
    };
    auto jacobian = [&](const VectorXd& z) {
      nlp.SetPoint(z);
      VectorXd v(nlp.jacobian_rows().size());
      nlp.JacobianValues(v);
      return Dense(M, N, nlp.jacobian_rows(), nlp.jacobian_cols(), v, false);
    };
    // The gradient of the Lagrangian obj_factor U + y^T c, from the analytic first
    // derivatives (themselves checked above against values).
    auto lagrangian_gradient = [&](const VectorXd& z) {
      VectorXd g = obj_factor * gradient(z);
      g += jacobian(z).transpose() * y;
      return g;
    };

    const VectorXd grad = gradient(x);
    const MatrixXd grad_fd = testing::CentralDifference(objective, x, kStep).transpose();
    EXPECT_LT(testing::RelativeError(grad, grad_fd), kDerivativeTolerance) << "gradient";

    const MatrixXd J = jacobian(x);
    const MatrixXd J_fd = testing::CentralDifference(constraints, x, kStep);
    EXPECT_LT(testing::RelativeError(J, J_fd), kDerivativeTolerance) << "Jacobian";
    // Row by row, so that a small row (a contact) is not hidden by a large one.
    for (int r = 0; r < M; ++r) {
      EXPECT_LT(testing::RelativeError(J.row(r), J_fd.row(r), 1e-8), kDerivativeTolerance)
          << "Jacobian row " << r;
    }

    ASSERT_TRUE(nlp.SetPoint(x));
    VectorXd hv(nlp.hessian_rows().size());
    nlp.HessianValues(obj_factor, y, hv);
    const MatrixXd H = Dense(N, N, nlp.hessian_rows(), nlp.hessian_cols(), hv, true);
    const MatrixXd H_fd = testing::CentralDifference(lagrangian_gradient, x, kStep);
    EXPECT_LT(testing::RelativeError(H, H_fd), kDerivativeTolerance) << "Hessian";
    // The contact part alone (only the contact multipliers), which the springs would hide.
    if (model_.num_contacts() > 0) {
      y.head(nlp.num_equalities()).setZero();
      nlp.SetPoint(x);
      nlp.HessianValues(0.0, y, hv);
      const MatrixXd Hc = Dense(N, N, nlp.hessian_rows(), nlp.hessian_cols(), hv, true);
      auto contact_gradient = [&](const VectorXd& z) {
        VectorXd g = jacobian(z).transpose() * y;
        return g;
      };
      const MatrixXd Hc_fd = testing::CentralDifference(contact_gradient, x, kStep);
      EXPECT_LT(testing::RelativeError(Hc, Hc_fd, 1e-8), kDerivativeTolerance) << "contact Hessian";
    }
  }
}

TEST_P(LiftedNlpTest, LiftIsForwardKinematicsAndTheObjectiveIsTheEnergy) {
  LiftedNlp nlp(model_, u_);
  std::mt19937 rng(5 + GetParam());
  Data data(model_);
  for (double scale : {0.1, 1.2, 2.5}) {
    const VectorXd theta = testing::RandomVector(model_.num_dofs(), scale, rng);
    const VectorXd x = nlp.Lift(theta);
    EXPECT_LT((nlp.Theta(x) - theta).cwiseAbs().maxCoeff(), kLiftTolerance * model_.num_joints());
    ASSERT_TRUE(nlp.SetPoint(x));
    VectorXd g(nlp.num_constraints());
    nlp.Constraints(g);
    EXPECT_LT(g.head(nlp.num_equalities()).cwiseAbs().maxCoeff(), kLiftTolerance);
    ForwardKinematics(model_, theta, data);
    for (int i = 1; i <= model_.num_joints(); ++i) {
      const Eigen::Vector4d q = x.segment<4>(nlp.QuatIndex(i));
      const Eigen::Quaterniond quat(q[0], q[1], q[2], q[3]);
      EXPECT_LT((quat.toRotationMatrix() - data.R[i]).cwiseAbs().maxCoeff(), kLiftTolerance);
      if (nlp.has_positions()) {
        EXPECT_LT((x.segment<3>(nlp.PosIndex(i)) - data.p[i]).norm(), kLiftTolerance);
      }
    }
    const double U = Energy(model_, u_, data);
    EXPECT_NEAR(nlp.Objective(), U, 1e-13 * std::max(1.0, std::abs(U)));
    for (int k = 0; k < model_.num_contacts(); ++k) {
      EXPECT_NEAR(g[nlp.ContactRow(k)], ContactFunction(model_, data, k), kLiftTolerance);
    }
  }
}

TEST_P(LiftedNlpTest, BackwardPassMultipliersLeaveTheReducedGradientOfEq8) {
  LiftedNlp nlp(model_, u_);
  std::mt19937 rng(9 + GetParam());
  Data data(model_);
  const int N = nlp.num_variables(), n = model_.num_joints();
  for (int trial = 0; trial < 3; ++trial) {
    const VectorXd theta = testing::RandomVector(model_.num_dofs(), 1.0, rng);
    VectorXd lambda = testing::RandomVector(model_.num_contacts(), 1e-2, rng).cwiseAbs();
    const VectorXd x = nlp.Lift(theta);
    ASSERT_TRUE(nlp.SetPoint(x));
    const VectorXd y = nlp.EqualityMultipliers(lambda);
    EXPECT_EQ(y.tail(model_.num_contacts()), lambda);
    VectorXd grad(N), jv(nlp.jacobian_rows().size());
    nlp.ObjectiveGradient(grad);
    nlp.JacobianValues(jv);
    const VectorXd grad_L =
        grad + Dense(nlp.num_constraints(), N, nlp.jacobian_rows(), nlp.jacobian_cols(), jv, false)
                       .transpose() *
                   y;
    // Stationary in every p_i and in every q_i's radial direction.
    const double scale = grad_L.cwiseAbs().maxCoeff();
    for (int i = 1; i <= n; ++i) {
      const Eigen::Vector4d q = x.segment<4>(nlp.QuatIndex(i));
      EXPECT_LT(std::abs(q.dot(grad_L.segment<4>(nlp.QuatIndex(i)))), 1e-13 * scale) << "link " << i;
      if (nlp.has_positions()) {
        EXPECT_LT(grad_L.segment<3>(nlp.PosIndex(i)).cwiseAbs().maxCoeff(), 1e-13 * scale);
      }
    }
    // What is left is the reduced gradient of U + sum_k lambda_k h_k: through the lift,
    // dx/dtheta^T grad_L (dx/dtheta by central differences of Lift).
    const MatrixXd dx_dtheta =
        testing::CentralDifference([&](const VectorXd& t) { return nlp.Lift(t); }, theta, kStep);
    ForwardKinematics(model_, theta, data);
    ComputeLagrangianLoads(model_, u_, model_.num_contacts() > 0 ? lambda : VectorXd(), data);
    VectorXd reduced(model_.num_dofs());
    Gradient(model_, data, reduced);
    EXPECT_LT(testing::RelativeError(dx_dtheta.transpose() * grad_L, reduced), kDerivativeTolerance);
  }
}

INSTANTIATE_TEST_SUITE_P(Catheters, LiftedNlpTest,
                         ::testing::Range(0, static_cast<int>(testing::CatheterCases().size())),
                         [](const ::testing::TestParamInfo<int>& param) {
                           return testing::CatheterCases()[param.param].name;
                         });

}  // namespace
}  // namespace cathplan
