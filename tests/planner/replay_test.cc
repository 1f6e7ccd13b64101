// Replays (planner/replay.h): a frictionless plan's currents reproduce its tips; with
// friction each step obeys Coulomb's law; an earlier answer's state continues a sequence.
#include "planner/replay.h"

#include <gtest/gtest.h>

#include "planner/plan_output.h"
#include "solver/proto_conversions.h"
#include "tests/contact_fixtures.h"
#include "tests/friction_fixtures.h"

namespace cathplan::testing {
namespace {

class ReplayPaperTest : public ::testing::TestWithParam<std::string> {};

// The plan's own currents on its own (frictionless) model: the same tips, to 1e-6 m, and
// through the Plan message (what `cathplan replay` reads).
TEST_P(ReplayPaperTest, FrictionlessReplayReproducesThePlannedTips) {
  const Model model = PaperCatheter();
  const auto via = Trajectory(GetParam(), DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, {});
  ASSERT_TRUE(plan.is_success()) << plan.message;
  v1::Plan message;
  ToProto(plan, &message);
  std::vector<PlanStep> steps;
  std::string why;
  ASSERT_TRUE(PlanStepsFromProto(model, message, &steps, &why)) << why;
  const PlanResult replay = ReplayPlan(model, steps, SequenceOptions());
  ASSERT_TRUE(replay.is_success()) << replay.message;
  ASSERT_EQ(replay.steps.size(), plan.steps.size());
  EXPECT_LE(replay.max_error, 1e-6);
  for (size_t s = 0; s < plan.steps.size(); ++s) {
    EXPECT_LE((replay.steps[s].tip - plan.steps[s].tip).norm(), 1e-6) << "step " << s;
    EXPECT_EQ(replay.steps[s].in_contact, plan.steps[s].in_contact) << "step " << s;
  }
}

// With friction the replay drifts from the plan (the paper's open-loop error), and every
// step obeys Coulomb's law: a stuck tip stays where it touched, a sliding one carries
// mu_k f_n against its motion.
TEST(ReplayPaperFriction, WithFrictionEveryStepObeysCoulomb) {
  const Model frictionless = PaperCatheter();
  const auto via = Trajectory("rectangle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  const PlanResult plan = PlanPath(frictionless, VectorXd::Zero(6), via, {});
  ASSERT_TRUE(plan.is_success());
  Model model = frictionless;
  model.friction = Friction{0.3, 0.2};
  const PlanResult replay = ReplayPlan(model, plan.steps, SequenceOptions());
  ASSERT_TRUE(replay.is_success()) << replay.message;
  int stuck = 0, slid = 0;
  for (size_t s = 1; s < replay.steps.size(); ++s) {
    const ContactState& before = replay.steps[s - 1].contacts[0];
    const ContactState& tip = replay.steps[s].contacts[0];
    if (!before.in_contact || !tip.in_contact) continue;
    const double ft = tip.tangential.norm();
    if (tip.sticking) {
      ++stuck;
      EXPECT_LE((tip.position - before.position).norm(), 1e-11) << "step " << s;
      EXPECT_LE(ft, 0.3 * tip.force * (1 + 1e-9));
    } else {
      ++slid;
      EXPECT_NEAR(ft, 0.2 * tip.force, 1e-6 * ft) << "step " << s;
      EXPECT_LT(tip.tangential.dot(tip.position - before.position), 0.0);
    }
  }
  EXPECT_GT(stuck, 0);
  EXPECT_GT(slid, 0);
  EXPECT_GT(replay.max_error, 1e-4);  // friction moves the tips off the plan
}

// A plan made on a frictional surface (its simulate runs through the sequence solver)
// replays to the same tips (1e-6 m) with the same stick/slip sequence. (The planner plans
// on friction: tests/planner/friction_plan_test.cc, README § Friction, plans on friction.)
TEST_P(ReplayPaperTest, PlanOnFrictionReplaysWithTheSameStickSlip) {
  Model model = PaperCatheter();
  model.friction = Friction{0.05, 0.05};
  const auto via = Trajectory(GetParam(), DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, {});
  ASSERT_TRUE(plan.is_success()) << plan.message;
  EXPECT_LT(plan.rms_error, 5e-4);
  const PlanResult replay = ReplayPlan(model, plan.steps, SequenceOptions());
  ASSERT_TRUE(replay.is_success()) << replay.message;
  ASSERT_EQ(replay.steps.size(), plan.steps.size());
  int sliding = 0;
  for (size_t s = 0; s < plan.steps.size(); ++s) {
    EXPECT_LE((replay.steps[s].tip - plan.steps[s].tip).norm(), 1e-6) << "step " << s;
    ASSERT_EQ(replay.steps[s].contacts.size(), plan.steps[s].contacts.size());
    for (size_t k = 0; k < plan.steps[s].contacts.size(); ++k) {
      const ContactState &a = plan.steps[s].contacts[k], &b = replay.steps[s].contacts[k];
      EXPECT_EQ(a.in_contact, b.in_contact) << "step " << s;
      EXPECT_EQ(a.sticking, b.sticking) << "step " << s;
      sliding += s > 0 && a.in_contact && !a.sticking && plan.steps[s - 1].contacts[k].in_contact;
    }
  }
  EXPECT_GT(sliding, 0);
}

INSTANTIATE_TEST_SUITE_P(Paper, ReplayPaperTest, ::testing::Values("circle", "rectangle", "rhomboid"));

// Long slips (the circle's and the rhomboid's plans at sigma = 4 mm, mu = 0.3 / 0.2): the
// replay completes, every slip step is a minimum of its incremental potential (the second
// differences of Phi on the contacts' manifold, independent of the solver), and some of
// them are minima only through the friction force turning with the motion: as dead loads
// they are saddles (the stability test of the dead-load problem refused them).
TEST(ReplayPaperFriction, LongSlipsAreMinimaOfTheIncrementalPotential) {
  const Model frictionless = PaperCatheter();
  PlanOptions options;
  options.step = 0.004;
  int turned = 0;
  for (const char* path : {"circle", "rhomboid"}) {
    const auto via = Trajectory(path, DefaultTrajectoryCenter(), kDefaultTrajectorySize, 2 * options.step);
    const PlanResult plan = PlanPath(frictionless, VectorXd::Zero(6), via, options);
    ASSERT_TRUE(plan.is_success()) << plan.message;
    Model model = frictionless;
    model.friction = Friction{0.3, 0.2};
    const PlanResult replay = ReplayPlan(model, plan.steps, SequenceOptions());
    ASSERT_TRUE(replay.is_success()) << path << ": " << replay.message;
    ASSERT_EQ(replay.steps.size(), plan.steps.size());
    int slips = 0;
    for (size_t s = 1; s < replay.steps.size(); ++s) {
      const PlanStep& before = replay.steps[s - 1];
      const PlanStep& step = replay.steps[s];
      SlipPotential phi{model, step.currents, {}, {}, {}, {}, {}};
      bool stuck = false;
      for (int k = 0; k < model.num_contacts(); ++k) {
        const ContactState& c = step.contacts[k];
        if (c.in_contact && c.force > 0.0) phi.active.push_back(k);
        if (!c.in_contact || !before.contacts[k].in_contact) continue;
        stuck = stuck || c.sticking;
        if (c.sticking) continue;
        phi.sliding.push_back(k);
        phi.x_prev.push_back(before.contacts[k].position);
        phi.f_n.push_back(c.force);
        phi.f_t.push_back(c.tangential);
      }
      if (stuck || phi.sliding.empty()) continue;
      ++slips;
      const double k_min = model.stiffness[1].minCoeff();
      EXPECT_GT(SmallestCurvature(phi, step.theta, 1e-4), 1e-3 * k_min) << path << " step " << s;
      phi.dead_load = true;
      turned += SmallestCurvature(phi, step.theta, 1e-4) < 0.0;
    }
    EXPECT_GT(slips, 3) << path;
  }
  EXPECT_GT(turned, 0);
}

// On catheters and surfaces of our own (a rod beside a sphere; a rod in a tube with every
// joint a contact): a frictionless replay of a current ramp equals today's chain of warm
// Newton solves exactly, and the Ipopt backend agrees.
TEST(ReplayOwnModels, FrictionlessReplayEqualsTodaysSolves) {
  for (const v1::Model& proto : {RodBesideSphere(), RodInTube()}) {
    const Model model = Validated(proto);
    std::vector<PlanStep> steps;
    for (int s = 0; s <= 8; ++s) {
      PlanStep p;
      p.currents = VectorXd::Zero(model.num_currents());
      // The x coils press the tip on the surface (contact_kkt_test.cc), the y coils move it.
      p.currents[0] = -0.005 * s;
      p.currents[3] = -0.0075 * s;
      p.currents[1] = 0.002 * s;
      p.currents[4] = -0.001 * s;
      p.tip = Vec3::Constant(std::numeric_limits<double>::quiet_NaN());
      steps.push_back(p);
    }
    const PlanResult replay = ReplayPlan(model, steps, SequenceOptions());
    ASSERT_TRUE(replay.is_success()) << proto.name() << ": " << replay.message;
    NewtonWorkspace ws(model);
    EquilibriumResult r = SolveWithNewton(model, steps[0].currents, VectorXd::Zero(model.num_dofs()),
                                          VectorXd::Zero(model.num_contacts()), EquilibriumOptions(), ws);
    int touching = 0;
    for (size_t s = 0; s < steps.size(); ++s) {
      if (s > 0) r = SolveWithNewton(model, steps[s].currents, r.theta, r.lambda(), EquilibriumOptions(), ws);
      ASSERT_TRUE(r.is_success());
      EXPECT_EQ(replay.steps[s].theta, r.theta) << proto.name() << " step " << s;
      touching += r.in_contact || r.active_contacts().size() > 0;
    }
    EXPECT_GT(touching, 2) << proto.name();
    SequenceOptions ipopt;
    ipopt.backend = SequenceBackend::kIpopt;
    const PlanResult by_ipopt = ReplayPlan(model, steps, ipopt);
    ASSERT_TRUE(by_ipopt.is_success()) << by_ipopt.message;
    for (size_t s = 0; s < steps.size(); ++s) {
      EXPECT_LE((by_ipopt.steps[s].tip - replay.steps[s].tip).norm(), 1e-7) << proto.name() << " step " << s;
    }
  }
}

// An earlier answer, read back from its message, continues the sequence exactly as the
// solver's own state; bad messages name the field.
TEST(ReplayPrevious, AnAnswerReadBackContinuesTheSequence) {
  Model model = PaperCatheter();
  const auto via = Trajectory("rectangle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, {});
  ASSERT_TRUE(plan.is_success());
  model.friction = Friction{0.3, 0.2};
  SequenceSolver seq(model);
  EquilibriumResult last;
  for (int s = 0; s <= 12; ++s) {
    last = s == 0 ? seq.Start(plan.steps[s].currents) : seq.Step(plan.steps[s].currents);
    ASSERT_TRUE(last.is_success()) << last.message;
  }
  VectorXd u = plan.steps[13].currents;
  ASSERT_TRUE(last.in_contact);
  v1::Equilibrium message;
  ToProto(model, last, &message);
  EquilibriumResult previous;
  std::string why;
  ASSERT_TRUE(ResultFromProto(model, message, &previous, &why)) << why;
  const EquilibriumResult a = seq.Step(u);
  const EquilibriumResult b = EquilibriumAfter(model, u, previous, SequenceOptions());
  ASSERT_TRUE(a.is_success() && b.is_success());
  EXPECT_TRUE(b.frictional);
  EXPECT_LE((a.theta - b.theta).norm(), 1e-12);

  v1::Equilibrium bad = message;
  bad.mutable_contacts(0)->set_point("nowhere");
  EXPECT_FALSE(ResultFromProto(model, bad, &previous, &why));
  EXPECT_NE(why.find("previous.contacts[0].point"), std::string::npos) << why;
  bad = message;
  bad.add_theta(0.0);
  EXPECT_FALSE(ResultFromProto(model, bad, &previous, &why));
  EXPECT_NE(why.find("previous.theta"), std::string::npos) << why;
}

TEST(ReplayPlanMessage, BadPlansNameTheStep) {
  const Model model = PaperCatheter();
  v1::Plan plan;
  std::vector<PlanStep> steps;
  std::string why;
  EXPECT_FALSE(PlanStepsFromProto(model, plan, &steps, &why));
  plan.add_steps()->add_currents(1.0);
  EXPECT_FALSE(PlanStepsFromProto(model, plan, &steps, &why));
  EXPECT_NE(why.find("plan.steps[0].currents"), std::string::npos) << why;
}

}  // namespace
}  // namespace cathplan::testing
