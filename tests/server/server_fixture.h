// Shared pieces of the server's end-to-end tests: a server in-process on an ephemeral
// loopback port with a client connected to it, the requests the tests send, and the
// comparisons "the same answer as the library".
#pragma once

#include <cmath>
#include <cstdlib>
#include <memory>
#include <string>

#include <gtest/gtest.h>

#include "clients/cpp/client.h"
#include "planner/planner.h"
#include "server/server.h"
#include "tests/fixtures.h"

namespace cathplan::testing {

/// Loopback, ephemeral port; request logging only when CATHPLAN_SERVER_LOG is set.
inline server::ServerOptions TestOptions() {
  server::ServerOptions o;
  o.listen = "127.0.0.1:0";
  o.log_requests = std::getenv("CATHPLAN_SERVER_LOG") != nullptr;
  return o;
}

struct TestServer {
  explicit TestServer(const server::ServerOptions& options = TestOptions()) {
    std::string error;
    server = server::Server::Start(options, &error);
    if (!server) {
      ADD_FAILURE() << "the server did not start: " << error;
      return;
    }
    client = client::Client::Connect(server->address());
  }
  std::unique_ptr<server::Server> server;
  std::unique_ptr<client::Client> client;
};

// PaperCatheterProto(): tests/fixtures.h.

/// The contact case of the README's main job, and a free one.
inline std::vector<double> PressedCurrents() { return {0.05, -0.05, 0, 0.05, -0.05, 0.02}; }  // on the plane
inline std::vector<double> FreeCurrents() { return {0.05, 0.02, 0, 0.05, 0.02, 0}; }  // above it

inline v1::EquilibriumRequest EquilibriumRequestFor(const std::string& model_id, const std::vector<double>& u,
                                                    v1::Solver solver = v1::SOLVER_UNSPECIFIED) {
  v1::EquilibriumRequest r;
  r.set_model_id(model_id);
  for (double x : u) r.add_currents(x);
  r.set_solver(solver);
  return r;
}

/// The paper's circle, as `cathplan plan paper-catheter --trajectory circle` makes it.
inline v1::PlanRequest CirclePlanRequest(const std::string& model_id = "paper-catheter") {
  v1::PlanRequest r;
  r.set_model_id(model_id);
  for (const Eigen::Vector2d& y :
       Trajectory("circle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 2.0 * PlanOptions{}.step)) {
    v1::Point2* p = r.add_via_points();
    p->set_y1(y[0]);
    p->set_y2(y[1]);
  }
  return r;
}

/// The first message of a Track session on the paper's circle (the held bundled model).
inline v1::TrackOpen CircleOpen() {
  v1::TrackOpen open;
  open.mutable_plan()->set_model_id("paper-catheter");
  open.set_trajectory("circle");
  return open;
}

/// Wall-clock fields differ from run to run: zero them before comparing answers.
inline void ClearTimes(v1::Equilibrium* e) { e->set_solve_seconds(0.0); }
inline void ClearTimes(v1::Jacobians* j) { ClearTimes(j->mutable_equilibrium()); }
inline void ClearTimes(v1::Plan* p) { p->set_solve_seconds(0.0); }
inline void ClearTimes(v1::EquilibriumBatch* b) {
  for (auto& e : *b->mutable_results()) ClearTimes(&e);
}

/// Equal messages once the times are cleared (bit for bit: the same code on the same input).
template <typename Message>
::testing::AssertionResult SameAnswer(Message a, Message b) {
  ClearTimes(&a);
  ClearTimes(&b);
  if (a.SerializeAsString() == b.SerializeAsString()) return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure() << "answers differ:\n" << a.ShortDebugString().substr(0, 2000)
                                       << "\nvs\n" << b.ShortDebugString().substr(0, 2000);
}

/// |a - b| <= tol elementwise, and the same length.
inline ::testing::AssertionResult Near(const google::protobuf::RepeatedField<double>& a,
                                       const google::protobuf::RepeatedField<double>& b, double tol) {
  if (a.size() != b.size()) {
    return ::testing::AssertionFailure() << "sizes " << a.size() << " and " << b.size();
  }
  for (int i = 0; i < a.size(); ++i) {
    if (!(std::abs(a[i] - b[i]) <= tol)) {
      return ::testing::AssertionFailure() << "[" << i << "]: " << a[i] << " vs " << b[i] << " (tolerance " << tol << ")";
    }
  }
  return ::testing::AssertionSuccess();
}

}  // namespace cathplan::testing
