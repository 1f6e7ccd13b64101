// The server end to end, from the C++ client, on an ephemeral loopback port: every RPC,
// and every answer equal to the library's (the command line's code) for the same input.
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <thread>

#include <grpcpp/grpcpp.h>

#include "grpc/health/v1/health.grpc.pb.h"
#include "kkt/jacobians.h"
#include "kkt/solve.h"
#include "planner/plan_output.h"
#include "proto/json.h"
#include "solver/proto_conversions.h"
#include "tests/server/server_fixture.h"

namespace cathplan::testing {
namespace {

using client::ModelRef;

VectorXd Vec(const std::vector<double>& v, int size) {
  VectorXd out = VectorXd::Zero(size);
  for (size_t i = 0; i < v.size(); ++i) out[static_cast<int>(i)] = v[i];
  return out;
}

// What `cathplan equilibrium` computes (cli/main.cc RunEquilibrium).
v1::Equilibrium LibraryEquilibrium(const v1::Model& proto, const std::vector<double>& u,
                                   v1::Solver solver = v1::SOLVER_UNSPECIFIED,
                                   const VectorXd* start = nullptr) {
  const Model model = Validated(proto);
  EquilibriumOptions options;
  options.solver = FromProto(solver);
  const EquilibriumResult r = SolveEquilibrium(model, Vec(u, model.num_currents()),
                                               start ? *start : VectorXd::Zero(model.num_dofs()), options);
  v1::Equilibrium out;
  ToProto(model, r, &out);
  return out;
}

// What `cathplan jacobian` computes (cli/main.cc RunJacobian).
v1::Jacobians LibraryJacobians(const v1::Model& proto, const std::vector<double>& u) {
  const Model model = Validated(proto);
  const VectorXd uu = Vec(u, model.num_currents());
  const EquilibriumResult r = SolveEquilibrium(model, uu, VectorXd::Zero(model.num_dofs()), {});
  v1::Jacobians out;
  ToProto(model, r, out.mutable_equilibrium());
  EXPECT_TRUE(r.is_success()) << r.message;
  Data data(model);
  KktSystem kkt(model);
  Jacobians J;
  std::string why;
  EXPECT_TRUE(ComputeJacobians(model, uu, r, data, kkt, &J, &why)) << why;
  *out.mutable_kinematic() = ToProtoMatrix(J.J_tip_theta);
  *out.mutable_quasistatic() = ToProtoMatrix(J.dtheta_du);
  *out.mutable_tip() = ToProtoMatrix(J.J_tip_u);
  *out.mutable_surface() = ToProtoMatrix(J.J_surface_u);
  for (int i = 0; i < J.dlambda_du.size(); ++i) out.add_contact_force_gradient(J.dlambda_du[i]);
  // Tip contacts only here: one row when the tip touches, none otherwise.
  *out.mutable_contact_force_gradients() = ToProtoMatrix(J.dlambdas_du);
  return out;
}

v1::Plan LibraryPlan(const v1::Model& proto, const v1::PlanRequest& request) {
  const Model model = Validated(proto);
  std::vector<Eigen::Vector2d> via;
  for (const v1::Point2& p : request.via_points()) via.emplace_back(p.y1(), p.y2());
  const PlanResult plan = PlanPath(model, VectorXd::Zero(model.num_currents()), via, PlanOptions{});
  v1::Plan out;
  ToProto(plan, &out);
  return out;
}

// Runs the command line and parses its JSON answer into *out.
template <typename Message>
void RunCli(const std::string& args, Message* out) {
  const std::string command = std::string(CATHPLAN_CLI) + " " + args + " 2>/dev/null";
  std::FILE* pipe = ::popen(command.c_str(), "r");
  ASSERT_NE(pipe, nullptr);
  std::string text;
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, pipe)) > 0) text.append(buf, n);
  ::pclose(pipe);
  std::string error;
  ASSERT_TRUE(proto::ParseJson(text, out, &error)) << command << ": " << error;
}

TEST(ServerEndToEnd, HealthIsServingForTheServerAndTheService) {
  TestServer t;
  for (const char* service : {"", "cathplan.v1.CatheterPlanner"}) {
    bool serving = false;
    ASSERT_TRUE(t.client->Health(service, &serving).ok()) << service;
    EXPECT_TRUE(serving) << service;
  }
}

