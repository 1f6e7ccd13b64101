// Bad requests, each with the status it must get, and the server still serving after all
// of them. The test prints the table that the README shows (README § Server).
#include <chrono>
#include <functional>
#include <iostream>
#include <limits>
#include <thread>

#include "tests/mesh_fixtures.h"
#include "tests/server/server_fixture.h"

namespace cathplan::testing {
namespace {

using client::ModelRef;
using grpc::StatusCode;
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

struct BadRequest {
  std::string what;     // the README's words
  std::string rpc;
  StatusCode expected;
  std::string message;  // a part of the message that names the field or the limit
  std::function<grpc::Status()> send;
};

const char* Name(StatusCode code) {
  switch (code) {
    case StatusCode::OK: return "OK";
    case StatusCode::CANCELLED: return "CANCELLED";
    case StatusCode::INVALID_ARGUMENT: return "INVALID_ARGUMENT";
    case StatusCode::DEADLINE_EXCEEDED: return "DEADLINE_EXCEEDED";
    case StatusCode::NOT_FOUND: return "NOT_FOUND";
    case StatusCode::RESOURCE_EXHAUSTED: return "RESOURCE_EXHAUSTED";
    case StatusCode::UNAVAILABLE: return "UNAVAILABLE";
    default: return "OTHER";
  }
}

v1::Model WithModel(std::function<void(v1::Model*)> edit) {
  v1::Model m = PaperCatheterProto();
  edit(&m);
  return m;
}

v1::EquilibriumRequest Inline(const v1::Model& model, std::vector<double> u = PressedCurrents()) {
  v1::EquilibriumRequest r = EquilibriumRequestFor("", u);
  *r.mutable_model() = model;
  return r;
}

// A uniform rod of n joints, with one actuator.
v1::Model Rod(int n, int actuators = 1) {
  v1::Model m = UniformRodProto(n);
  for (int k = 0; k < actuators; ++k) {
    auto* a = m.add_actuators();
    a->set_link(static_cast<uint32_t>(n));
    SetVec(a->mutable_coil_axes(), {1, 0, 0, 0, 1, 0, 0, 0, 1});
    SetVec(a->mutable_turns_area(), {1e-3, 1e-3, 1e-3});
  }
  return m;
}

class BadRequests : public ::testing::Test {
 protected:
  static server::ServerOptions Options() {
    server::ServerOptions o = TestOptions();
    o.plan_progress_every = 1;
    // Every plan step takes at least 3 ms here, so that a plan is long on purpose.
    o.plan_step_hook = [](int) { std::this_thread::sleep_for(std::chrono::milliseconds(3)); };
    return o;
  }
  static server::ServerOptions SmallOptions() {
    server::ServerOptions o = TestOptions();
    o.max_models = 3;  // paper-catheter, chamber-catheter and one more
    o.max_message_bytes = 8 << 10;
    return o;
  }
  BadRequests() : t_(Options()), small_(SmallOptions()) {}

  // The server has no requests left running a moment after the client has its answer.
  void ExpectIdleSoon() {
    const auto t0 = std::chrono::steady_clock::now();
    while (t_.server->in_flight() > 0 && std::chrono::steady_clock::now() - t0 < std::chrono::seconds(1)) {
      std::this_thread::sleep_for(std::chrono::milliseconds(1));
    }
    const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    EXPECT_EQ(t_.server->in_flight(), 0);
    EXPECT_LT(ms, 100.0) << "the server kept working on an abandoned request";
  }

