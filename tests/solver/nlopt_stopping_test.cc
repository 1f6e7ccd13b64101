// NLopt's stopping options (solver/backends.h NloptStopping): its L-BFGS's fixed gradient
// test and the objective scale that moves it, the KKT test NLopt lacks, and bad values.
// Residuals are computed here from the model's gradients, and points compared with Newton.
#include "kkt/newton.h"
#include "solver/backends.h"
#include "tests/fixtures.h"

namespace cathplan {
namespace {

// The fixed test of NLopt's L-BFGS (Luksan's code): max_i |dF/dtheta_i| <= 1e-8.
constexpr double kLuksanTest = 1e-8;
// The harness's tolerance on the contract's residual (benchmarks/harness/harness.h).
constexpr double kTolerance = 1e-11;
// Points that meet kTolerance on these catheters (joint stiffness >= 1e-3 N m/rad) lie
// within 1e-8 rad of Newton's (which converges quadratically far below it).
constexpr double kSamePoint = 1e-8;

struct Gradients {
  VectorXd g, a;  // grad U, grad h (zero without a surface)
  double h = 0.0;
};

Gradients At(const Model& model, const VectorXd& u, const VectorXd& theta) {
  const int N = model.num_dofs();
  Data data(model);
  ForwardKinematics(model, theta, data);
  ComputeLoads(model, u, Vec3::Zero(), data);
  Gradients out{VectorXd(N), VectorXd::Zero(N)};
  Gradient(model, data, out.g);
  if (model.has_surface()) {
    ContactGradient(model, data, out.a);
    out.h = ContactFunction(model, data);
  }
  return out;
}

double Residual(const Gradients& d, double lambda) {
  return (d.g + lambda * d.a).norm() / std::max(1.0, d.g.norm());
}

Model FreeRod() {
  v1::Model m = testing::UniformRodProto(12);
  auto* f = m.add_forces();
  f->set_link(12);
  f->set_distance(m.links(12).length());
  testing::SetVec(f->mutable_force(), {2 * 2e-5 / (0.1 * 0.1), 0, 0});  // P L^2 / EI = 2
  return testing::Validated(m);
}

Model RichFree() {
  v1::Model m = testing::RichProto();
  m.clear_surface();
  return testing::Validated(m);
}

/// A rod pushed sideways onto the plane x = 5 mm by a tip force of 2 mN (in contact).
Model RodOnPlane() {
  v1::Model m = testing::UniformRodProto(8);
  auto* f = m.add_forces();
  f->set_link(8);
  f->set_distance(m.links(8).length());
  testing::SetVec(f->mutable_force(), {0.002, 0, 0});
  auto* plane = m.mutable_surface()->mutable_plane();
  testing::SetVec(plane->mutable_point(), {0.005, 0, 0});
  testing::SetVec(plane->mutable_normal(), {-1, 0, 0});
  testing::SetVec(plane->mutable_axis(), {0, 0, 1});
  return testing::Validated(m);
}

VectorXd NewtonPoint(const Model& model, const VectorXd& u) {
  NewtonWorkspace ws(model);
  EquilibriumOptions o;
  o.tolerance = 1e-14;
  const EquilibriumResult r = SolveWithNewton(model, u, VectorXd::Zero(model.num_dofs()), 0.0, o, ws);
  EXPECT_EQ(r.status, Status::kOk) << r.message;
  return r.theta;
}

double MeanBendingStiffness(const Model& model) {
  double k = 0.0;
  for (const Vec3& k_i : model.stiffness) k += 0.5 * (k_i[0] + k_i[1]);
  return k / model.num_joints();
}

TEST(NloptStoppingTest, LbfgsStopsAtItsFixedGradientTestUnlessTheObjectiveIsScaled) {
  for (const Model& model : {FreeRod(), RichFree()}) {
    SCOPED_TRACE(model.name);
    const VectorXd u = VectorXd::Constant(model.num_currents(), 0.05);
    const VectorXd start = VectorXd::Zero(model.num_dofs());
    // The defaults: stopped by the fixed test, above the tolerance.
    const EquilibriumResult plain = SolveWithNlopt(model, u, start, EquilibriumOptions());
    ASSERT_EQ(plain.status, Status::kOk) << plain.message;
    const Gradients d = At(model, u, plain.theta);
    EXPECT_LE(d.g.cwiseAbs().maxCoeff(), kLuksanTest);
    EXPECT_GT(Residual(d, 0.0), kTolerance);
    // Scaled by s, the same test stops it at max |dU/dtheta_i| <= 1e-8 / s.
    NloptStopping scaled;
    scaled.objective_scale = 1e4;
    const EquilibriumResult r = SolveWithNlopt(model, u, start, EquilibriumOptions(), scaled);
    ASSERT_EQ(r.status, Status::kOk) << r.message;
    const Gradients e = At(model, u, r.theta);
    EXPECT_LE(Residual(e, 0.0), kTolerance);
    EXPECT_NEAR(r.kkt_residual, Residual(e, 0.0), 1e-3 * Residual(e, 0.0));
    EXPECT_LT((r.theta - NewtonPoint(model, u)).cwiseAbs().maxCoeff(), kSamePoint);
  }
}

TEST(NloptStoppingTest, TheKktTestStopsAtTheFirstPointThatMeetsIt) {
  struct Case {
    Model model;
    VectorXd u;
    bool contact;
  };
  const Model paper = testing::PaperCatheter();
  const std::vector<double> press = {0.1, -0.3, 0.1, 0.1, -0.3, 0.1};
  std::vector<Case> cases = {
      {paper, Eigen::Map<const VectorXd>(press.data(), 6), true},
      {RodOnPlane(), VectorXd(), true},
      {FreeRod(), VectorXd(), false},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.model.name);
    int evaluations = 0;
    for (double target : {1e-9, 1e-11}) {
      NloptStopping s;
      s.kkt_stop = target;
      s.xtol_rel = 1e-15;
      s.ftol_rel = 0.0;
      s.objective_scale = c.model.has_surface() ? 1.0 / MeanBendingStiffness(c.model) : 1e-7 / target;
      const EquilibriumResult r =
          SolveWithNlopt(c.model, c.u, VectorXd::Zero(c.model.num_dofs()), EquilibriumOptions(), s);
      ASSERT_EQ(r.status, Status::kOk) << r.message;
      EXPECT_EQ(r.in_contact, c.contact);
      const Gradients d = At(c.model, c.u, r.theta);
      EXPECT_LE(d.h, kContactTolerance);
      EXPECT_LE(Residual(d, r.contact_force), target);
      // The looser target stops no later than the tighter one (the same iterates).
      EXPECT_GE(r.iterations, evaluations);
      evaluations = r.iterations;
      if (target == 1e-11) {
        EXPECT_LT((r.theta - NewtonPoint(c.model, c.u)).cwiseAbs().maxCoeff(), kSamePoint);
      }
    }
  }
}

TEST(NloptStoppingTest, BadStoppingOptionsAreAnInvalidRequestNamingThem) {
  const Model model = FreeRod();
  const VectorXd start = VectorXd::Zero(model.num_dofs());
  for (double scale : {0.0, -1.0, std::numeric_limits<double>::infinity(), std::nan("")}) {
    NloptStopping s;
    s.objective_scale = scale;
    const EquilibriumResult r = SolveWithNlopt(model, VectorXd(), start, EquilibriumOptions(), s);
    EXPECT_EQ(r.status, Status::kInvalidRequest);
    EXPECT_NE(r.message.find("objective_scale"), std::string::npos) << r.message;
  }
  NloptStopping s;
  s.kkt_stop = -1e-9;
  EXPECT_EQ(SolveWithNlopt(model, VectorXd(), start, EquilibriumOptions(), s).status, Status::kInvalidRequest);
}

}  // namespace
}  // namespace cathplan
