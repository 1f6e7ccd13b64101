// cathplan_load: the server's load benchmark on loopback. Equilibrium queries a second and
// p50 / p99 latency with 1, 2 and 8 client threads, single (warm and cold) and batched.
//
//   cathplan_load [--server HOST:PORT] [--seconds 2] [--threads 1,2,8] [--batch 1000]
//                 [--workloads warm,cold,batch] [--repeat 3]
//
// Without --server it starts a server in this process on an ephemeral loopback port
// (request logging off), so that client and server share the machine's cores, as they
// would on one host. Each client thread has its own connection and walks the bundled
// catheter, pressed onto its plane, along a smooth path of currents:
//   warm:  one Equilibrium a request, started from the previous answer's theta;
//   cold:  one Equilibrium a request from the straight catheter;
//   batch: one EquilibriumBatch of --batch current vectors a request, warm-started in
//          sequence on the server.
// Every answer is checked (STATUS_OK); a table in Markdown goes to stdout. With --repeat,
// each row is the median of the runs.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <thread>

#include <CLI/CLI.hpp>
#include <grpcpp/grpcpp.h>

#include "clients/cpp/client.h"
#include "server/server.h"

namespace cathplan {
namespace {

using Clock = std::chrono::steady_clock;

struct Result {
  double queries_per_second = 0;    // requests answered a second
  double equilibria_per_second = 0;
  double p50_ms = 0, p99_ms = 0;
  long requests = 0, errors = 0;
};

// The path of currents: the catheter pressed by 0.3 A, circling slowly (A).
std::vector<double> Currents(long k, double phase) {
  const double t = 0.002 * static_cast<double>(k) + phase;
  return {0.3 + 0.03 * std::sin(t), 0.03 * std::cos(t), 0.0, 0.3 + 0.02 * std::sin(1.3 * t), 0.0, 0.0};
}

std::unique_ptr<client::Client> Connect(const std::string& target) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(client::kDefaultMaxMessageBytes);
  args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);  // a connection of its own
  return std::make_unique<client::Client>(grpc::CreateCustomChannel(target, grpc::InsecureChannelCredentials(), args));
}

double Percentile(std::vector<double>& v, double q) {
  if (v.empty()) return 0.0;
  const size_t i = std::min(v.size() - 1, static_cast<size_t>(q * static_cast<double>(v.size())));
  std::nth_element(v.begin(), v.begin() + static_cast<long>(i), v.end());
  return v[i];
}

Result Run(const std::string& target, const std::string& workload, int threads, double seconds, int batch) {
  std::vector<std::vector<double>> latencies(threads);
  std::vector<long> errors(threads, 0), equilibria(threads, 0);
  std::atomic<bool> go{false}, stop{false};
  std::atomic<int> ready{0};
  std::vector<std::thread> pool;
  for (int k = 0; k < threads; ++k) {
    pool.emplace_back([&, k] {
      auto c = Connect(target);
      c->WaitForConnected(std::chrono::seconds(5));
      const double phase = 0.7 * k;
      long step = 0;
      v1::EquilibriumRequest request;
      request.set_model_id("paper-catheter");
      v1::Equilibrium answer;
      // The first warm start.
      for (double u : Currents(step, phase)) request.add_currents(u);
      if (!c->Equilibrium(request, &answer).ok()) ++errors[k];
      ++ready;
      while (!go) std::this_thread::yield();
      while (!stop.load(std::memory_order_relaxed)) {
        ++step;
        const auto t0 = Clock::now();
        bool ok = false;
        if (workload == "batch") {
          v1::EquilibriumBatchRequest b;
          b.set_model_id("paper-catheter");
          b.set_warm_start(true);
          for (int i = 0; i < batch; ++i) {
            auto* u = b.add_currents();
            for (double x : Currents(step * batch + i, phase)) u->add_values(x);
          }
          v1::EquilibriumBatch out;
          ok = c->EquilibriumBatch(b, &out).ok() && out.results_size() == batch;
          for (const auto& e : out.results()) ok = ok && e.status() == v1::STATUS_OK;
          if (ok) equilibria[k] += batch;
        } else {
          request.clear_currents();
          for (double u : Currents(step, phase)) request.add_currents(u);
          request.clear_start_theta();
          if (workload == "warm" && answer.status() == v1::STATUS_OK) *request.mutable_start_theta() = answer.theta();
          ok = c->Equilibrium(request, &answer).ok() && answer.status() == v1::STATUS_OK;
          if (ok) ++equilibria[k];
        }
        latencies[k].push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
        if (!ok) ++errors[k];
      }
    });
  }
  while (ready < threads) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  const auto t0 = Clock::now();
  go = true;
  std::this_thread::sleep_for(std::chrono::duration<double>(seconds));
  stop = true;
  for (std::thread& t : pool) t.join();
  const double elapsed = std::chrono::duration<double>(Clock::now() - t0).count();

  Result r;
  std::vector<double> all;
  long eq = 0;
  for (int k = 0; k < threads; ++k) {
    all.insert(all.end(), latencies[k].begin(), latencies[k].end());
    r.errors += errors[k];
    eq += equilibria[k];
  }
  r.requests = static_cast<long>(all.size());
  r.queries_per_second = static_cast<double>(all.size()) / elapsed;
  r.equilibria_per_second = static_cast<double>(eq) / elapsed;
  r.p50_ms = Percentile(all, 0.50);
  r.p99_ms = Percentile(all, 0.99);
  return r;
}

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

}  // namespace
}  // namespace cathplan

