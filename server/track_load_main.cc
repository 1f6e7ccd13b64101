// cathplan_track_load: the Track RPC's time per control step on loopback (README § Closed-loop
// tracking, the served loop). Sessions of `cathplan track paper-catheter --plant SHIFTED
// --trajectory T` (the plant shifted rigidly by (1.2, -0.7) mm, noise 0.2 mm, delay 1) run
// against a server in this process (or --server), each with the plant simulated in its
// client thread (tracking/plant.h), so that the round trip measured is the server's alone:
// from writing a measurement to reading its command. With --sessions 1,2,4 that many run at
// once, each running --each sessions in turn. Prints p50 / p99 of the round trip and of the server's own time in the controller
// (TrackCommand.update_seconds + nominal_seconds), a Markdown table, medians of --repeat runs.
//
//   cathplan_track_load [--server HOST:PORT [--token-file ...]] [--sessions 1,2,4]
//                       [--trajectory circle] [--each 5] [--repeat 3] [--task-space [--settle]]
//
// Only the path's control steps are timed (TrackCommand.phase RUN), not a settle's.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <thread>

#include <CLI/CLI.hpp>

#include "clients/cpp/connect_flags.h"
#include "clients/cpp/track_session.h"
#include "model/model_io.h"
#include "server/server.h"
#include "solver/proto_conversions.h"
#include "tracking/track.h"

namespace cathplan {
namespace {

using Clock = std::chrono::steady_clock;

double Percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  const size_t i = std::min(v.size() - 1, static_cast<size_t>(q * static_cast<double>(v.size())));
  std::nth_element(v.begin(), v.begin() + static_cast<long>(i), v.end());
  return v[i];
}

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0.0 : v[v.size() / 2];
}

struct SessionTimes {
  std::vector<double> round_trip_us, server_us;
  int errors = 0;
  int steps = 0;
};

// One session to its end, the plant here.
void RunSession(client::Client& c, const v1::TrackOpen& open, const Model& truth, uint64_t seed, SessionTimes* out) {
  client::TrackSession session;
  v1::TrackStarted started;
  if (!session.Open(c, open, &started).ok() || started.status() != v1::STATUS_OK) {
    ++out->errors;
    return;
  }
  QuasistaticPlant plant(truth);
  std::string why;
  if (!plant.Start(ToVector(started.start_currents()), &why)) {
    ++out->errors;
    return;
  }
  PortableNormal normal(seed);
  std::vector<Vec3> tips = {plant.state().tip};
  const int delay = static_cast<int>(open.delay());
  const int base = static_cast<int>(started.settle_steps());
  v1::TrackPhase phase = started.phase();
  for (int k = 0; k < static_cast<int>(started.num_steps()); ++k) {
    // The settle's approach needs no image, its positioning a fresh one, the run a delayed one.
    const Vec3 m = (phase == v1::TRACK_PHASE_SETTLE_POSITIONING ? tips.back() : tips[std::max(base, k - delay)]) +
                   normal.Next3(2e-4);
    std::vector<double> tip;
    if (phase != v1::TRACK_PHASE_SETTLE_APPROACH) tip = {m[0], m[1], m[2]};
    v1::TrackCommand command;
    const auto t0 = Clock::now();
    const grpc::Status s = session.Step(tip, &command);
    const double us = std::chrono::duration<double, std::micro>(Clock::now() - t0).count();
    if (!s.ok() || command.status() != v1::STATUS_OK || !plant.Step(ToVector(command.currents()), &why)) {
      ++out->errors;
      session.Cancel();
      return;
    }
    if (command.phase() == v1::TRACK_PHASE_RUN) {  // the control steps of the path
      out->round_trip_us.push_back(us);
      out->server_us.push_back(1e6 * (command.update_seconds() + command.nominal_seconds()));
    }
    phase = command.next_phase();
    tips.push_back(plant.state().tip);
    ++out->steps;
  }
  if (!session.Finish().ok()) ++out->errors;
}

}  // namespace
}  // namespace cathplan

