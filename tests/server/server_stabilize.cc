// The Stabilize RPC: the library's answer (planner/stabilize.h) over gRPC, with and without
// the survivable-flow search; every bad field named in one INVALID_ARGUMENT.
#include <gtest/gtest.h>

#include "planner/replay.h"
#include "planner/stabilize.h"
#include "solver/proto_conversions.h"
#include "tests/server/server_fixture.h"

namespace cathplan::testing {
namespace {

TEST(ServerStabilize, AnswerEqualsTheLibrary) {
  TestServer t;
  v1::Model proto = PaperCatheterProto();
  proto.mutable_surface()->mutable_friction()->set_static_(0.3);
  proto.mutable_surface()->mutable_friction()->set_kinetic(0.2);
  Model model;
  std::string error;
  ASSERT_TRUE(ModelFromProto(proto, &model, &error)) << error;
  // The contact made at the pressed currents, then loaded by a small change.
  v1::EquilibriumRequest eq_request;
  *eq_request.mutable_model() = proto;
  for (double u : PressedCurrents()) eq_request.add_currents(u);
  v1::Equilibrium made;
  ASSERT_TRUE(t.client->Equilibrium(eq_request, &made).ok());
  ASSERT_TRUE(made.in_contact());
  for (const bool flow : {false, true}) {
    v1::StabilizeRequest request;
    *request.mutable_model() = proto;
    for (double u : PressedCurrents()) request.add_currents(u);
    request.set_currents(1, request.currents(1) + 0.0005);
    *request.mutable_previous() = made;
    if (flow) {
      for (double d : {1.0, 0.0, 0.0}) request.add_flow_direction(d);
      request.set_flow_diameter(0.003);
    }
    v1::StabilizeResponse answer;
    const grpc::Status s = t.client->Stabilize(request, &answer);
    ASSERT_TRUE(s.ok()) << s.error_message();
    EXPECT_EQ(answer.status(), v1::STATUS_OK) << answer.message();
    EquilibriumResult previous;
    ASSERT_TRUE(ResultFromProto(model, made, &previous, &error)) << error;
    VectorXd u0;
    StabilizeOptions options;
    ASSERT_TRUE(StabilizeInputFromProto(model, request, &u0, &options, &error)) << error;
    const StabilizeResult expected = Stabilize(model, u0, &previous, options);
    EXPECT_GT(answer.start_ratio(), 0.0);
    EXPECT_LT(answer.ratio(), 0.1 * answer.start_ratio());
    EXPECT_LT(answer.tip_displacement(), 1e-4);
    EXPECT_NEAR(answer.ratio(), expected.ratio, 1e-12);
    ASSERT_EQ(answer.currents_size(), 6);
    for (int i = 0; i < 6; ++i) EXPECT_NEAR(answer.currents(i), expected.currents[i], 1e-12);
    EXPECT_EQ(answer.has_flow(), flow);
    if (flow) {
      EXPECT_NEAR(answer.flow().start_speed(), expected.start_flow.speed, 1e-12);
      EXPECT_GT(answer.flow().start_speed(), 0.0);
      EXPECT_EQ(answer.flow().start_limit(), expected.start_flow.limit);
    }
  }
}

TEST(ServerStabilize, BadRequestsNameEveryField) {
  TestServer t;
  v1::StabilizeRequest request;
  request.set_model_id("paper-catheter");
  request.add_currents(0.1);
  request.set_max_current(-1.0);
  request.add_flow_direction(0.0);
  request.set_max_flow_speed(1e9);
  request.set_solver(static_cast<v1::Solver>(99));
  v1::StabilizeResponse answer;
  grpc::Status s = t.client->Stabilize(request, &answer);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  for (const char* field : {"max_current", "max_flow_speed", "solver", "currents", "flow_direction"}) {
    EXPECT_NE(s.error_message().find(field), std::string::npos) << field << ": " << s.error_message();
  }
  // The fields the library checks, named together too.
  request.set_max_current(0.0);
  request.set_max_flow_speed(0.0);
  request.set_solver(v1::SOLVER_UNSPECIFIED);
  s = t.client->Stabilize(request, &answer);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  for (const char* field : {"currents", "flow_direction"}) {
    EXPECT_NE(s.error_message().find(field), std::string::npos) << field << ": " << s.error_message();
  }
  request.clear_flow_direction();
  request.clear_currents();
  request.mutable_previous()->add_theta(0.0);
  s = t.client->Stabilize(request, &answer);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(s.error_message().find("previous"), std::string::npos) << s.error_message();
  request.set_model_id("no-such-model");
  s = t.client->Stabilize(request, &answer);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::NOT_FOUND) << s.error_message();
}

}  // namespace
}  // namespace cathplan::testing
