// Replay and Equilibrium.previous over gRPC: the library's answers (planner/replay.h);
// bad requests named.
#include <gtest/gtest.h>

#include "planner/plan_output.h"
#include "planner/replay.h"
#include "solver/proto_conversions.h"
#include "tests/server/server_fixture.h"

namespace cathplan::testing {
namespace {

v1::Plan RectanglePlan(const Model& model) {
  const auto via = Trajectory("rectangle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, {});
  EXPECT_TRUE(plan.is_success()) << plan.message;
  v1::Plan out;
  ToProto(plan, &out);
  return out;
}

TEST(ServerReplay, ReplayEqualsTheLibraryWithAndWithoutFriction) {
  TestServer t;
  v1::Model proto = PaperCatheterProto();
  Model model;
  std::string error;
  ASSERT_TRUE(ModelFromProto(proto, &model, &error)) << error;
  const v1::Plan plan = RectanglePlan(model);
  for (const double mu : {0.0, 0.3}) {
    proto.mutable_surface()->mutable_friction()->set_static_(mu);
    proto.mutable_surface()->mutable_friction()->set_kinetic(2.0 * mu / 3.0);
    ASSERT_TRUE(ModelFromProto(proto, &model, &error)) << error;
    v1::Plan answer;
    const grpc::Status s = t.client->Replay(client::ModelRef::Inline(proto), plan, &answer);
    ASSERT_TRUE(s.ok()) << s.error_message();
    std::vector<PlanStep> steps;
    ASSERT_TRUE(PlanStepsFromProto(model, plan, &steps, &error)) << error;
    const PlanResult expected = ReplayPlan(model, steps, SequenceOptions());
    ASSERT_EQ(answer.steps_size(), static_cast<int>(expected.steps.size()));
    EXPECT_EQ(answer.status(), ToProto(expected.status));
    EXPECT_NEAR(answer.max_error(), expected.max_error, 1e-12);
    if (mu == 0.0) {
      EXPECT_LE(answer.max_error(), 1e-6);
    }
    for (int k = 0; k < answer.steps_size(); ++k) {
      for (int i = 0; i < 3; ++i) EXPECT_NEAR(answer.steps(k).tip(i), expected.steps[k].tip[i], 1e-12);
      EXPECT_EQ(answer.steps(k).contacts_size() > 0, expected.steps[k].contacts[0].in_contact);
    }
  }
}

TEST(ServerReplay, PreviousMakesFrictionActAndBadRequestsAreNamed) {
  TestServer t;
  v1::Model proto = PaperCatheterProto();
  proto.mutable_surface()->mutable_friction()->set_static_(0.3);
  proto.mutable_surface()->mutable_friction()->set_kinetic(0.2);
  v1::EquilibriumRequest request;
  *request.mutable_model() = proto;
  for (double u : PressedCurrents()) request.add_currents(u);
  v1::Equilibrium first, second;
  ASSERT_TRUE(t.client->Equilibrium(request, &first).ok());
  EXPECT_FALSE(first.frictional());
  EXPECT_NE(first.message().find("frictionless"), std::string::npos) << first.message();
  ASSERT_TRUE(first.in_contact());
  *request.mutable_previous() = first;
  request.set_currents(1, request.currents(1) + 0.002);
  ASSERT_TRUE(t.client->Equilibrium(request, &second).ok());
  EXPECT_TRUE(second.frictional());
  ASSERT_GT(second.contacts_size(), 0);
  EXPECT_GT(second.contacts(0).ratio(), 0.0);

  request.mutable_previous()->add_theta(0.0);
  grpc::Status s = t.client->Equilibrium(request, &second);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(s.error_message().find("previous.theta"), std::string::npos) << s.error_message();

  v1::Plan empty, answer;
  s = t.client->Replay(client::ModelRef::Inline(proto), empty, &answer);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(s.error_message().find("plan.steps"), std::string::npos) << s.error_message();
  v1::Plan bad;
  bad.add_steps()->add_currents(std::nan(""));
  s = t.client->Replay(client::ModelRef::Id("paper-catheter"), bad, &answer);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(s.error_message().find("plan.steps[0].currents"), std::string::npos) << s.error_message();
}

}  // namespace
}  // namespace cathplan::testing
