// The Track RPC (server/track_service.h): the closed loop served. The truth it is held to is
// `cathplan track`'s own run (tracking/track.h RunTrack): the same plant, noise and delay
// driven here, with the controller on the other side of a gRPC stream, must command the same
// currents and give the same true tips and errors, bit for bit. And a session is a
// resource: bad messages end it naming the field, a client that cancels, disconnects, ends
// early or runs out of time ends it and frees its state (the server's session count goes
// back to 0), and it counts against its token's requests in flight.
#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <thread>

#include "clients/cpp/track_session.h"
#include "model/model_io.h"
#include "solver/proto_conversions.h"
#include "tests/server/server_fixture.h"
#include "tests/tracking/mismatch.h"
#include "tracking/track.h"

namespace cathplan::testing {
namespace {

using client::TrackSession;

// A set-up: the nominal model, the plant, the path, the options.
struct Rig {
  std::string name;
  v1::Model nominal, truth;
  std::string trajectory;  // or
  std::vector<Eigen::Vector2d> via;
  TrackRunOptions options;
};

v1::Model Shifted(const v1::Model& nominal_proto, double along_e1, double along_e2) {
  const Model nominal = Validated(nominal_proto);
  v1::Model t = nominal_proto;
  TranslateRigidly(&t, along_e1 * nominal.chart->e1 + along_e2 * nominal.chart->e2);
  t.set_name(nominal_proto.name() + "-shifted");
  return t;
}

TrackRunOptions Options(double noise, int delay) {
  TrackRunOptions o;
  o.noise = noise;
  o.controller.measurement_noise = noise;
  o.controller.delay = delay;
  return o;
}

// `cathplan track --task-space --settle-oracle --along-share 1 --estimate-jacobian
// --bias-walk-per-motion 0.1 --settle-iterations 5` (the settle the server runs: on the
// plant's own plan; the settle on measurements is not served yet).
TrackRunOptions SettledTaskSpace(double noise, int delay) {
  TrackRunOptions o = Options(noise, delay);
  o.controller.task_space = true;
  o.controller.estimate_jacobian = true;
  o.controller.along_share = 1.0;
  o.controller.bias_walk_per_motion = 0.1;
  o.settle = true;
  o.settle_oracle = true;
  o.settle_iterations = 5;
  return o;
}

// A catheter of our own: the bundled one with its links 3 % shorter and its joints 10 %
// stiffer; its path three via points near the bundled centre.
v1::Model StiffShortCatheter() {
  v1::Model m = PaperCatheterProto();
  m.set_name("stiff-short");
  for (auto& link : *m.mutable_links()) link.set_length(0.97 * link.length());
  ScaleStiffness(&m, 1.1);
  return m;
}

std::vector<Rig> Rigs() {
  const v1::Model paper = PaperCatheterProto();
  std::vector<Rig> out;
  out.push_back({"paper_circle_shifted_noisy", paper, Shifted(paper, 0.0012, -0.0007), "circle", {}, Options(2e-4, 1)});
  {
    Rig r{"paper_rhomboid_delay2_horizon", paper, Shifted(paper, -0.0008, 0.0005), "rhomboid", {}, Options(1e-4, 2)};
    r.options.controller.horizon = 5;
    r.options.seed = 7;
    out.push_back(r);
  }
  {
    Rig r{"paper_rectangle_open_loop_period2", paper, Shifted(paper, 0.001, 0.0), "rectangle", {}, Options(2e-4, 1)};
    r.options.controller.open_loop = true;
    r.options.period_steps = 2;
    out.push_back(r);
  }
  const Eigen::Vector2d c = DefaultTrajectoryCenter();
  const std::vector<Eigen::Vector2d> own_via = {c + Eigen::Vector2d(0.004, 0.0), c + Eigen::Vector2d(0.0, 0.003),
                                                c + Eigen::Vector2d(-0.004, 0.0)};
  const v1::Model own = StiffShortCatheter();
  {
    Rig r{"stiff_short_via_points", own, Shifted(own, 0.0005, 0.0005), "", own_via, Options(1.5e-4, 1)};
    r.options.controller.gain = 0.6;
    r.options.seed = 3;
    out.push_back(r);
  }
  // The task-space law (`cathplan track --task-space`), from the start and settled.
  {
    Rig r{"paper_circle_task_space", paper, Shifted(paper, 0.0012, -0.0007), "circle", {}, Options(2e-4, 1)};
    r.options.controller.task_space = true;
    r.options.seed = 4;
    out.push_back(r);
  }
  {
    Rig r{"stiff_short_task_space_hold_force", own, Shifted(own, -0.0004, 0.0006), "", own_via, Options(1e-4, 2)};
    r.options.controller.task_space = true;
    r.options.controller.hold_force = true;
    r.options.seed = 9;
    out.push_back(r);
  }
  // The README's flags of the tables on a catheter 15 % softer, and on the own catheter's
  // tilted plane.
  {
    v1::Model soft = paper;
    ScaleStiffness(&soft, 0.85);
    Rig r{"paper_circle_softer_settled", paper, soft, "circle", {}, SettledTaskSpace(2e-4, 1)};
    out.push_back(r);
  }
  {
    v1::Model tilted = own;
    const Model m = Validated(own);
    MovePlane(&tilted, 0.0, 3.0 * M_PI / 180, m.chart->origin + c[0] * m.chart->e1 + c[1] * m.chart->e2);
    Rig r{"stiff_short_tilted_settled", own, tilted, "rhomboid", {}, SettledTaskSpace(1.5e-4, 1)};
    r.options.seed = 5;
    out.push_back(r);
  }
  return out;
}

std::vector<Eigen::Vector2d> PathOf(const Rig& r) {
  if (r.trajectory.empty()) return r.via;
  return Trajectory(r.trajectory, DefaultTrajectoryCenter(), kDefaultTrajectorySize, 2.0 * r.options.controller.plan.step);
}

// The TrackOpen of a rig, as a client would write it (the model inline).
v1::TrackOpen OpenOf(const Rig& r) {
  v1::TrackOpen open;
  v1::PlanRequest* plan = open.mutable_plan();
  *plan->mutable_model() = r.nominal;
  const TrackingOptions& c = r.options.controller;
  plan->set_step(c.plan.step);
  if (r.trajectory.empty()) {
    for (const Eigen::Vector2d& y : r.via) {
      v1::Point2* p = plan->add_via_points();
      p->set_y1(y[0]);
      p->set_y2(y[1]);
    }
  } else {
    open.set_trajectory(r.trajectory);
  }
  open.set_gain(c.gain);
  open.set_delay(static_cast<uint32_t>(c.delay));
  open.set_measurement_noise(c.measurement_noise);
  open.set_open_loop(c.open_loop);
  open.set_horizon(static_cast<uint32_t>(c.horizon));
  open.set_task_space(c.task_space);
  open.set_hold_force(c.hold_force);
  open.set_estimate_jacobian(c.estimate_jacobian);
  open.set_along_share(c.along_share);
  open.set_bias_walk_per_motion(c.bias_walk_per_motion);
  if (r.options.settle) {  // the positioning simulated on the plant, as `cathplan track --settle-oracle`
    *open.mutable_settle()->mutable_plant() = r.truth;
    open.mutable_settle()->set_iterations(static_cast<uint32_t>(r.options.settle_iterations));
  }
  return open;
}

struct ServedRun {
  grpc::Status status;
  v1::TrackStarted started;
  std::vector<v1::TrackCommand> commands;
  std::vector<VectorXd> currents;
  std::vector<Vec3> true_tips;
  std::vector<double> errors;
  double rms = 0.0, max = 0.0;
};

// RunTrack's experiment with the controller served: the plant, the noise and the delay
// here; a measurement out and a command back at every step.
ServedRun RunServed(client::Client& c, const Rig& r) {
  ServedRun run;
  const Model truth = Validated(r.truth);
  TrackSession session;
  run.status = session.Open(c, OpenOf(r), &run.started);
  if (!run.status.ok() || run.started.status() != v1::STATUS_OK) return run;
  const v1::TrackStarted& st = run.started;
  QuasistaticPlant plant(truth);
  VectorXd u0 = ToVector(st.start_currents());
  std::string why;
  EXPECT_TRUE(plant.Start(u0, &why)) << why;
  SurfaceChart chart;
  chart.origin = Vec3(st.chart_origin(0), st.chart_origin(1), st.chart_origin(2));
  chart.e1 = Vec3(st.chart_e1(0), st.chart_e1(1), st.chart_e1(2));
  chart.e2 = Vec3(st.chart_e2(0), st.chart_e2(1), st.chart_e2(2));
  std::vector<Eigen::Vector2d> via;
  for (const v1::Point2& p : st.via_points()) via.emplace_back(p.y1(), p.y2());
  PortableNormal normal(r.options.seed);
  auto record = [&](const VectorXd& u) {
    run.currents.push_back(u);
    run.true_tips.push_back(plant.state().tip);
    run.errors.push_back(DistanceToPolyline(via, plant.SurfaceCoordinates(chart)));
  };
  record(u0);
  const int delay = r.options.controller.delay;
  const int base = static_cast<int>(st.settle_steps());  // the run's first path step when settled
  v1::TrackPhase phase = st.phase();
  for (int k = 0; k < static_cast<int>(st.num_steps()); ++k) {
    std::vector<double> tip;
    if (phase == v1::TRACK_PHASE_SETTLE_POSITIONING) {  // a fresh image: the tip now
      const Vec3 measured = plant.state().tip + normal.Next3(r.options.noise);
      tip = {measured[0], measured[1], measured[2]};
    } else if (phase == v1::TRACK_PHASE_RUN) {
      EXPECT_GE(k, base);
      const Vec3 measured = run.true_tips[std::max(base, k - delay)] + normal.Next3(r.options.noise);
      if ((k - base) % r.options.period_steps == 0) tip = {measured[0], measured[1], measured[2]};
    } else {
      EXPECT_EQ(phase, v1::TRACK_PHASE_SETTLE_APPROACH);  // the approach: no image needed
    }
    v1::TrackCommand command;
    run.status = session.Step(tip, &command, 0.048 * k);
    if (!run.status.ok()) return run;
    EXPECT_EQ(command.status(), v1::STATUS_OK) << command.message();
    EXPECT_EQ(command.phase(), phase);
    phase = command.next_phase();
    EXPECT_EQ(session.next_phase(), phase);
    EXPECT_EQ(session.steps_sent(), k + 1);
    EXPECT_EQ(command.step(), static_cast<uint32_t>(k + 1));
    EXPECT_EQ(command.done(), k + 1 == static_cast<int>(st.num_steps()));
    EXPECT_DOUBLE_EQ(command.timestamp(), 0.048 * k);
    const VectorXd u = ToVector(command.currents());
    EXPECT_TRUE(plant.Step(u, &why)) << why;
    record(u);
    run.commands.push_back(command);
  }
  run.status = session.Finish();
  double sum2 = 0.0;
  int count = 0;
  for (size_t s = std::max(0, st.first_path_step()); s < run.errors.size(); ++s) {
    sum2 += run.errors[s] * run.errors[s];
    run.max = std::max(run.max, run.errors[s]);
    ++count;
  }
  run.rms = count ? std::sqrt(sum2 / count) : 0.0;
  return run;
}

class ServedTrackTest : public ::testing::TestWithParam<int> {};

TEST_P(ServedTrackTest, TheServedLoopIsCathplanTracksBitForBit) {
  const Rig r = Rigs()[GetParam()];
  TestServer t;
  ASSERT_TRUE(t.server);
  const ServedRun served = RunServed(*t.client, r);
  ASSERT_TRUE(served.status.ok()) << r.name << ": " << served.status.error_message();
  ASSERT_EQ(served.started.status(), v1::STATUS_OK) << r.name << ": " << served.started.message();

  const Model nominal = Validated(r.nominal), truth = Validated(r.truth);
  const TrackResult local = RunTrack(nominal, truth, VectorXd::Zero(nominal.num_currents()), PathOf(r), r.options);
  ASSERT_TRUE(local.is_success()) << r.name << ": " << local.message;
  ASSERT_EQ(served.currents.size(), local.steps.size()) << r.name;
  EXPECT_EQ(served.started.num_steps() + 1, local.steps.size());
  EXPECT_EQ(served.started.first_path_step(), local.first_path_step);
  for (size_t k = 0; k < local.steps.size(); ++k) {
    ASSERT_EQ(served.currents[k], local.steps[k].currents) << r.name << " step " << k;
    ASSERT_EQ(served.true_tips[k], local.steps[k].true_tip) << r.name << " step " << k;
    EXPECT_EQ(served.errors[k], local.steps[k].error) << r.name << " step " << k;
    if (k > 0) {
      const v1::TrackCommand& c = served.commands[k - 1];
      EXPECT_EQ(Eigen::Vector2d(c.desired().y1(), c.desired().y2()), local.steps[k].desired) << k;
      EXPECT_EQ(Eigen::Vector2d(c.bias().y1(), c.bias().y2()), local.steps[k].bias) << k;
      EXPECT_EQ(c.on_path() ? static_cast<int>(c.via_index()) : -1, local.steps[k].via_index) << k;
    }
  }
  EXPECT_EQ(served.rms, local.rms_error) << r.name;
  if (r.options.settle) {  // the settle ran, served: its steps count in no error
    EXPECT_GT(served.started.settle_steps(), static_cast<uint32_t>(r.options.settle_iterations)) << r.name;
    EXPECT_EQ(served.started.first_path_step(), static_cast<int>(served.started.settle_steps())) << r.name;
  }
  EXPECT_EQ(served.max, local.max_error) << r.name;
  // A test that can fail: the runs are not trivial (the loop acts, the path is long).
  EXPECT_GT(local.steps.size(), 20u);
  EXPECT_GT(served.rms, 0.0);
  std::printf("%s: %zu steps, rms %.4f mm, max %.4f mm (served = local)\n", r.name.c_str(), local.steps.size(),
              1e3 * served.rms, 1e3 * served.max);
  EXPECT_EQ(t.server->track_sessions(), 0);
}

INSTANTIATE_TEST_SUITE_P(SetUps, ServedTrackTest, ::testing::Range(0, static_cast<int>(Rigs().size())),
                         [](const ::testing::TestParamInfo<int>& p) { return Rigs()[p.param].name; });

// Waits (a bounded while) for the server to drop its sessions.
bool SessionsReach(const server::Server& s, int count) {
  const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(20);
  while (s.track_sessions() != count && std::chrono::steady_clock::now() < until) {
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  return s.track_sessions() == count;
}

std::vector<double> SomeTip() { return {-0.025, 0.018, 0.0}; }

TEST(ServedTrack, ACancelledADisconnectedAnEarlyEndedOrATimedOutSessionIsFreed) {
  TestServer t;
  ASSERT_TRUE(t.server);
  v1::TrackStarted started;
  v1::TrackCommand command;
  // Cancelled mid-run.
  {
    TrackSession session;
    ASSERT_TRUE(session.Open(*t.client, CircleOpen(), &started).ok());
    ASSERT_GT(started.num_steps(), 10u);
    for (int k = 0; k < 5; ++k) ASSERT_TRUE(session.Step(SomeTip(), &command).ok());
    EXPECT_EQ(t.server->track_sessions(), 1);
    session.Cancel();
    EXPECT_TRUE(SessionsReach(*t.server, 0));
  }
  // Disconnected: the client's channel goes away with the session open.
  {
    auto other = client::Client::Connect(t.server->address());
    auto session = std::make_unique<TrackSession>();
    ASSERT_TRUE(session->Open(*other, CircleOpen(), &started).ok());
    ASSERT_TRUE(session->Step(SomeTip(), &command).ok());
    EXPECT_EQ(t.server->track_sessions(), 1);
    session.reset();
    other.reset();
    EXPECT_TRUE(SessionsReach(*t.server, 0));
  }
  // Ended early by the client (half-close): an OK stream.
  {
    TrackSession session;
    ASSERT_TRUE(session.Open(*t.client, CircleOpen(), &started).ok());
    ASSERT_TRUE(session.Step(SomeTip(), &command).ok());
    ASSERT_TRUE(session.Step(std::vector<double>(), &command).ok());  // no measurement this step
    EXPECT_EQ(command.step(), 2u);
    EXPECT_FALSE(command.done());
    const grpc::Status s = session.Finish();
    EXPECT_TRUE(s.ok()) << s.error_message();
    EXPECT_TRUE(SessionsReach(*t.server, 0));
  }
  // Idle past the client's deadline.
  {
    TrackSession session;
    client::CallOptions o;
    o.timeout = std::chrono::milliseconds(1500);
    ASSERT_TRUE(session.Open(*t.client, CircleOpen(), &started, o).ok());
    EXPECT_EQ(t.server->track_sessions(), 1);
    std::this_thread::sleep_for(std::chrono::milliseconds(1600));
    const grpc::Status s = session.Step(SomeTip(), &command);
    EXPECT_EQ(s.error_code(), grpc::StatusCode::DEADLINE_EXCEEDED) << s.error_message();
    EXPECT_TRUE(SessionsReach(*t.server, 0));
  }
  EXPECT_TRUE(SessionsReach(*t.server, 0));
  EXPECT_EQ(t.server->in_flight(), 0);
}

// The settled task-space session of the README's tables on the held bundled catheter.
v1::TrackOpen SettledCircleOpen() {
  v1::TrackOpen open = CircleOpen();
  open.set_task_space(true);
  open.set_estimate_jacobian(true);
  open.set_along_share(1.0);
  open.mutable_settle()->set_plant_id("paper-catheter");
  open.mutable_settle()->set_iterations(5);
  return open;
}

TEST(ServedTrack, ATaskSpaceSessionEndedInItsSettleOrOnItsPathIsFreed) {
  TestServer t;
  ASSERT_TRUE(t.server);
  v1::TrackStarted started;
  v1::TrackCommand command;
  // The phases as announced, then cancelled in each of them.
  for (int stop_after : {1, -1, 3}) {  // in the approach, in the positioning (-1: its 2nd step), on the path
    auto other = client::Client::Connect(t.server->address());
    auto session = std::make_unique<TrackSession>();
    ASSERT_TRUE(session->Open(*other, SettledCircleOpen(), &started).ok());
    ASSERT_EQ(started.status(), v1::STATUS_OK) << started.message();
    const int settle = static_cast<int>(started.settle_steps());
    ASSERT_GT(settle, 5);
    EXPECT_EQ(started.first_path_step(), settle);
    EXPECT_EQ(started.phase(), v1::TRACK_PHASE_SETTLE_APPROACH);
    const int steps = stop_after == 1 ? 1 : stop_after == -1 ? settle - 3 : settle + stop_after;
    v1::TrackPhase phase = started.phase();
    for (int k = 0; k < steps; ++k) {
      ASSERT_TRUE(session->Step(phase == v1::TRACK_PHASE_SETTLE_APPROACH ? std::vector<double>() : SomeTip(), &command).ok());
      ASSERT_EQ(command.status(), v1::STATUS_OK) << command.message();
      EXPECT_EQ(command.phase(), phase);
      const v1::TrackPhase want = k + 1 < settle - 5 ? v1::TRACK_PHASE_SETTLE_APPROACH
                                  : k + 1 < settle   ? v1::TRACK_PHASE_SETTLE_POSITIONING
                                                     : v1::TRACK_PHASE_RUN;
      EXPECT_EQ(command.next_phase(), want) << k;
      phase = command.next_phase();
    }
    EXPECT_EQ(t.server->track_sessions(), 1);
    if (stop_after == 3) {
      session.reset();  // dropped with its channel
      other.reset();
    } else {
      session->Cancel();
    }
    EXPECT_TRUE(SessionsReach(*t.server, 0)) << stop_after;
  }
  // A positioning step without a measurement: INVALID_ARGUMENT, the session freed.
  TrackSession session;
  ASSERT_TRUE(session.Open(*t.client, SettledCircleOpen(), &started).ok());
  const int approach = static_cast<int>(started.settle_steps()) - 5;
  for (int k = 0; k < approach; ++k) ASSERT_TRUE(session.Step(std::vector<double>(), &command).ok());
  const grpc::Status s = session.Step(std::vector<double>(), &command);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(s.error_message().find("measurement.tip is required at step " + std::to_string(approach)), std::string::npos)
      << s.error_message();
  EXPECT_TRUE(SessionsReach(*t.server, 0));
  EXPECT_EQ(t.server->in_flight(), 0);
}

TEST(ServedTrack, BadMessagesEndTheStreamWithInvalidArgumentNamingTheField) {
  TestServer t;
  ASSERT_TRUE(t.server);
  const v1::Model paper = PaperCatheterProto();
  v1::Model free_model = paper;
  free_model.clear_surface();
  struct Case {
    std::string name;
    std::function<void(v1::TrackOpen*)> edit;
    grpc::StatusCode code;
    std::string words;
  };
  const std::vector<Case> opens = {
      {"no plan", [](v1::TrackOpen* o) { o->clear_plan(); }, grpc::StatusCode::INVALID_ARGUMENT, "open.plan is required"},
      {"unknown model", [](v1::TrackOpen* o) { o->mutable_plan()->set_model_id("nope"); }, grpc::StatusCode::NOT_FOUND,
       "'nope'"},
      {"both models", [&](v1::TrackOpen* o) { *o->mutable_plan()->mutable_model() = paper; },
       grpc::StatusCode::INVALID_ARGUMENT, "open.plan: give either model or model_id"},
      {"no surface", [&](v1::TrackOpen* o) {
         o->mutable_plan()->clear_model_id();
         *o->mutable_plan()->mutable_model() = free_model;
       }, grpc::StatusCode::INVALID_ARGUMENT, "needs a surface with a chart"},
      {"gain", [](v1::TrackOpen* o) { o->set_gain(2.0); }, grpc::StatusCode::INVALID_ARGUMENT, "open.gain must lie in [0, 1.5]"},
      {"delay", [](v1::TrackOpen* o) { o->set_delay(5000); }, grpc::StatusCode::INVALID_ARGUMENT, "open.delay = 5000"},
      {"noise", [](v1::TrackOpen* o) { o->set_measurement_noise(-1.0); }, grpc::StatusCode::INVALID_ARGUMENT,
       "open.measurement_noise"},
      {"along", [](v1::TrackOpen* o) { o->set_along_share(NAN); }, grpc::StatusCode::INVALID_ARGUMENT, "open.along_share"},
      {"horizon", [](v1::TrackOpen* o) { o->set_horizon(101); }, grpc::StatusCode::INVALID_ARGUMENT, "open.horizon = 101"},
      {"iterations", [](v1::TrackOpen* o) { o->set_horizon_iterations(20000); }, grpc::StatusCode::INVALID_ARGUMENT,
       "open.horizon_iterations = 20000"},
      {"trajectory", [](v1::TrackOpen* o) { o->set_trajectory("square"); }, grpc::StatusCode::INVALID_ARGUMENT,
       "open.trajectory 'square' is not one of"},
      {"size", [](v1::TrackOpen* o) { o->set_size(-1.0); }, grpc::StatusCode::INVALID_ARGUMENT, "open.size"},
      {"huge path", [](v1::TrackOpen* o) { o->set_size(1e3); }, grpc::StatusCode::INVALID_ARGUMENT, "--max-via-points"},
      {"both paths", [](v1::TrackOpen* o) { o->mutable_plan()->add_via_points(); }, grpc::StatusCode::INVALID_ARGUMENT,
       "give open.trajectory or open.plan.via_points, not both"},
      {"no path", [](v1::TrackOpen* o) { o->clear_trajectory(); }, grpc::StatusCode::INVALID_ARGUMENT,
       "open.plan.via_points must not be empty"},
      {"bad via", [](v1::TrackOpen* o) {
         o->clear_trajectory();
         o->mutable_plan()->add_via_points()->set_y1(INFINITY);
       }, grpc::StatusCode::INVALID_ARGUMENT, "open.plan.via_points[0] must be finite"},
      {"start currents", [](v1::TrackOpen* o) { o->mutable_plan()->add_start_currents(0.1); },
       grpc::StatusCode::INVALID_ARGUMENT, "open.plan.start_currents must have exactly 6"},
      {"step", [](v1::TrackOpen* o) { o->mutable_plan()->set_step(-1.0); }, grpc::StatusCode::INVALID_ARGUMENT,
       "open.plan.step must be"},
      {"max steps", [](v1::TrackOpen* o) { o->mutable_plan()->set_max_steps(1000000); }, grpc::StatusCode::INVALID_ARGUMENT,
       "open.plan.max_steps = 1000000 is more than this server's limit"},
      {"force policy", [](v1::TrackOpen* o) { o->mutable_plan()->set_force_policy(static_cast<v1::ForcePolicy>(42)); },
       grpc::StatusCode::INVALID_ARGUMENT, "open.plan.force_policy 42"},
      // The task-space law's and the settle's fields.
      {"hold force alone", [](v1::TrackOpen* o) { o->set_hold_force(true); }, grpc::StatusCode::INVALID_ARGUMENT,
       "open.hold_force needs open.task_space"},
      {"task space horizon", [](v1::TrackOpen* o) {
         o->set_task_space(true);
         o->set_horizon(3);
       }, grpc::StatusCode::INVALID_ARGUMENT, "open.task_space is a one-step law: open.horizon must be 0"},
      {"press margin", [](v1::TrackOpen* o) { o->set_press_margin(-1e-3); }, grpc::StatusCode::INVALID_ARGUMENT,
       "open.press_margin must be a finite number >= 0"},
      {"press margin nan", [](v1::TrackOpen* o) { o->set_press_margin(NAN); }, grpc::StatusCode::INVALID_ARGUMENT,
       "open.press_margin"},
      {"settle law", [](v1::TrackOpen* o) { o->mutable_settle()->set_plant_id("paper-catheter"); },
       grpc::StatusCode::INVALID_ARGUMENT, "open.settle needs open.task_space or open.open_loop"},
      {"settle iterations", [](v1::TrackOpen* o) {
         o->set_task_space(true);
         o->mutable_settle()->set_plant_id("paper-catheter");
         o->mutable_settle()->set_iterations(5000);
       }, grpc::StatusCode::INVALID_ARGUMENT, "open.settle.iterations = 5000 must be at most 1000"},
      {"settle iterations open loop", [](v1::TrackOpen* o) {
         o->set_open_loop(true);
         o->mutable_settle()->set_plant_id("paper-catheter");
         o->mutable_settle()->set_iterations(2);
       }, grpc::StatusCode::INVALID_ARGUMENT, "open.settle.iterations needs open.task_space"},
      {"settle nothing", [](v1::TrackOpen* o) {
         o->set_task_space(true);
         o->mutable_settle();
       }, grpc::StatusCode::INVALID_ARGUMENT, "open.settle needs currents"},
      {"settle both", [](v1::TrackOpen* o) {
         o->set_task_space(true);
         o->mutable_settle()->set_plant_id("paper-catheter");
         o->mutable_settle()->add_currents(0.0);
       }, grpc::StatusCode::INVALID_ARGUMENT, "open.settle: give currents (the plant already positioned) or plant"},
      {"settle plant twice", [&](v1::TrackOpen* o) {
         o->set_task_space(true);
         o->mutable_settle()->set_plant_id("paper-catheter");
         *o->mutable_settle()->mutable_plant() = paper;
       }, grpc::StatusCode::INVALID_ARGUMENT, "open.settle: give plant or plant_id, not both"},
      {"settle currents", [](v1::TrackOpen* o) {
         o->set_task_space(true);
         o->mutable_settle()->add_currents(0.1);
       }, grpc::StatusCode::INVALID_ARGUMENT, "open.settle.currents must have exactly 6"},
      {"settle currents nan", [](v1::TrackOpen* o) {
         o->set_task_space(true);
         for (int i = 0; i < 6; ++i) o->mutable_settle()->add_currents(i == 2 ? NAN : 0.0);
       }, grpc::StatusCode::INVALID_ARGUMENT, "open.settle.currents[2] must be a finite number"},
      {"settle unknown plant", [](v1::TrackOpen* o) {
         o->set_task_space(true);
         o->mutable_settle()->set_plant_id("nope");
       }, grpc::StatusCode::NOT_FOUND, "'nope'"},
      {"settle plant without surface", [&](v1::TrackOpen* o) {
         o->set_task_space(true);
         *o->mutable_settle()->mutable_plant() = free_model;
       }, grpc::StatusCode::INVALID_ARGUMENT, "open.settle.plant: the plant has no surface"},
      {"settle plant invalid", [&](v1::TrackOpen* o) {
         o->set_task_space(true);
         v1::Model bad = paper;
         bad.mutable_links(0)->set_length(-1.0);
         *o->mutable_settle()->mutable_plant() = bad;
       }, grpc::StatusCode::INVALID_ARGUMENT, "open.settle.plant: model"},
  };
  for (const Case& c : opens) {
    v1::TrackOpen open = CircleOpen();
    c.edit(&open);
    TrackSession session;
    v1::TrackStarted started;
    const grpc::Status s = session.Open(*t.client, open, &started);
    EXPECT_EQ(s.error_code(), c.code) << c.name << ": " << s.error_message();
    EXPECT_NE(s.error_message().find(c.words), std::string::npos) << c.name << ": " << s.error_message();
    EXPECT_TRUE(session.done());
  }
  // After a good open: bad measurements.
  const std::vector<std::pair<std::function<void(v1::TrackRequest*)>, std::string>> steps = {
      {[](v1::TrackRequest* r) { r->mutable_measurement()->add_tip(0.0); }, "measurement.tip must have exactly 3"},
      {[](v1::TrackRequest* r) {
         for (double x : {0.0, std::nan(""), 0.0}) r->mutable_measurement()->add_tip(x);
       }, "measurement.tip[1] must be a finite number"},
      {[](v1::TrackRequest* r) { r->mutable_measurement()->set_step(5); }, "measurement.step = 5, but the session's next step is 0"},
      {[](v1::TrackRequest* r) { r->mutable_measurement()->set_timestamp(NAN); }, "measurement.timestamp"},
      {[](v1::TrackRequest* r) { *r->mutable_open() = CircleOpen(); }, "open: this stream's session is open already"},
      {[](v1::TrackRequest* r) { r->clear_request(); }, "request is not set"},
  };
  for (const auto& [edit, words] : steps) {
    grpc::ClientContext context;
    t.client->Configure(&context);
    auto stream = t.client->stub().Track(&context);
    v1::TrackRequest request;
    *request.mutable_open() = CircleOpen();
    v1::TrackReply reply;
    ASSERT_TRUE(stream->Write(request) && stream->Read(&reply));
    ASSERT_TRUE(reply.has_started());
    request.Clear();
    edit(&request);
    stream->Write(request);
    EXPECT_FALSE(stream->Read(&reply)) << words;
    stream->WritesDone();
    const grpc::Status s = stream->Finish();
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << words << ": " << s.error_message();
    EXPECT_NE(s.error_message().find(words), std::string::npos) << s.error_message();
  }
  // A measurement first, and nothing at all.
  for (bool send : {true, false}) {
    grpc::ClientContext context;
    t.client->Configure(&context);
    auto stream = t.client->stub().Track(&context);
    v1::TrackRequest request;
    request.mutable_measurement()->add_tip(0.0);
    if (send) stream->Write(request);
    stream->WritesDone();
    v1::TrackReply reply;
    EXPECT_FALSE(stream->Read(&reply));
    const grpc::Status s = stream->Finish();
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
    EXPECT_NE(s.error_message().find(send ? "the first message must be open" : "before its first message"),
              std::string::npos) << s.error_message();
  }
  EXPECT_TRUE(SessionsReach(*t.server, 0));
  // The server still serves, and a session after all that runs.
  TrackSession session;
  v1::TrackStarted started;
  ASSERT_TRUE(session.Open(*t.client, CircleOpen(), &started).ok());
  v1::TrackCommand command;
  EXPECT_TRUE(session.Step(SomeTip(), &command).ok());
  EXPECT_EQ(command.status(), v1::STATUS_OK);
}

TEST(ServedTrack, TheServersDeadlineStopsASessionsPlan) {
  server::ServerOptions o = TestOptions();
  // The circle's plan at sigma 0.5 mm (about 200 steps) takes about 8 ms on a quiet machine
  // (2 ms at the default sigma: too close to a deadline of a few).
  o.default_deadline_seconds = 0.002;
  TestServer t(o);
  ASSERT_TRUE(t.server);
  TrackSession session;
  v1::TrackStarted started;
  v1::TrackOpen open = CircleOpen();
  open.mutable_plan()->set_step(5e-4);
  const grpc::Status s = session.Open(*t.client, open, &started);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::DEADLINE_EXCEEDED) << s.error_message();
  EXPECT_NE(s.error_message().find("passed during the track session's nominal plan"), std::string::npos)
      << s.error_message();
  EXPECT_TRUE(SessionsReach(*t.server, 0));
}

TEST(ServedTrack, APlanThatFailsIsAnOkStreamWhoseStartSaysWhy) {
  TestServer t;
  ASSERT_TRUE(t.server);
  v1::TrackOpen open = CircleOpen();
  open.mutable_plan()->set_max_steps(3);  // the approach alone takes more
  TrackSession session;
  v1::TrackStarted started;
  const grpc::Status s = session.Open(*t.client, open, &started);
  EXPECT_TRUE(s.ok()) << s.error_message();
  EXPECT_NE(started.status(), v1::STATUS_OK);
  EXPECT_FALSE(started.message().empty());
  EXPECT_TRUE(session.done());
  // The library says the same.
  const Model nominal = Validated(PaperCatheterProto());
  TrackingOptions o;
  o.plan.max_steps = 3;
  TrackingController reference;
  std::string why;
  Status status;
  EXPECT_FALSE(reference.Start(nominal, VectorXd::Zero(6), Trajectory("circle", DefaultTrajectoryCenter(),
                                                                      kDefaultTrajectorySize, 2 * o.plan.step),
                               o, &why, &status));
  EXPECT_EQ(started.status(), ToProto(status));
  EXPECT_EQ(started.message(), why);
  EXPECT_TRUE(SessionsReach(*t.server, 0));
}

TEST(ServedTrack, AnOpenSessionCountsAgainstItsTokensRequestsInFlight) {
  const std::string dir = ::testing::TempDir() + "/cathplan-track-tokens";
  std::filesystem::create_directories(dir);
  const std::string token = "track-query-token-0123456789";
  std::ofstream(dir + "/tokens") << "tracker query " << token << "\n";
  server::ServerOptions o = TestOptions();
  o.token_file = dir + "/tokens";
  o.token_max_in_flight = 1;
  TestServer t(o);
  ASSERT_TRUE(t.server);
  client::ConnectOptions co;
  co.token = token;
  std::string error;
  auto c = client::Client::Connect(t.server->address(), co, &error);
  ASSERT_TRUE(c) << error;
  TrackSession session;
  v1::TrackStarted started;
  ASSERT_TRUE(session.Open(*c, CircleOpen(), &started).ok());
  v1::Equilibrium eq;
  grpc::Status s = c->Equilibrium(client::ModelRef::Id("paper-catheter"), PressedCurrents(), &eq);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << s.error_message();
  EXPECT_NE(s.error_message().find("token 'tracker' has 1 requests in flight"), std::string::npos) << s.error_message();
  TrackSession second;
  s = second.Open(*c, CircleOpen(), &started);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << s.error_message();
  // Without a token: refused before any session opens.
  auto anonymous = client::Client::Connect(t.server->address());
  TrackSession refused;
  s = refused.Open(*anonymous, CircleOpen(), &started);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::UNAUTHENTICATED) << s.error_message();
  EXPECT_EQ(t.server->track_sessions(), 1);
  v1::TrackCommand command;
  EXPECT_TRUE(session.Step(SomeTip(), &command).ok());
  EXPECT_TRUE(session.Finish().ok());
  EXPECT_TRUE(SessionsReach(*t.server, 0));
  // The slot came back.
  const auto until = std::chrono::steady_clock::now() + std::chrono::seconds(20);
  do {
    s = c->Equilibrium(client::ModelRef::Id("paper-catheter"), PressedCurrents(), &eq);
  } while (!s.ok() && std::chrono::steady_clock::now() < until);
  EXPECT_TRUE(s.ok()) << s.error_message();
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace cathplan::testing