TEST(ServerEndToEnd, EquilibriumEqualsTheLibraryForEverySolver) {
  TestServer t;
  const v1::Model proto = PaperCatheterProto();
  for (v1::Solver solver : {v1::SOLVER_UNSPECIFIED, v1::SOLVER_NEWTON, v1::SOLVER_IPOPT,
                            v1::SOLVER_IPOPT_LBFGS, v1::SOLVER_NLOPT}) {
    for (const auto& u : {PressedCurrents(), FreeCurrents()}) {
      SCOPED_TRACE(v1::Solver_Name(solver));
      const v1::Equilibrium expected = LibraryEquilibrium(proto, u, solver);
      v1::Equilibrium by_id, inline_model;
      ASSERT_TRUE(t.client->Equilibrium(EquilibriumRequestFor("paper-catheter", u, solver), &by_id).ok());
      v1::EquilibriumRequest request = EquilibriumRequestFor("", u, solver);
      *request.mutable_model() = proto;
      ASSERT_TRUE(t.client->Equilibrium(request, &inline_model).ok());
      EXPECT_TRUE(Near(by_id.theta(), expected.theta(), 1e-12));
      EXPECT_TRUE(SameAnswer(by_id, expected));
      EXPECT_TRUE(SameAnswer(inline_model, expected));
    }
  }
}

TEST(ServerEndToEnd, StartThetaWarmStartsAsTheLibrary) {
  TestServer t;
  const v1::Model proto = PaperCatheterProto();
  const v1::Equilibrium first = LibraryEquilibrium(proto, PressedCurrents());
  const VectorXd start = ToVector(first.theta());
  const std::vector<double> u = {0.31, 0.01, 0, 0.3, 0, 0};
  v1::EquilibriumRequest request = EquilibriumRequestFor("paper-catheter", u);
  *request.mutable_start_theta() = first.theta();
  v1::Equilibrium answer;
  ASSERT_TRUE(t.client->Equilibrium(request, &answer).ok());
  EXPECT_EQ(answer.status(), v1::STATUS_OK);
  EXPECT_TRUE(SameAnswer(answer, LibraryEquilibrium(proto, u, v1::SOLVER_UNSPECIFIED, &start)));
}

TEST(ServerEndToEnd, JacobianEqualsTheLibrary) {
  TestServer t;
  const v1::Model proto = PaperCatheterProto();
  for (const auto& u : {PressedCurrents(), FreeCurrents()}) {
    v1::Jacobians answer;
    ASSERT_TRUE(t.client->Jacobian(ModelRef::Id("paper-catheter"), u, &answer).ok());
    EXPECT_EQ(answer.equilibrium().status(), v1::STATUS_OK);
    EXPECT_EQ(answer.quasistatic().rows(), 27u);
    EXPECT_EQ(answer.quasistatic().cols(), 6u);
    EXPECT_TRUE(SameAnswer(answer, LibraryJacobians(proto, u)));
  }
}

TEST(ServerEndToEnd, PlanStreamsProgressThenTheLibrarysPlan) {
  server::ServerOptions options = TestOptions();
  options.plan_progress_every = 1;
  TestServer t(options);
  const v1::PlanRequest request = CirclePlanRequest();
  std::vector<v1::PlanProgress> progress;
  v1::Plan plan;
  ASSERT_TRUE(t.client->Plan(request, &plan, [&](const v1::PlanProgress& p) {
    progress.push_back(p);
    return true;
  }).ok());
  EXPECT_TRUE(SameAnswer(plan, LibraryPlan(PaperCatheterProto(), request)));
  // Every step reported, in order, then the result.
  ASSERT_EQ(progress.size(), static_cast<size_t>(plan.steps_size()));
  for (size_t i = 0; i < progress.size(); ++i) {
    EXPECT_EQ(progress[i].step(), i);
    EXPECT_EQ(progress[i].via_count(), static_cast<uint32_t>(request.via_points_size()));
    EXPECT_EQ(progress[i].surface().y1(), plan.steps(static_cast<int>(i)).surface().y1());
  }
}

TEST(ServerEndToEnd, PlanProgressEveryKSteps) {
  server::ServerOptions options = TestOptions();
  options.plan_progress_every = 10;
  TestServer t(options);
  int updates = 0;
  v1::Plan plan;
  ASSERT_TRUE(t.client->Plan(CirclePlanRequest(), &plan, [&](const v1::PlanProgress& p) {
    EXPECT_EQ(p.step() % 10, 0u);
    ++updates;
    return true;
  }).ok());
  EXPECT_EQ(updates, (plan.steps_size() + 9) / 10);
}

