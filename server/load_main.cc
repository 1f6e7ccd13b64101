// cathplan_load: the server's load benchmark on loopback. Equilibrium queries a second and
// p50 / p99 latency with 1, 2 and 8 client threads, single (warm and cold) and batched.
//
//   cathplan_load [--server HOST:PORT [--tls-ca ... --token-file ...]] [--seconds 2]
//                 [--threads 1,2,8] [--batch 1000] [--workloads warm,cold,batch] [--repeat 3]
//                 [--security plain,tls,mtls]
//
// Without --server it starts a server in this process on an ephemeral loopback port
// (request logging off), so that client and server share the machine's cores, as they
// would on one host; --security starts one such server for each of: plain (no TLS, no
// tokens), tokens (tokens on plaintext), tls (TLS and tokens), mtls (mutual TLS and tokens), with certificates and
// tokens from scripts/make-certs.sh, and measures each row on each in turn (interleaved
// within every repeat), with the ratio of each to plain's requests/s. Each client thread has its own connection and walks the bundled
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
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <thread>

#include <sys/resource.h>

#include <CLI/CLI.hpp>
#include <grpcpp/grpcpp.h>

#include "clients/cpp/client.h"
#include "clients/cpp/connect_flags.h"
#include "server/server.h"

namespace cathplan {
namespace {

using Clock = std::chrono::steady_clock;

struct Result {
  double queries_per_second = 0;    // requests answered a second
  double equilibria_per_second = 0;
  double p50_ms = 0, p99_ms = 0;
  long requests = 0, errors = 0;
  // CPU time of the whole process (client and server threads) per request (µs): what a
  // request costs, less sensitive than the rate to other work on the machine.
  double cpu_us_per_request = 0;
};

double ProcessCpuSeconds() {
  struct rusage u {};
  ::getrusage(RUSAGE_SELF, &u);
  return static_cast<double>(u.ru_utime.tv_sec + u.ru_stime.tv_sec) +
         1e-6 * static_cast<double>(u.ru_utime.tv_usec + u.ru_stime.tv_usec);
}

// The path of currents: the catheter pressed by 0.3 A, circling slowly (A).
std::vector<double> Currents(long k, double phase) {
  const double t = 0.002 * static_cast<double>(k) + phase;
  return {0.3 + 0.03 * std::sin(t), 0.03 * std::cos(t), 0.0, 0.3 + 0.02 * std::sin(1.3 * t), 0.0, 0.0};
}

// A server to load, and how to reach it.
struct Target {
  std::string name;  // plain, tls, mtls, or "server"
  std::string address;
  client::ConnectOptions options;
  std::unique_ptr<server::Server> in_process;
};

std::unique_ptr<client::Client> Connect(const Target& target) {
  std::shared_ptr<grpc::ChannelCredentials> credentials;
  grpc::ChannelArguments args;
  std::string error;
  if (!client::Client::ChannelSetup(target.options, &credentials, &args, &error)) {
    std::fprintf(stderr, "cathplan_load: %s\n", error.c_str());
    std::exit(2);
  }
  args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);  // a connection of its own
  return std::make_unique<client::Client>(grpc::CreateCustomChannel(target.address, credentials, args),
                                          target.options.token);
}

// One in-process server of a --security mode; the certificates and tokens in `pki`.
bool StartTarget(const std::string& mode, const std::string& pki, Target* t, std::string* error) {
  server::ServerOptions options;
  options.listen = "127.0.0.1:0";
  options.log_requests = false;
  t->name = mode;
  if (mode != "plain") {
    options.token_file = pki + "/tokens";
    if (!client::ReadTokenFile(pki + "/query.token", &t->options.token, error)) return false;
  }
  if (mode == "tls" || mode == "mtls") {
    options.tls_cert = pki + "/server.pem";
    options.tls_key = pki + "/server.key";
    t->options.tls_ca = pki + "/ca.pem";
  }
  if (mode == "mtls") {
    options.tls_client_ca = pki + "/ca.pem";
    t->options.tls_cert = pki + "/client.pem";
    t->options.tls_key = pki + "/client.key";
  }
  t->in_process = server::Server::Start(options, error);
  if (!t->in_process) return false;
  t->address = t->in_process->address();
  return true;
}

double Percentile(std::vector<double>& v, double q) {
  if (v.empty()) return 0.0;
  const size_t i = std::min(v.size() - 1, static_cast<size_t>(q * static_cast<double>(v.size())));
  std::nth_element(v.begin(), v.begin() + static_cast<long>(i), v.end());
  return v[i];
}

Result Run(const Target& target, const std::string& workload, int threads, double seconds, int batch) {
  std::vector<std::vector<double>> latencies(threads);
  std::vector<long> errors(threads, 0), equilibria(threads, 0);
  std::atomic<bool> go{false}, stop{false};
  std::atomic<int> ready{0};
  std::vector<std::thread> pool;
  for (int k = 0; k < threads; ++k) {
    pool.emplace_back([&, k] {
      auto c = Connect(target);
      if (!c->WaitForConnected(std::chrono::seconds(5))) ++errors[k];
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
  const double cpu0 = ProcessCpuSeconds();
  go = true;
  std::this_thread::sleep_for(std::chrono::duration<double>(seconds));
  stop = true;
  for (std::thread& t : pool) t.join();
  const double elapsed = std::chrono::duration<double>(Clock::now() - t0).count();
  const double cpu = ProcessCpuSeconds() - cpu0;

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
  r.cpu_us_per_request = all.empty() ? 0.0 : 1e6 * cpu / static_cast<double>(all.size());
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
  std::string server_address;
  double seconds = 2.0;
  std::vector<int> thread_counts = {1, 2, 8};
  std::vector<std::string> workloads = {"warm", "cold", "batch"};
  std::vector<std::string> security = {"plain"};
  int batch = 1000, repeat = 1;
  client::ConnectFlags connect;
  app.add_option("--server", server_address, "host:port of a running server; none: start one in this process");
  client::AddConnectFlags(&app, &connect);
  app.add_option("--seconds", seconds, "measuring time of each run (s)")->capture_default_str()->check(CLI::PositiveNumber);
  app.add_option("--threads", thread_counts, "client thread counts")->delimiter(',')->check(CLI::Range(1, 256));
  app.add_option("--workloads", workloads, "warm, cold, batch")->delimiter(',')->check(CLI::IsMember({"warm", "cold", "batch"}));
  app.add_option("--batch", batch, "current vectors per EquilibriumBatch")->capture_default_str()->check(CLI::Range(1, 10000));
  app.add_option("--repeat", repeat, "runs of each row; the table shows medians")->capture_default_str()->check(CLI::Range(1, 99));
  app.add_option("--security", security, "in-process servers to compare: plain, tokens (plaintext + tokens), tls (TLS + tokens), "
                 "mtls (mutual TLS + tokens)")
      ->delimiter(',')->check(CLI::IsMember({"plain", "tokens", "tls", "mtls"}))->excludes("--server");
  CLI11_PARSE(app, argc, argv);

  std::vector<Target> targets;
  std::string error, pki_dir;
  if (!server_address.empty()) {
    Target t;
    t.name = "server";
    t.address = server_address;
    if (!connect.Resolve(&error)) {
      std::cerr << "cathplan_load: " << error << "\n";
      return 2;
    }
    t.options = connect.options;
    targets.push_back(std::move(t));
  } else {
    std::string pki;
    if (std::find(security.begin(), security.end(), "plain") == security.end() || security.size() > 1) {
      char dir[] = "/tmp/cathplan-load-XXXXXX";
      if (::mkdtemp(dir) == nullptr) {
        std::cerr << "cathplan_load: cannot make a temporary directory\n";
        return 2;
      }
      pki = dir;
      const std::string command = "bash '" CATHPLAN_MAKE_CERTS "' '" + pki + "' 2>/dev/null";
      if (std::system(command.c_str()) != 0) {
        std::cerr << "cathplan_load: " << command << " failed (is openssl installed?)\n";
        return 2;
      }
    }
    for (const std::string& mode : security) {
      Target t;
      if (!StartTarget(mode, pki, &t, &error)) {
        std::cerr << "cathplan_load: " << mode << ": " << error << "\n";
        return 2;
      }
      targets.push_back(std::move(t));
    }
    pki_dir = pki;
  }
  for (const Target& t : targets) {
    std::fprintf(stderr, "cathplan_load: %s: %s, %.1f s a run, %d run(s) a row, %u hardware threads\n", t.name.c_str(),
                 t.address.c_str(), seconds, repeat, std::thread::hardware_concurrency());
  }
  const bool compare = targets.size() > 1;
  std::printf("| workload | client threads |%s requests/s | equilibria/s | p50 (ms) | p99 (ms) | CPU µs/request | errors |%s\n",
              compare ? " security |" : "", compare ? " requests/s vs plain | CPU vs plain |" : "");
  std::printf("|---|---|%s---|---|---|---|---|---|%s\n", compare ? "---|" : "", compare ? "---|---|" : "");
  long total_errors = 0;
  for (const std::string& workload : workloads) {
    for (int threads : thread_counts) {
      const size_t n = targets.size();
      std::vector<std::vector<double>> qps(n), eqps(n), p50(n), p99(n), cpu(n);
      std::vector<long> errors(n, 0);
      for (int i = 0; i < repeat; ++i) {
        for (size_t k = 0; k < n; ++k) {  // interleaved: each mode sees the same machine load
          const Result r = Run(targets[k], workload, threads, seconds, batch);
          qps[k].push_back(r.queries_per_second);
          eqps[k].push_back(r.equilibria_per_second);
          p50[k].push_back(r.p50_ms);
          p99[k].push_back(r.p99_ms);
          cpu[k].push_back(r.cpu_us_per_request);
          errors[k] += r.errors;
        }
      }
      double plain_qps = 0.0, plain_cpu = 0.0;
      for (size_t k = 0; k < n; ++k) {
        if (targets[k].name == "plain") {
          plain_qps = Median(qps[k]);
          plain_cpu = Median(cpu[k]);
        }
      }
      for (size_t k = 0; k < n; ++k) {
        total_errors += errors[k];
        const std::string name = workload == "batch" ? "batch of " + std::to_string(batch) : workload + " single";
        std::string security_column, ratio_column;
        if (compare) {
          security_column = " " + targets[k].name + " |";
          char ratio[64] = " - | - |";
          if (plain_qps > 0.0 && plain_cpu > 0.0) {
            std::snprintf(ratio, sizeof ratio, " %.2f | %.2f |", Median(qps[k]) / plain_qps, Median(cpu[k]) / plain_cpu);
          }
          ratio_column = ratio;
        }
        std::printf("| %s | %d |%s %.0f | %.0f | %.3f | %.3f | %.1f | %ld |%s\n", name.c_str(), threads,
                    security_column.c_str(), Median(qps[k]), Median(eqps[k]), Median(p50[k]), Median(p99[k]),
                    Median(cpu[k]), errors[k], ratio_column.c_str());
      }
      std::fflush(stdout);
    }
  }
  if (!pki_dir.empty()) {
    std::error_code ec;
    std::filesystem::remove_all(pki_dir, ec);
  }
  return total_errors == 0 ? 0 : 1;
}
