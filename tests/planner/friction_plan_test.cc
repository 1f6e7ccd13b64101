// Plans on friction (issue 11 item 4, planner/friction_update.h): the first-order model of
// a stick/slip step against re-solved sequence steps, plans that load the contact and slide
// the tip along the path and replay with the same stick/slip sequence, and mu = 0 exactly
// today's frictionless plan.
#include <cstdio>

#include <Eigen/Eigenvalues>
#include <gtest/gtest.h>

#include "kkt/sequence.h"
#include "planner/friction_update.h"
#include "planner/planner.h"
#include "planner/replay.h"
#include "tests/fixtures.h"
#include "tests/planner/setups/setups.h"

namespace cathplan {
namespace {

using testing::PaperCatheter;

// A planner set-up of our own (tests/planner/setups) with friction on its surface.
void LoadWithFriction(const setups::Setup& setup, const Friction& friction, Model* model) {
  std::string error;
  ASSERT_TRUE(setups::Load(setup, model, &error)) << setup.name << ": " << error;
  model->friction = friction;
}

// Every step of `plan` replayed on its model: the same tips (1e-6 m) and the same
// stick/slip sequence; returns the number of sliding steps of the tip.
int ExpectReplays(const Model& model, const PlanResult& plan) {
  const PlanResult replay = ReplayPlan(model, plan.steps, SequenceOptions());
  EXPECT_TRUE(replay.is_success()) << replay.message;
  EXPECT_EQ(replay.steps.size(), plan.steps.size());
  int slid = 0;
  for (size_t s = 0; s < std::min(replay.steps.size(), plan.steps.size()); ++s) {
    EXPECT_LE((replay.steps[s].tip - plan.steps[s].tip).norm(), 1e-6) << "step " << s;
    for (size_t k = 0; k < plan.steps[s].contacts.size(); ++k) {
      const ContactState &a = plan.steps[s].contacts[k], &b = replay.steps[s].contacts[k];
      EXPECT_EQ(a.in_contact, b.in_contact) << "step " << s;
      EXPECT_EQ(a.sticking, b.sticking) << "step " << s;
    }
    const ContactState& tip = plan.steps[s].contacts[0];
    if (s > 0 && tip.in_contact && plan.steps[s - 1].contacts[0].in_contact && !tip.sticking) {
      ++slid;
      // Coulomb: a sliding tip's friction is mu_k f_n.
      EXPECT_NEAR(tip.tangential.norm(), model.friction.mu_k * tip.force, 1e-6 * tip.force) << "step " << s;
    }
  }
  return slid;
}

// The paper's paths on the bundled catheter, planned on friction.
struct PaperCase {
  const char* path;
  double mu_s, mu_k;
  double step = 0.002;  // sigma (m)
  double gamma = 1.0;
};

class FrictionPlanPaperTest : public ::testing::TestWithParam<PaperCase> {};

TEST_P(FrictionPlanPaperTest, CompletesAlongThePathAndReplays) {
  Model model = PaperCatheter();
  model.friction = Friction{GetParam().mu_s, GetParam().mu_k};
  const auto via = Trajectory(GetParam().path, DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  PlanOptions options;
  options.step = GetParam().step;
  options.gamma = GetParam().gamma;
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, options);
  ASSERT_TRUE(plan.is_success()) << plan.message;
  EXPECT_LT(plan.rms_error, 5e-4);
  const int slid = ExpectReplays(model, plan);
  EXPECT_GT(slid, static_cast<int>(plan.steps.size()) / 2);
  std::printf("%s mu %.2g/%.2g: %zu steps, rms %.3f mm, max %.3f mm, %d slid\n", GetParam().path, GetParam().mu_s,
              GetParam().mu_k, plan.steps.size(), 1e3 * plan.rms_error, 1e3 * plan.max_error, slid);
}

INSTANTIATE_TEST_SUITE_P(Paper, FrictionPlanPaperTest,
                         ::testing::Values(PaperCase{"circle", 0.1, 0.08}, PaperCase{"rectangle", 0.1, 0.08},
                                           PaperCase{"rhomboid", 0.1, 0.08}, PaperCase{"circle", 0.2, 0.15},
                                           PaperCase{"circle", 0.3, 0.2}, PaperCase{"rectangle", 0.3, 0.2},
                                           PaperCase{"rhomboid", 0.3, 0.2}, PaperCase{"circle", 0.3, 0.2, 0.001, 4.0}));

// mu = 0: the friction model is off and the plan is today's frictionless plan, bit for bit.
TEST(FrictionPlan, FrictionlessIsTodaysPlan) {
  const Model plain = PaperCatheter();
  Model zero = plain;
  zero.friction = Friction{0.0, 0.0};
  const auto via = Trajectory("rectangle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  const PlanResult a = PlanPath(plain, VectorXd::Zero(6), via, {});
  const PlanResult b = PlanPath(zero, VectorXd::Zero(6), via, {});
  ASSERT_TRUE(a.is_success()) << a.message;
  ASSERT_EQ(a.steps.size(), b.steps.size());
  for (size_t s = 0; s < a.steps.size(); ++s) {
    EXPECT_EQ(a.steps[s].currents, b.steps[s].currents) << "step " << s;
    EXPECT_EQ(a.steps[s].tip, b.steps[s].tip) << "step " << s;
    for (const ContactState& c : b.steps[s].contacts) EXPECT_EQ(c.tangential.norm(), 0.0);
  }
  EXPECT_EQ(a.rms_error, b.rms_error);
}

// The first-order model against re-solved sequence steps, on set-ups of our own: a stuck
// step's tangential force is F0 + S du to second order (the error falls 4x when du halves),
// and a slip step asked for by the rows moves the tip where they predict.
class FrictionModelSetupTest : public ::testing::TestWithParam<int> {};

TEST_P(FrictionModelSetupTest, StuckAndSlipStepsFollowTheFirstOrderModel) {
  const setups::Setup& setup = setups::All()[GetParam()];
  Model model;
  ASSERT_NO_FATAL_FAILURE(LoadWithFriction(setup, Friction{0.3, 0.2}, &model));
  std::string error;
  const VectorXd u0 = setups::StartCurrents(setup);
  SequenceSolver sequence(model);
  const EquilibriumResult start = sequence.Start(u0);
  ASSERT_TRUE(start.is_success() && start.in_contact) << start.message;
  const EquilibriumResult eq = sequence.Step(u0);  // the tip with history, stuck
  ASSERT_TRUE(eq.is_success() && eq.contacts[0].sticking) << eq.message;
  const SequenceState state = sequence.state();

  FrictionUpdate friction;
  Jacobians J;
  ASSERT_TRUE(FrictionUpdate::Applies(model, eq));
  ASSERT_TRUE(friction.Prepare(model, u0, eq, &J, &error)) << error;
  // K fits the stuck and the dead-load systems together (S = -K Q_u exactly).
  EXPECT_LT(friction.fit_residual(), 1e-8);

  // A stuck step: a current change that loads the tip to a third of its cone.
  const double fn = eq.contacts[0].force;
  const Eigen::Vector2d F0 = friction.tangents().transpose() * eq.contacts[0].tangential;
  const MatrixXd& S = friction.stuck_force_du();
  const Eigen::Vector2d target(0.6, 0.8);
  VectorXd du = S.transpose() * (S * S.transpose()).ldlt().solve(model.friction.mu_s * fn / 3.0 * target);
  double previous_error = 0.0;
  for (int h = 0; h < 3; ++h, du *= 0.5) {
    sequence.set_state(state);
    const EquilibriumResult r = sequence.Step(u0 + du);
    ASSERT_TRUE(r.is_success()) << r.message;
    ASSERT_TRUE(r.contacts[0].sticking) << "step " << h;
    EXPECT_LE((r.contacts[0].position - eq.contacts[0].position).norm(), 1e-9);
    const Eigen::Vector2d F = friction.tangents().transpose() * r.contacts[0].tangential;
    const double err = (F - (F0 + S * du)).norm();
    if (h > 0) {
      EXPECT_LT(err, 0.4 * previous_error) << "halving " << h;  // second order
    }
    previous_error = err;
  }

  // A slip step along the chart's first axis, 1.5 times the break-away.
  const Eigen::Vector2d dir(1.0, 0.0);
  const double s = 1.5 * friction.Breakaway(dir);
  ASSERT_TRUE(std::isfinite(s) && s > 0.0);
  const FrictionRows rows = friction.Rows(dir * s, 0);
  ASSERT_TRUE(rows.slip && !rows.wedged);
  UpdateWorkspace ws;
  PrepareUpdate(J, 1.0, &ws);
  ASSERT_TRUE(SolveUpdate(rows.task, J, rows.rhs, u0, PlanOptions(), UpdateTerms{}, ws, &du, &error)) << error;
  sequence.set_state(state);
  const EquilibriumResult r = sequence.Step(u0 + du);
  ASSERT_TRUE(r.is_success()) << r.message;
  EXPECT_FALSE(r.contacts[0].sticking);
  const Eigen::Vector2d moved = r.surface_coords - eq.surface_coords;
  EXPECT_LT((moved - rows.motion).norm(), 0.25 * rows.motion.norm())
      << "moved " << moved.transpose() << ", predicted " << rows.motion.transpose();
  std::printf("%s: K eig %.3g N/m, break-away %.3g mm, slip moved %.3g mm (predicted %.3g)\n", setup.name,
              Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d>(friction.stiffness()).eigenvalues()[0],
              1e3 * friction.Breakaway(dir), 1e3 * moved.norm(), 1e3 * rows.motion.norm());
}

INSTANTIATE_TEST_SUITE_P(Setups, FrictionModelSetupTest, ::testing::Range(0, 5));

// The wedge index against an independent re-solve, on set-ups of our own: a frictionless
// equilibrium at the same currents with the stuck step's friction forces as point loads,
// plus the pinned reaction of a push along t (dF = -eps K t) at the tip, moves the tip by
// K^-1 dF = -eps t and raises the normal force by w |dF| / ((1 + margin) mu_s) (first order:
// the error falls when eps halves). Then a reshaping step (ReshapeRows, re-solved) keeps the
// tip where it is and lowers the index along the most wedged direction as it predicts.
class FrictionWedgeSetupTest : public ::testing::TestWithParam<int> {};

TEST_P(FrictionWedgeSetupTest, WedgeIndexIsTheNormalForceOfThePinsReaction) {
  const setups::Setup& setup = setups::All()[GetParam()];
  Model model;
  ASSERT_NO_FATAL_FAILURE(LoadWithFriction(setup, Friction{0.3, 0.2}, &model));
  std::string error;
  const VectorXd u0 = setups::StartCurrents(setup);
  SequenceSolver sequence(model);
  ASSERT_TRUE(sequence.Start(u0).in_contact);
  const EquilibriumResult eq = sequence.Step(u0);
  ASSERT_TRUE(eq.is_success() && eq.contacts[0].sticking) << eq.message;
  FrictionUpdate friction;
  Jacobians J;
  ASSERT_TRUE(friction.Prepare(model, u0, eq, &J, &error)) << error;

  // The dead-load model: friction off, every friction force of eq a point load.
  Model dead = model;
  dead.friction = Friction{0.0, 0.0};
  for (int k = 0; k < model.num_contacts(); ++k) {
    const ContactState& c = eq.contacts[k];
    if (!c.in_contact || model.contacts[k].link <= 0) continue;
    dead.forces.push_back(PointForce{model.contacts[k].link, model.contacts[k].distance, c.tangential});
  }
  const Tangent& T = friction.tangents();
  const Eigen::Matrix<double, 2, 2> B = model.chart->Tangents() * T;  // chart = B tangent
  auto solve = [&](const Eigen::Vector2d& dF, EquilibriumResult* r) {
    Model m = dead;
    m.forces.push_back(PointForce{model.contacts[0].link, model.contacts[0].distance, T * dF});
    SequenceSolver s(m);
    *r = s.Start(u0, eq.theta);
    return r->is_success() && r->in_contact;
  };
  EquilibriumResult base;
  ASSERT_TRUE(solve(Eigen::Vector2d::Zero(), &base));
  ASSERT_LE((base.tip - eq.tip).norm(), 1e-9);  // the dead-load model is eq's equilibrium

  const double fn = eq.contacts[0].force, mu = (1.0 + kConeMargin) * model.friction.mu_s;
  double w_max = -1e300;
  Eigen::Vector2d worst;
  for (int a = 0; a < 8; ++a) {
    const Eigen::Vector2d t(std::cos(a * M_PI / 4), std::sin(a * M_PI / 4));
    const Eigen::Vector2d dy = B * t;
    const double w = friction.WedgeIndex(dy);
    if (w > w_max) w_max = w, worst = dy;
    const Eigen::Vector2d Kt = friction.stiffness() * t;
    double previous = 0.0;
    for (int h = 0; h < 2; ++h) {
      const double eps = 0.05 * model.friction.mu_s * fn / Kt.norm() * std::pow(0.5, h);
      EquilibriumResult r;
      ASSERT_TRUE(solve(-eps * Kt, &r)) << "direction " << a;
      const Eigen::Vector2d moved = T.transpose() * (r.tip - eq.tip);
      const double w_measured = mu * (r.contacts[0].force - base.contacts[0].force) / (eps * Kt.norm());
      const double err = std::abs(w_measured - w) + (moved + eps * t).norm() / eps;
      EXPECT_LT(err, 0.05 * (1.0 + std::abs(w))) << "direction " << a << " halving " << h;
      if (h > 0) {
        EXPECT_LT(err, 0.7 * previous + 1e-6) << "direction " << a;  // first order
      }
      previous = err;
    }
  }

  // A reshaping step along the most wedged direction, from the contact loaded to a quarter of
  // its cone along it (the index is defined at eq, a reshape needs w above kWedgeTarget).
  if (w_max > kWedgeTarget + 0.05) {
    VectorXd grad;
    ASSERT_TRUE(friction.WedgeGradient(model, &sequence, u0, eq, worst, &grad, &error)) << error;
    // As the planner does: the attempts halve the step until the re-solve sticks.
    FrictionRows rows;
    VectorXd du;
    EquilibriumResult r;
    UpdateWorkspace ws;
    PrepareUpdate(J, 1.0, &ws);
    int attempt = 0;
    for (; attempt < 5; ++attempt) {
      rows = friction.ReshapeRows(worst, grad, 0.002, attempt);
      ASSERT_TRUE(SolveUpdate(rows.task, J, rows.reshape_rhs, u0, PlanOptions(),
                              UpdateTerms{rows.dlambda_min, rows.dlambda_max}, ws, &du, &error))
          << error;
      sequence.set_state(SequenceSolver::StateFromResult(eq));
      r = sequence.Step(u0 + du);
      if (r.is_success() && r.contacts[0].sticking) break;
    }
    ASSERT_LT(attempt, 5) << "no reshaping step sticks";
    EXPECT_LE((r.contacts[0].position - eq.contacts[0].position).norm(), 1e-9);
    // The index moves as grad du predicts, to second order (the error falls > 2x when the
    // step halves; the tip stays stuck at its point), and the full step lowers it.
    const double dw = rows.reshape_rhs[2];
    EXPECT_LT(dw, 0.0);
    double previous = 0.0, got = 0.0;
    for (int h = 0; h < 3; ++h) {
      const double scale = std::pow(0.5, h);
      sequence.set_state(SequenceSolver::StateFromResult(eq));
      const EquilibriumResult rh = sequence.Step(u0 + scale * du);
      ASSERT_TRUE(rh.is_success() && rh.contacts[0].sticking) << "halving " << h;
      EXPECT_LE((rh.contacts[0].position - eq.contacts[0].position).norm(), 1e-9);
      FrictionUpdate after;
      ASSERT_TRUE(after.Prepare(model, u0 + scale * du, rh, &J, &error)) << error;
      const double moved = after.WedgeIndex(worst) - friction.WedgeIndex(worst);
      const double err = std::abs(moved - scale * dw);
      if (h == 0) {
        got = moved;
        EXPECT_LT(moved, 0.3 * dw);  // lowered by at least 30% of what it asked
      } else {
        EXPECT_LT(err, 0.5 * previous) << "halving " << h;
      }
      previous = err;
    }
    std::printf("%s: w_max %.3f, reshaped by %.3f (asked %.3f, attempt %d)\n", setup.name, w_max, got, dw, attempt);
  } else {
    std::printf("%s: w_max %.3f, no reshape\n", setup.name, w_max);
  }
}

INSTANTIATE_TEST_SUITE_P(Setups, FrictionWedgeSetupTest, ::testing::Range(0, 5));

// Plans on our own set-ups with friction: complete along the path, replay with the same
// stick/slip sequence.
struct SetupCase {
  int setup;
  double mu_s, mu_k;
};

class FrictionPlanSetupTest : public ::testing::TestWithParam<SetupCase> {};

TEST_P(FrictionPlanSetupTest, CompletesAndReplays) {
  const setups::Setup& setup = setups::All()[GetParam().setup];
  Model model;
  ASSERT_NO_FATAL_FAILURE(LoadWithFriction(setup, Friction{GetParam().mu_s, GetParam().mu_k}, &model));
  PlanOptions options;
  options.step = setups::Step(setup.size);
  const auto via = Trajectory("circle", setup.center, 0.5 * setup.size, 2.0 * options.step);
  const PlanResult plan = PlanPath(model, setups::StartCurrents(setup), via, options);
  std::printf("%s mu %.2g/%.2g: %s %zu steps, rms %.3f mm, max %.3f mm\n", setup.name, GetParam().mu_s,
              GetParam().mu_k, plan.message.c_str(), plan.steps.size(), 1e3 * plan.rms_error, 1e3 * plan.max_error);
  ASSERT_TRUE(plan.is_success()) << plan.message;
  EXPECT_LT(plan.rms_error, 0.1 * setup.size);
  EXPECT_GT(ExpectReplays(model, plan), 0);
}

INSTANTIATE_TEST_SUITE_P(Setups, FrictionPlanSetupTest,
                         ::testing::Values(SetupCase{0, 0.1, 0.08}, SetupCase{1, 0.1, 0.08}, SetupCase{2, 0.1, 0.08},
                                           SetupCase{3, 0.1, 0.08}, SetupCase{4, 0.1, 0.08}, SetupCase{2, 0.3, 0.2},
                                           SetupCase{1, 0.3, 0.2}, SetupCase{3, 0.3, 0.2}, SetupCase{0, 0.3, 0.2}));

}  // namespace
}  // namespace cathplan