TEST(ServerEndToEnd, AnswersEqualTheCommandLine) {
  TestServer t;
  v1::Equilibrium cli_eq, server_eq;
  RunCli("equilibrium paper-catheter --currents=0.05,-0.05,0,0.05,-0.05,0.02", &cli_eq);
  ASSERT_TRUE(t.client->Equilibrium(ModelRef::Id("paper-catheter"), PressedCurrents(), &server_eq).ok());
  EXPECT_TRUE(SameAnswer(server_eq, cli_eq));

  v1::Jacobians cli_jac, server_jac;
  RunCli("jacobian paper-catheter --currents=0.05,-0.05,0,0.05,-0.05,0.02", &cli_jac);
  ASSERT_TRUE(t.client->Jacobian(ModelRef::Id("paper-catheter"), PressedCurrents(), &server_jac).ok());
  EXPECT_TRUE(SameAnswer(server_jac, cli_jac));

  v1::Plan cli_plan, server_plan;
  RunCli("plan paper-catheter --trajectory circle", &cli_plan);
  ASSERT_TRUE(t.client->Plan(CirclePlanRequest(), &server_plan).ok());
  EXPECT_TRUE(SameAnswer(server_plan, cli_plan));
}

TEST(ServerEndToEnd, PutModelIdIsTheContentAndGetModelReturnsIt) {
  TestServer t;
  const v1::Model rod = RichProto(5);
  std::string id, again;
  ASSERT_TRUE(t.client->PutModel(rod, &id).ok());
  EXPECT_EQ(id, server::ModelId(rod));
  EXPECT_EQ(id.size(), 16u);
  ASSERT_TRUE(t.client->PutModel(rod, &again).ok());
  EXPECT_EQ(again, id);
  v1::Model got;
  ASSERT_TRUE(t.client->GetModel(id, &got).ok());
  EXPECT_EQ(got.SerializeAsString(), rod.SerializeAsString());
  // The bundled model is held under its name and its content id.
  v1::Model bundled;
  ASSERT_TRUE(t.client->GetModel("paper-catheter", &bundled).ok());
  EXPECT_TRUE(t.client->GetModel(server::ModelId(PaperCatheterProto()), &got).ok());
  EXPECT_EQ(bundled.SerializeAsString(), got.SerializeAsString());
  // A held model answers as the same model inline.
  const std::vector<double> u = {0.1, 0.2, -0.1, 0.05, 0, 0.1};
  v1::Equilibrium by_id, inline_model;
  ASSERT_TRUE(t.client->Equilibrium(ModelRef::Id(id), u, &by_id).ok());
  ASSERT_TRUE(t.client->Equilibrium(ModelRef::Inline(rod), u, &inline_model).ok());
  EXPECT_TRUE(SameAnswer(by_id, inline_model));
  EXPECT_TRUE(SameAnswer(by_id, LibraryEquilibrium(rod, u)));
}

v1::EquilibriumBatchRequest Sweep(const std::string& model_id, int count, bool warm) {
  v1::EquilibriumBatchRequest request;
  request.set_model_id(model_id);
  request.set_warm_start(warm);
  for (int i = 0; i < count; ++i) {
    v1::CurrentVector* u = request.add_currents();
    const double s = 0.2 + 0.1 * i / count;
    for (double x : {s, 0.02 * i / count, 0.0, s, 0.0, 0.0}) u->add_values(x);
  }
  return request;
}

TEST(ServerEndToEnd, EquilibriumBatchEqualsSingleRequests) {
  TestServer t;
  const v1::Model proto = PaperCatheterProto();
  for (bool warm : {false, true}) {
    SCOPED_TRACE(warm ? "warm" : "cold");
    const v1::EquilibriumBatchRequest request = Sweep("paper-catheter", 40, warm);
    v1::EquilibriumBatch batch;
    ASSERT_TRUE(t.client->EquilibriumBatch(request, &batch).ok());
    ASSERT_EQ(batch.results_size(), request.currents_size());
    int batch_iterations = 0, single_iterations = 0;
    for (int i = 0; i < request.currents_size(); ++i) {
      const auto& values = request.currents(i).values();
      const v1::Equilibrium single = LibraryEquilibrium(proto, {values.begin(), values.end()});
      EXPECT_EQ(batch.results(i).status(), v1::STATUS_OK);
      if (warm) {
        // Another start, the same equilibrium: to what a scaled KKT residual of 1e-11
        // implies along the catheter's softest direction (seen: 1.1e-9 rad).
        EXPECT_TRUE(Near(batch.results(i).theta(), single.theta(), 1e-7)) << i;
      } else {
        EXPECT_TRUE(SameAnswer(batch.results(i), single)) << i;
      }
      batch_iterations += batch.results(i).iterations();
      single_iterations += single.iterations();
    }
    if (warm) {
      EXPECT_LT(batch_iterations, single_iterations);
    }
  }
  // The empty batch is an empty answer.
  v1::EquilibriumBatch empty;
  ASSERT_TRUE(t.client->EquilibriumBatch(Sweep("paper-catheter", 0, false), &empty).ok());
  EXPECT_EQ(empty.results_size(), 0);
}

