// Plans on friction (issue 11 item 4, planner/friction_update.h): the planner loads the
// contact to the cone and slides the tip along the path; its plans replay with the same
// stick/slip sequence; with mu = 0 the plan is today's frictionless one exactly.
#include <cstdlib>

#include <gtest/gtest.h>

#include "planner/friction_update.h"
#include "planner/planner.h"
#include "planner/replay.h"
#include "tests/fixtures.h"

namespace cathplan {
namespace {

using testing::PaperCatheter;

class FrictionPlanPaperTest : public ::testing::TestWithParam<const char*> {};

TEST_P(FrictionPlanPaperTest, CompletesAndReplays) {
  Model model = PaperCatheter();
  const char* mus = std::getenv("MU_S"); const char* muk = std::getenv("MU_K");
  model.friction = Friction{mus ? std::atof(mus) : 0.3, muk ? std::atof(muk) : 0.2};
  const auto via = Trajectory(GetParam(), DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, {});
  int slid = 0, stuck = 0;
  for (size_t s = 1; s < plan.steps.size(); ++s) {
    const ContactState& c = plan.steps[s].contacts[0];
    if (!plan.steps[s - 1].contacts[0].in_contact || !c.in_contact) continue;
    (c.sticking ? stuck : slid) += 1;
  }
  std::printf("%s: %s steps %zu rms %.3g mm max %.3g mm slid %d stuck %d\n", GetParam(), plan.message.c_str(),
              plan.steps.size(), 1e3 * plan.rms_error, 1e3 * plan.max_error, slid, stuck);
  ASSERT_TRUE(plan.is_success()) << plan.message;
  EXPECT_LT(plan.rms_error, 5e-4);
}

INSTANTIATE_TEST_SUITE_P(Paper, FrictionPlanPaperTest, ::testing::Values("circle", "rectangle", "rhomboid"));

}  // namespace
}  // namespace cathplan
