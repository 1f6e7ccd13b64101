// Many parallel clients with mixed requests: every answer identical to the single-threaded
// one. scripts/sanitize.sh runs this under ThreadSanitizer and AddressSanitizer.
//
// CATHPLAN_CONCURRENCY_ROUNDS (default 3): rounds of the whole request mix per thread.
#include <cstdlib>
#include <random>
#include <thread>

#include "tests/server/server_fixture.h"

namespace cathplan::testing {
namespace {

using client::ModelRef;

constexpr int kThreads = 8;

// An answer as comparable bytes: the status code and message, then the answer with its
// wall-clock fields cleared.
template <typename Message>
std::string Canonical(const grpc::Status& status, Message answer) {
  ClearTimes(&answer);
  return std::to_string(status.error_code()) + ":" + status.error_message() + ":" + answer.SerializeAsString();
}

std::string Canonical(const grpc::Status& status, const std::string& text) {
  return std::to_string(status.error_code()) + ":" + status.error_message() + ":" + text;
}

using Request = std::function<std::string(client::Client&)>;

std::vector<Request> MixedRequests() {
  std::vector<Request> requests;
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> current(-0.3, 0.3);
  auto random_currents = [&] {
    std::vector<double> u(6);
    for (double& x : u) x = current(rng);
    return u;
  };
  // Equilibria on the Newton path, by id and inline, warm-started too.
  for (int i = 0; i < 16; ++i) {
    const std::vector<double> u = random_currents();
    requests.push_back([u](client::Client& c) {
      v1::Equilibrium out;
      const grpc::Status s = c.Equilibrium(ModelRef::Id("paper-catheter"), u, &out);
      return Canonical(s, out);
    });
  }
  for (int i = 0; i < 3; ++i) {
    const std::vector<double> u = random_currents();
    requests.push_back([u](client::Client& c) {
      v1::Equilibrium out;
      const grpc::Status s = c.Equilibrium(ModelRef::Inline(RichProto(6)), u, &out);
      return Canonical(s, out);
    });
  }
  // The other backends: Ipopt holds its process-wide mutex, NLopt does not need one.
  // (Not Ipopt with L-BFGS: 200 ms a solve here, all of it under that mutex.)
  for (v1::Solver solver : {v1::SOLVER_IPOPT, v1::SOLVER_IPOPT, v1::SOLVER_NLOPT}) {
    const std::vector<double> u = random_currents();
    requests.push_back([u, solver](client::Client& c) {
      v1::Equilibrium out;
      const grpc::Status s = c.Equilibrium(EquilibriumRequestFor("paper-catheter", u, solver), &out);
      return Canonical(s, out);
    });
  }
  for (int i = 0; i < 4; ++i) {
    const std::vector<double> u = random_currents();
    requests.push_back([u](client::Client& c) {
      v1::Jacobians out;
      const grpc::Status s = c.Jacobian(ModelRef::Id("paper-catheter"), u, &out);
      return Canonical(s, out);
    });
  }
  for (bool warm : {false, true}) {
    v1::EquilibriumBatchRequest request;
    request.set_model_id("paper-catheter");
    request.set_warm_start(warm);
    for (int i = 0; i < 20; ++i) {
      auto* u = request.add_currents();
      for (double x : {0.2 + 0.005 * i, 0.001 * i, 0.0, 0.25, 0.0, 0.0}) u->add_values(x);
    }
    requests.push_back([request](client::Client& c) {
      v1::EquilibriumBatch out;
      const grpc::Status s = c.EquilibriumBatch(request, &out);
      return Canonical(s, out);
    });
  }
  requests.push_back([](client::Client& c) {
    v1::Plan out;
    const grpc::Status s = c.Plan(CirclePlanRequest(), &out);
    return Canonical(s, out);
  });
  for (int n : {3, 4, 5}) {
    requests.push_back([n](client::Client& c) {
      std::string id;
      grpc::Status s = c.PutModel(RichProto(n), &id);
      if (!s.ok()) return Canonical(s, id);
      v1::Model model;
      s = c.GetModel(id, &model);
      return Canonical(s, id + model.SerializeAsString());
    });
  }
  // Bad requests in the mix.
  requests.push_back([](client::Client& c) {
    v1::Equilibrium out;
    const grpc::Status s = c.Equilibrium(ModelRef::Id("paper-catheter"), {1, 2}, &out);
    return Canonical(s, out);
  });
  requests.push_back([](client::Client& c) {
    v1::Equilibrium out;
    const grpc::Status s = c.Equilibrium(ModelRef::Id("missing"), {}, &out);
    return Canonical(s, out);
  });
  return requests;
}

TEST(ServerConcurrency, ParallelMixedRequestsGetTheSingleThreadedAnswers) {
  const char* env = std::getenv("CATHPLAN_CONCURRENCY_ROUNDS");
  const int rounds = env ? std::max(1, std::atoi(env)) : 3;
  TestServer t;
  const std::vector<Request> requests = MixedRequests();

  std::vector<std::string> expected;
  for (const Request& r : requests) expected.push_back(r(*t.client));
  EXPECT_EQ(expected[0].substr(0, 2), "0:");

  std::vector<int> mismatches(kThreads, 0), done(kThreads, 0);
  std::vector<std::thread> threads;
  for (int k = 0; k < kThreads; ++k) {
    threads.emplace_back([&, k] {
      // Each thread its own channel, and its own order of the mix.
      auto c = client::Client::Connect(t.server->address());
      std::vector<size_t> order(requests.size());
      for (size_t i = 0; i < order.size(); ++i) order[i] = i;
      std::mt19937 rng(100 + k);
      for (int round = 0; round < rounds; ++round) {
        std::shuffle(order.begin(), order.end(), rng);
        for (size_t i : order) {
          if (requests[i](*c) != expected[i]) ++mismatches[k];
          ++done[k];
        }
      }
    });
  }
  for (std::thread& th : threads) th.join();
  for (int k = 0; k < kThreads; ++k) {
    EXPECT_EQ(mismatches[k], 0) << "thread " << k;
    EXPECT_EQ(done[k], rounds * static_cast<int>(requests.size()));
  }
  EXPECT_EQ(t.server->in_flight(), 0);
}

}  // namespace
}  // namespace cathplan::testing