TEST(ServerEndToEnd, TheLargeModelUsesTheSameSparsePath) {
  // 100 joints: the sparse KKT backend, whose symbolic analysis the batch's workspace reuses.
  TestServer t;
  v1::Model rod = UniformRodProto(100);
  auto* a = rod.add_actuators();
  a->set_link(100);
  SetVec(a->mutable_coil_axes(), {1, 0, 0, 0, 1, 0, 0, 0, 1});
  SetVec(a->mutable_turns_area(), {1e-3, 1e-3, 1e-3});
  SetVec(rod.mutable_field(), {0, 3, 0});
  std::string id;
  ASSERT_TRUE(t.client->PutModel(rod, &id).ok());
  v1::EquilibriumBatchRequest request;
  request.set_model_id(id);
  for (double s : {0.01, 0.02, 0.03}) {
    v1::CurrentVector* u = request.add_currents();
    for (double x : {s, 0.0, 0.0}) u->add_values(x);
  }
  v1::EquilibriumBatch batch;
  ASSERT_TRUE(t.client->EquilibriumBatch(request, &batch).ok());
  ASSERT_EQ(batch.results_size(), 3);
  for (int i = 0; i < 3; ++i) {
    const auto& values = request.currents(i).values();
    const v1::Equilibrium single = LibraryEquilibrium(rod, {values.begin(), values.end()});
    EXPECT_EQ(single.status(), v1::STATUS_OK);
    EXPECT_TRUE(Near(batch.results(i).theta(), single.theta(), 1e-12)) << i;
  }
}

TEST(ServerEndToEnd, ModelsDirIsPreloadedUnderFileNames) {
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / ("cathplan-models-" + std::to_string(::getpid()));
  fs::create_directories(dir);
  std::ofstream(dir / "rich.json") << proto::PrintJson(RichProto(4));
  std::ofstream(dir / "notes.txt") << "not a model";
  server::ServerOptions options = TestOptions();
  options.models_dir = dir.string();
  {
    TestServer t(options);
    v1::Model got;
    ASSERT_TRUE(t.client->GetModel("rich", &got).ok());
    EXPECT_EQ(got.SerializeAsString(), RichProto(4).SerializeAsString());
    EXPECT_EQ(t.server->models().size(), 3);  // paper-catheter, chamber-catheter and rich
  }
  // A bad file is a start-up error that names it.
  std::ofstream(dir / "broken.json") << R"({"name": "x", "links": [{"length": -1}]})";
  std::string error;
  EXPECT_EQ(server::Server::Start(options, &error), nullptr);
  EXPECT_NE(error.find("broken.json"), std::string::npos) << error;
  EXPECT_NE(error.find("base is required"), std::string::npos) << error;
  fs::remove_all(dir);
}

TEST(ServerEndToEnd, ModelsDirReadsMeshFilesThereAndOnlyThere) {
  // A model file of --models DIR may name a mesh file, read relative to DIR; one that
  // reaches out of DIR is a start-up error that names it.
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / ("cathplan-mesh-models-" + std::to_string(::getpid()));
  fs::create_directories(dir);
  std::ofstream(dir / "box.obj") << "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0.1 0.1 0\nv 0 0 0.02\nv 0.1 0 0.02\n"
                                    "v 0 0.1 0.02\nv 0.1 0.1 0.02\nf 1 3 4 2\nf 5 6 8 7\nf 1 2 6 5\nf 3 7 8 4\n"
                                    "f 1 5 7 3\nf 2 4 8 6\n";
  v1::Model rod = RichProto(4);
  rod.mutable_surface()->Clear();
  rod.mutable_surface()->mutable_mesh()->set_file("box.obj");  // a slab 4 cm below the rod's base
  rod.mutable_surface()->mutable_mesh()->set_smoothing(2e-3);
  SetVec(rod.mutable_base()->mutable_position(), {0.05, 0.05, 0.06});
  std::ofstream(dir / "on-box.json") << proto::PrintJson(rod);
  server::ServerOptions options = TestOptions();
  options.models_dir = dir.string();
  {
    TestServer t(options);
    v1::Model got;
    ASSERT_TRUE(t.client->GetModel("on-box", &got).ok());
    EXPECT_EQ(got.surface().mesh().file(), "box.obj");
    v1::Equilibrium eq;
    v1::EquilibriumRequest request = EquilibriumRequestFor("on-box", {0, 0, 0, 0, 0, 0});
    ASSERT_TRUE(t.client->Equilibrium(request, &eq).ok());
  }
  rod.mutable_surface()->mutable_mesh()->set_file("../box.obj");
  std::ofstream(dir / "outside.json") << proto::PrintJson(rod);
  std::string error;
  EXPECT_EQ(server::Server::Start(options, &error), nullptr);
  EXPECT_NE(error.find("outside.json"), std::string::npos) << error;
  EXPECT_NE(error.find("must stay inside the model file's folder"), std::string::npos) << error;
  fs::remove_all(dir);
}