int main(int argc, char** argv) {
  using namespace cathplan;
  CLI::App app{"cathplan_load: equilibrium queries/s and latency against a cathplan server on loopback"};
  std::string target;
  double seconds = 2.0;
  std::vector<int> thread_counts = {1, 2, 8};
  std::vector<std::string> workloads = {"warm", "cold", "batch"};
  int batch = 1000, repeat = 1;
  app.add_option("--server", target, "host:port of a running server; none: start one in this process");
  app.add_option("--seconds", seconds, "measuring time of each run (s)")->capture_default_str()->check(CLI::PositiveNumber);
  app.add_option("--threads", thread_counts, "client thread counts")->delimiter(',')->check(CLI::Range(1, 256));
  app.add_option("--workloads", workloads, "warm, cold, batch")->delimiter(',')->check(CLI::IsMember({"warm", "cold", "batch"}));
  app.add_option("--batch", batch, "current vectors per EquilibriumBatch")->capture_default_str()->check(CLI::Range(1, 10000));
  app.add_option("--repeat", repeat, "runs of each row; the table shows medians")->capture_default_str()->check(CLI::Range(1, 99));
  CLI11_PARSE(app, argc, argv);

  std::unique_ptr<server::Server> in_process;
  if (target.empty()) {
    server::ServerOptions options;
    options.listen = "127.0.0.1:0";
    options.log_requests = false;
    std::string error;
    in_process = server::Server::Start(options, &error);
    if (!in_process) {
      std::cerr << "cathplan_load: " << error << "\n";
      return 2;
    }
    target = in_process->address();
  }
  std::fprintf(stderr, "cathplan_load: %s, %.1f s a run, %d run(s) a row, %u hardware threads\n",
               target.c_str(), seconds, repeat, std::thread::hardware_concurrency());
  std::printf("| workload | client threads | requests/s | equilibria/s | p50 (ms) | p99 (ms) | errors |\n");
  std::printf("|---|---|---|---|---|---|---|\n");
  long total_errors = 0;
  for (const std::string& workload : workloads) {
    for (int threads : thread_counts) {
      std::vector<double> qps, eqps, p50, p99;
      long errors = 0;
      for (int i = 0; i < repeat; ++i) {
        const Result r = Run(target, workload, threads, seconds, batch);
        qps.push_back(r.queries_per_second);
        eqps.push_back(r.equilibria_per_second);
        p50.push_back(r.p50_ms);
        p99.push_back(r.p99_ms);
        errors += r.errors;
      }
      total_errors += errors;
      const std::string name = workload == "batch" ? "batch of " + std::to_string(batch) : workload + " single";
      std::printf("| %s | %d | %.0f | %.0f | %.3f | %.3f | %ld |\n", name.c_str(), threads, Median(qps),
                  Median(eqps), Median(p50), Median(p99), errors);
      std::fflush(stdout);
    }
  }
  return total_errors == 0 ? 0 : 1;
}