int main(int argc, char** argv) {
  using namespace cathplan;
  CLI::App app{"cathplan_track_load: the Track RPC's time per control step on loopback"};
  std::string server_address, trajectory = "circle";
  bool task_space = false, settle = false;
  std::vector<int> sessions = {1, 2, 4};
  int repeat = 3, each = 5;
  client::ConnectFlags connect;
  app.add_option("--server", server_address, "host:port of a running server; none: start one in this process");
  client::AddConnectFlags(&app, &connect);
  app.add_option("--sessions", sessions, "sessions at once")->delimiter(',')->check(CLI::Range(1, 64));
  app.add_option("--trajectory", trajectory, "circle|rectangle|rhomboid")->capture_default_str()
      ->check(CLI::IsMember({"circle", "rectangle", "rhomboid"}));
  app.add_option("--each", each, "sessions each client thread runs in turn, a run")->capture_default_str()->check(CLI::Range(1, 1000));
  app.add_option("--repeat", repeat, "runs of each row; the table shows medians")->capture_default_str()->check(CLI::Range(1, 99));
  app.add_flag("--task-space", task_space, "the task-space law (`cathplan track --task-space`)");
  app.add_flag("--settle", settle,
               "with --task-space: the README tables' settled run (--settle-oracle --settle-iterations 5 --along-share 1 "
               "--estimate-jacobian --bias-walk-per-motion 0.1), the positioning simulated on the plant");
  CLI11_PARSE(app, argc, argv);
  if (settle && !task_space) {
    std::cerr << "cathplan_track_load: --settle needs --task-space\n";
    return 2;
  }

  std::string error;
  std::unique_ptr<server::Server> in_process;
  client::ConnectOptions options;
  if (server_address.empty()) {
    server::ServerOptions o;
    o.listen = "127.0.0.1:0";
    o.log_requests = false;
    in_process = server::Server::Start(o, &error);
    if (!in_process) {
      std::cerr << "cathplan_track_load: " << error << "\n";
      return 2;
    }
    server_address = in_process->address();
  } else {
    if (!connect.Resolve(&error)) {
      std::cerr << "cathplan_track_load: " << error << "\n";
      return 2;
    }
    options = connect.options;
  }
  v1::Model nominal_proto, truth_proto;
  Model nominal, truth;
  if (!ParseModelJson(BundledModelJson("paper-catheter"), &nominal_proto, &nominal, &error)) {
    std::cerr << "cathplan_track_load: " << error << "\n";
    return 2;
  }
  truth_proto = nominal_proto;
  const Vec3 t = 0.0012 * nominal.chart->e1 - 0.0007 * nominal.chart->e2;
  auto shift = [&](google::protobuf::RepeatedField<double>* f) {
    if (f->empty()) f->Resize(3, 0.0);
    for (int i = 0; i < 3; ++i) f->Set(i, f->Get(i) + t[i]);
  };
  shift(truth_proto.mutable_base()->mutable_position());
  shift(truth_proto.mutable_surface()->mutable_plane()->mutable_point());
  if (!ModelFromProto(truth_proto, &truth, &error)) {
    std::cerr << "cathplan_track_load: the shifted plant: " << error << "\n";
    return 2;
  }
  v1::TrackOpen open;
  open.mutable_plan()->set_model_id("paper-catheter");
  open.set_trajectory(trajectory);
  open.set_delay(1);
  open.set_measurement_noise(2e-4);
  open.set_task_space(task_space);
  if (settle) {
    open.set_estimate_jacobian(true);
    open.set_along_share(1.0);
    open.set_bias_walk_per_motion(0.1);
    *open.mutable_settle()->mutable_plant() = truth_proto;
    open.mutable_settle()->set_iterations(5);
  }

  std::fprintf(stderr, "cathplan_track_load: %s, %s%s, %d run(s) a row, %u hardware threads\n", server_address.c_str(),
               trajectory.c_str(), settle ? ", task space, settled" : task_space ? ", task space" : "", repeat,
               std::thread::hardware_concurrency());
  std::printf("| sessions at once | control steps a client thread | round trip p50 (µs) | p99 (µs) | server's controller p50 (µs) | p99 (µs) | errors |\n");
  std::printf("|---|---|---|---|---|---|---|\n");
  int total_errors = 0;
  for (int n : sessions) {
    std::vector<double> rt50, rt99, sv50, sv99;
    int errors = 0, steps = 0;
    for (int r = 0; r < repeat; ++r) {
      std::vector<SessionTimes> times(n);
      std::vector<std::thread> pool;
      for (int k = 0; k < n; ++k) {
        pool.emplace_back([&, k] {
          std::string e;
          auto c = client::Client::Connect(server_address, options, &e);
          if (!c) {
            ++times[k].errors;
            return;
          }
          for (int i = 0; i < each; ++i) RunSession(*c, open, truth, 1 + k + 64 * i, &times[k]);
        });
      }
      for (std::thread& th : pool) th.join();
      std::vector<double> rt, sv;
      for (const SessionTimes& s : times) {
        rt.insert(rt.end(), s.round_trip_us.begin(), s.round_trip_us.end());
        sv.insert(sv.end(), s.server_us.begin(), s.server_us.end());
        errors += s.errors;
        steps = std::max(steps, s.steps);
      }
      rt50.push_back(Percentile(rt, 0.5));
      rt99.push_back(Percentile(rt, 0.99));
      sv50.push_back(Percentile(sv, 0.5));
      sv99.push_back(Percentile(sv, 0.99));
    }
    std::printf("| %d | %d | %.0f | %.0f | %.0f | %.0f | %d |\n", n, steps, Median(rt50), Median(rt99), Median(sv50),
                Median(sv99), errors);
    std::fflush(stdout);
    total_errors += errors;
  }
  return total_errors == 0 ? 0 : 1;
}