TEST(ServerEndToEnd, StartFailsOnBadOptionsAndBusyPorts) {
  std::string error;
  server::ServerOptions options = TestOptions();
  options.max_threads = 1;
  EXPECT_EQ(server::Server::Start(options, &error), nullptr);
  EXPECT_NE(error.find("--max-threads"), std::string::npos) << error;
  TestServer t;
  options = TestOptions();
  options.listen = t.server->address();
  EXPECT_EQ(server::Server::Start(options, &error), nullptr);
  EXPECT_NE(error.find("cannot listen"), std::string::npos) << error;
}

TEST(ServerEndToEnd, ShutdownIsGracefulInFlightRequestsFinish) {
  server::ServerOptions options = TestOptions();
  options.plan_progress_every = 1;
  std::atomic<int> steps{0};
  options.plan_step_hook = [&](int) {
    ++steps;
    std::this_thread::sleep_for(std::chrono::milliseconds(4));  // a long plan, on purpose
  };
  TestServer t(options);

  // A health watcher sees SERVING, then NOT_SERVING when the shutdown starts (and then
  // goes away: a watch still open would hold the shutdown for its grace period).
  auto channel = grpc::CreateChannel(t.server->address(), grpc::InsecureChannelCredentials());
  auto health = grpc::health::v1::Health::NewStub(channel);
  std::vector<grpc::health::v1::HealthCheckResponse::ServingStatus> seen;
  std::atomic<bool> watching{false};
  std::thread watcher([&] {
    grpc::ClientContext context;
    auto watch = health->Watch(&context, grpc::health::v1::HealthCheckRequest());
    grpc::health::v1::HealthCheckResponse status;
    while (watch->Read(&status)) {
      seen.push_back(status.status());
      watching = true;
      if (status.status() == grpc::health::v1::HealthCheckResponse::NOT_SERVING) break;
    }
    context.TryCancel();
    watch->Finish();
  });
  while (!watching) std::this_thread::sleep_for(std::chrono::milliseconds(1));

  v1::Plan plan;
  grpc::Status plan_status;
  std::atomic<bool> started{false};
  std::thread planner([&] {
    plan_status = t.client->Plan(CirclePlanRequest(), &plan, [&](const v1::PlanProgress&) {
      started = true;
      return true;
    });
  });
  while (!started) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  EXPECT_EQ(t.server->in_flight(), 1);
  const int steps_at_shutdown = steps;
  t.server->Shutdown();  // returns once the plan has finished
  EXPECT_EQ(t.server->in_flight(), 0);
  planner.join();

  ASSERT_TRUE(plan_status.ok()) << plan_status.error_message();
  EXPECT_GT(plan.steps_size(), steps_at_shutdown) << "the plan ran on after the shutdown began";
  EXPECT_TRUE(SameAnswer(plan, LibraryPlan(PaperCatheterProto(), CirclePlanRequest())));
  watcher.join();
  ASSERT_EQ(seen.size(), 2u);
  EXPECT_EQ(seen[0], grpc::health::v1::HealthCheckResponse::SERVING);
  EXPECT_EQ(seen[1], grpc::health::v1::HealthCheckResponse::NOT_SERVING);
  // New requests are refused.
  v1::Equilibrium eq;
  const grpc::Status after = t.client->Equilibrium(ModelRef::Id("paper-catheter"), PressedCurrents(), &eq,
                                                   {std::chrono::milliseconds(500)});
  EXPECT_FALSE(after.ok());
}

}  // namespace
}  // namespace cathplan::testing