  TestServer t_, small_;
};

TEST_F(BadRequests, EachGetsItsStatusAndTheServerStillServes) {
  client::Client& c = *t_.client;
  v1::Equilibrium eq;
  v1::Jacobians jac;
  v1::Plan plan;
  v1::EquilibriumBatch batch;
  v1::Model model;
  std::string id;
  const std::vector<BadRequest> cases = {
      {"malformed model: a link of negative length", "Equilibrium", StatusCode::INVALID_ARGUMENT,
       "model.links[3].length must be > 0",
       [&] { return c.Equilibrium(Inline(WithModel([](v1::Model* m) { m->mutable_links(3)->set_length(-0.01); })), &eq); }},
      {"malformed model: no base", "PutModel", StatusCode::INVALID_ARGUMENT, "model.base is required",
       [&] { return c.PutModel(WithModel([](v1::Model* m) { m->clear_base(); }), &id); }},
      {"malformed model: a rotation that is not one", "Jacobian", StatusCode::INVALID_ARGUMENT,
       "model.base.rotation must be orthonormal",
       [&] {
         v1::JacobianRequest r;
         *r.mutable_model() = WithModel([](v1::Model* m) { m->mutable_base()->set_rotation(0, 2.0); });
         return c.Jacobian(r, &jac);
       }},
      {"NaN in a model", "Equilibrium", StatusCode::INVALID_ARGUMENT, "model.joints[2].stiffness[1] must be a finite number",
       [&] { return c.Equilibrium(Inline(WithModel([](v1::Model* m) { m->mutable_joints(2)->set_stiffness(1, kNaN); })), &eq); }},
      {"NaN in the currents", "Equilibrium", StatusCode::INVALID_ARGUMENT, "currents[2] must be a finite number",
       [&] { return c.Equilibrium(ModelRef::Id("paper-catheter"), {0.3, 0, kNaN, 0.3, 0, 0}, &eq); }},
      {"infinity in start_theta", "Equilibrium", StatusCode::INVALID_ARGUMENT, "start_theta[4] must be a finite number",
       [&] {
         v1::EquilibriumRequest r = EquilibriumRequestFor("paper-catheter", PressedCurrents());
         for (int i = 0; i < 27; ++i) r.add_start_theta(i == 4 ? std::numeric_limits<double>::infinity() : 0.0);
         return c.Equilibrium(r, &eq);
       }},
      {"wrong size: 5 currents for 2 actuators", "Equilibrium", StatusCode::INVALID_ARGUMENT,
       "currents must have exactly 6 numbers (it has 5)",
       [&] { return c.Equilibrium(ModelRef::Id("paper-catheter"), {0.3, 0, 0, 0.3, 0}, &eq); }},
      {"wrong size: start_theta", "Jacobian", StatusCode::INVALID_ARGUMENT, "start_theta must have exactly 27 numbers (it has 3)",
       [&] {
         v1::JacobianRequest r;
         r.set_model_id("paper-catheter");
         r.add_start_theta(0), r.add_start_theta(0), r.add_start_theta(0);
         return c.Jacobian(r, &jac);
       }},
      {"wrong size: a batch's current vector", "EquilibriumBatch", StatusCode::INVALID_ARGUMENT,
       "currents[1].values must have exactly 6 numbers (it has 2)",
       [&] {
         v1::EquilibriumBatchRequest r;
         r.set_model_id("paper-catheter");
         r.add_currents();
         r.add_currents()->add_values(1), r.mutable_currents(1)->add_values(2);
         return c.EquilibriumBatch(r, &batch);
       }},
      {"unknown solver value", "Equilibrium", StatusCode::INVALID_ARGUMENT, "solver 99 is not a known Solver value",
       [&] { return c.Equilibrium(EquilibriumRequestFor("paper-catheter", {}, static_cast<v1::Solver>(99)), &eq); }},
      {"unknown model id", "Equilibrium", StatusCode::NOT_FOUND, "model_id 'no-such-model' is not held",
       [&] { return c.Equilibrium(ModelRef::Id("no-such-model"), {}, &eq); }},
      {"unknown model id", "GetModel", StatusCode::NOT_FOUND, "model_id '0123456789abcdef' is not held",
       [&] { return c.GetModel("0123456789abcdef", &model); }},
      {"both model and model_id", "Equilibrium", StatusCode::INVALID_ARGUMENT, "either model or model_id, not both",
       [&] {
         v1::EquilibriumRequest r = Inline(PaperCatheterProto());
         r.set_model_id("paper-catheter");
         return c.Equilibrium(r, &eq);
       }},
      {"neither model nor model_id", "Plan", StatusCode::INVALID_ARGUMENT, "model or model_id is required",
       [&] {
         v1::PlanRequest r = CirclePlanRequest();
         r.clear_model_id();
         return c.Plan(r, &plan);
       }},
      {"over-limit joints: 250 > 200", "Equilibrium", StatusCode::INVALID_ARGUMENT,
       "model.joints has 250 entries, more than this server's limit of 200 (--max-joints)",
       [&] { return c.Equilibrium(Inline(Rod(250), {0, 0, 0}), &eq); }},
      {"over-limit actuators: 17 > 16", "PutModel", StatusCode::INVALID_ARGUMENT,
       "model.actuators has 17 entries, more than this server's limit of 16",
       [&] { return c.PutModel(Rod(4, 17), &id); }},
      {"a mesh file in a request (no request reads a file)", "Equilibrium", StatusCode::INVALID_ARGUMENT,
       "model.surface.mesh.file cannot be read here: a model sent to the server must carry its mesh inline "
       "(send surface.mesh.vertices and surface.mesh.faces instead of a file)",
       [&] {
         return c.Equilibrium(Inline(WithModel([](v1::Model* m) {
                                auto* mesh = m->mutable_surface()->mutable_mesh();
                                mesh->set_file("/etc/passwd.obj");
                                mesh->set_smoothing(1e-4);
                              })),
                              &eq);
       }},
      {"over-limit mesh: 20001 > 20000 triangles", "PutModel", StatusCode::INVALID_ARGUMENT,
       "model.surface.mesh.faces has 20001 triangles, more than this server's limit of 20000 (--max-mesh-triangles)",
       [&] {
         return c.PutModel(WithModel([](v1::Model* m) {
                             auto* mesh = m->mutable_surface()->mutable_mesh();
                             for (int k = 0; k < 12; ++k) mesh->add_vertices(0.01 * (k % 3));
                             for (int k = 0; k < 3 * 20001; ++k) mesh->add_faces(k % 4);
                             mesh->set_smoothing(1e-4);
                           }),
                           &id);
       }},
      {"over-limit contact points: 100 joints x (1 + 20 samples) > 2000", "Equilibrium", StatusCode::INVALID_ARGUMENT,
       "model.surface has 2100 contact points (100 joints x (1 + link_samples 20)), more than this server's limit of "
       "2000 (--max-contact-points)",
       [&] {
         v1::Model m = Rod(100);
         auto* plane = m.mutable_surface()->mutable_plane();
         for (double v : {0.0, 0.0, -1.0}) plane->add_point(v);
         for (double v : {0.0, 0.0, 1.0}) plane->add_normal(v);
         for (double v : {1.0, 0.0, 0.0}) plane->add_axis(v);
         m.mutable_surface()->set_contacts("body");
         m.mutable_surface()->set_link_samples(20);
         return c.Equilibrium(Inline(m, {0, 0, 0}), &eq);
       }},
      {"an open mesh (a box less a face)", "PutModel", StatusCode::INVALID_ARGUMENT,
       "model.surface.mesh: 3 open edges (the mesh is not closed), e.g. between vertices 3 and 5",
       [&] {
         return c.PutModel(WithModel([](v1::Model* m) {
                             TriMesh box = BoxMesh(Eigen::Vector3d(-0.05, -0.05, -0.12), Eigen::Vector3d(0.05, 0.1, -0.1));
                             box.faces.pop_back();
                             *m->mutable_surface()->mutable_mesh() = box.ToProto(1e-3);
                           }),
                           &id);
       }},
      {"empty via points", "Plan", StatusCode::INVALID_ARGUMENT, "via_points must not be empty",
       [&] {
         v1::PlanRequest r = CirclePlanRequest();
         r.clear_via_points();
         return c.Plan(r, &plan);
       }},
      {"NaN in a via point", "Plan", StatusCode::INVALID_ARGUMENT, "via_points[3] must be finite",
       [&] {
         v1::PlanRequest r = CirclePlanRequest();
         r.mutable_via_points(3)->set_y2(kNaN);
         return c.Plan(r, &plan);
       }},
      {"over-limit via points: 10001 > 10000", "Plan", StatusCode::INVALID_ARGUMENT,
       "via_points has 10001 entries, more than this server's limit of 10000",
       [&] {
         v1::PlanRequest r = CirclePlanRequest();
         while (r.via_points_size() < 10001) *r.add_via_points() = r.via_points(0);
         return c.Plan(r, &plan);
       }},
      {"over-limit steps: max_steps 20001 > 20000", "Plan", StatusCode::INVALID_ARGUMENT,
       "max_steps = 20001 is more than this server's limit of 20000",
       [&] {
         v1::PlanRequest r = CirclePlanRequest();
         r.set_max_steps(20001);
         return c.Plan(r, &plan);
       }},
      {"alpha out of range", "Plan", StatusCode::INVALID_ARGUMENT, "alpha must lie in (0, 1)",
       [&] {
         v1::PlanRequest r = CirclePlanRequest();
         r.set_alpha(1.5);
         return c.Plan(r, &plan);
       }},
      {"a plan on a model without a surface", "Plan", StatusCode::INVALID_ARGUMENT, "model has no surface to plan on",
       [&] {
         v1::PlanRequest r = CirclePlanRequest("");
         *r.mutable_model() = WithModel([](v1::Model* m) { m->clear_surface(); });
         return c.Plan(r, &plan);
       }},
      {"over-limit batch: 10001 > 10000", "EquilibriumBatch", StatusCode::INVALID_ARGUMENT,
       "currents has 10001 entries, more than this server's limit of 10000 (--max-batch)",
       [&] {
         v1::EquilibriumBatchRequest r;
         r.set_model_id("paper-catheter");
         for (int i = 0; i < 10001; ++i) r.add_currents();
         return c.EquilibriumBatch(r, &batch);
       }},
      {"PutModel without a model", "PutModel", StatusCode::INVALID_ARGUMENT, "model is required",
       [&] {
         v1::PutModelRequest r;
         v1::PutModelResponse response;
         grpc::ClientContext context;
         return c.stub().PutModel(&context, r, &response);
       }},
      {"an oversized message: 17 MiB > 16 MiB", "Equilibrium", StatusCode::RESOURCE_EXHAUSTED,
       "Received message larger than max",
       [&] {
         auto big = client::Client::Connect(t_.server->address(), 64 << 20);
         v1::Model m = PaperCatheterProto();
         m.set_name(std::string(17 << 20, 'x'));
         return big->Equilibrium(Inline(m), &eq);
       }},
      {"an answer over the message limit (server with 8 KiB)", "Plan", StatusCode::RESOURCE_EXHAUSTED,
       "more than this server's limit of 8192 (--max-message-bytes)",
       [&] { return small_.client->Plan(CirclePlanRequest(), &plan); }},
      {"more models than --max-models (server with 3)", "PutModel", StatusCode::RESOURCE_EXHAUSTED,
       "holds its limit of 3 models",
       [&] {
         grpc::Status s = small_.client->PutModel(RichProto(3), &id);
         if (!s.ok()) return s;
         return small_.client->PutModel(RichProto(4), &id);
       }},
      // gRPC's own "Deadline Exceeded", or the server's message when it noticed first.
      {"a deadline exceeded on a long plan (30 ms)", "Plan", StatusCode::DEADLINE_EXCEEDED, "eadline",
       [&] { return c.Plan(CirclePlanRequest(), &plan, {}, {std::chrono::milliseconds(30)}); }},
      {"a deadline exceeded on a large batch (50 ms)", "EquilibriumBatch", StatusCode::DEADLINE_EXCEEDED, "eadline",
       [&] {
         v1::EquilibriumBatchRequest r;
         r.set_model_id("paper-catheter");
         for (int i = 0; i < 10000; ++i) {
           auto* u = r.add_currents();
           for (double x : {0.3 + 1e-5 * i, 0.0, 0.0, 0.3, 0.0, 0.0}) u->add_values(x);
         }
         return c.EquilibriumBatch(r, &batch, {std::chrono::milliseconds(50)});
       }},
      {"a cancelled plan (after 3 progress updates)", "Plan", StatusCode::CANCELLED, "cancelled",
       [&] {
         int updates = 0;
         return c.Plan(CirclePlanRequest(), &plan, [&](const v1::PlanProgress&) { return ++updates < 3; });
       }},
  };

  std::ostringstream table;
  table << "| bad request | RPC | status | message |\n|---|---|---|---|\n";
  for (const BadRequest& bad : cases) {
    SCOPED_TRACE(bad.what);
    const grpc::Status status = bad.send();
    EXPECT_EQ(status.error_code(), bad.expected) << status.error_message();
    EXPECT_NE(status.error_message().find(bad.message), std::string::npos) << status.error_message();
    ExpectIdleSoon();
    std::string message = status.error_message();
    if (message.size() > 110) message = message.substr(0, 107) + "...";
    table << "| " << bad.what << " | " << bad.rpc << " | `" << Name(status.error_code()) << "` | " << message << " |\n";
  }
  std::cout << table.str();

  // Still serving, and still right.
  bool serving = false;
  ASSERT_TRUE(c.Health("", &serving).ok());
  EXPECT_TRUE(serving);
  ASSERT_TRUE(c.Equilibrium(ModelRef::Id("paper-catheter"), PressedCurrents(), &eq).ok());
  EXPECT_EQ(eq.status(), v1::STATUS_OK);
  ASSERT_TRUE(c.Plan(CirclePlanRequest(), &plan).ok());
  EXPECT_EQ(plan.status(), v1::STATUS_OK);
}

TEST_F(BadRequests, RequestsAtTheLimitsAreServed) {
  // The limits are inclusive: max_steps equal to --max-steps, and a model with exactly
  // --max-joints joints, are answered (the table above has the requests one beyond).
  const server::ServerOptions limits = TestOptions();
  v1::PlanRequest r = CirclePlanRequest();
  r.set_max_steps(static_cast<uint32_t>(limits.max_steps));
  v1::Plan plan;
  grpc::Status status = t_.client->Plan(r, &plan);
  ASSERT_TRUE(status.ok()) << status.error_message();
  EXPECT_EQ(plan.status(), v1::STATUS_OK) << plan.message();
  v1::Equilibrium eq;
  status = t_.client->Equilibrium(Inline(Rod(limits.max_joints), {0, 0, 0}), &eq);
  ASSERT_TRUE(status.ok()) << status.error_message();
  EXPECT_EQ(eq.theta_size(), 3 * limits.max_joints);
  // Exactly --max-contact-points contact points: 100 joints x (1 + 19 samples), stored.
  v1::Model body = Rod(100);
  auto* plane = body.mutable_surface()->mutable_plane();
  for (double v : {0.0, 0.0, -1.0}) plane->add_point(v);
  for (double v : {0.0, 0.0, 1.0}) plane->add_normal(v);
  for (double v : {1.0, 0.0, 0.0}) plane->add_axis(v);
  body.mutable_surface()->set_contacts("body");
  body.mutable_surface()->set_link_samples(static_cast<uint32_t>(limits.max_contact_points / 100 - 1));
  std::string id;
  status = t_.client->PutModel(body, &id);
  EXPECT_TRUE(status.ok()) << status.error_message();
}

TEST_F(BadRequests, ANumericalFailureIsAnAnswerNotAnError) {
  // A via point far off the workspace: the plan is UNREACHABLE, the RPC is OK.
  v1::PlanRequest r = CirclePlanRequest();
  r.clear_via_points();
  r.add_via_points()->set_y1(0.5);
  r.mutable_via_points(0)->set_y2(0.5);
  v1::Plan plan;
  const grpc::Status status = t_.client->Plan(r, &plan);
  ASSERT_TRUE(status.ok()) << status.error_message();
  EXPECT_EQ(plan.status(), v1::STATUS_UNREACHABLE);
  EXPECT_NE(plan.message().find("via point 0"), std::string::npos) << plan.message();
}

}  // namespace
}  // namespace cathplan::testing
