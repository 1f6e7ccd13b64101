// cathplan_load: the server's load benchmark on loopback. Equilibrium queries a second and
// p50 / p99 latency with 1, 2 and 8 client threads, single (warm and cold) and batched.
//
//   cathplan_load [--server HOST:PORT [--tls-ca ... --token-file ...]] [--seconds 2]
//                 [--threads 1,2,8] [--batch 1000] [--workloads warm,cold,batch] [--repeat 3]
//                 [--security plain,tokens,tls,mtls] [--slice 0.1]
//
// Without --server it starts a server in this process on an ephemeral loopback port
// (request logging off), so that client and server share the machine's cores, as they
// would on one host; --security starts one such server for each of: plain (no TLS, no
// tokens), tokens (tokens on plaintext), tls (TLS and tokens), mtls (mutual TLS and
// tokens), with certificates and tokens from scripts/make-certs.sh, and measures each row
// on all of them in one interleaved run (Run: turns of --slice seconds, --seconds each),
// with the ratio of each to plain's requests/s and CPU. Each client thread has its own
// connection (made, with its TLS handshake, before the measuring starts) and walks the
// bundled catheter, pressed onto its plane, along a smooth path of currents:
// Every answer is checked (STATUS_OK); a table in Markdown goes to stdout. With --repeat,
// each row is the median of the runs.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <mutex>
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
  // Context switches of the process per request (voluntary: a thread that blocked, each a
  // wake-up to wait for; involuntary: preempted), the other count that load cannot blur.
  double switches_per_request = 0;
};

struct ProcessUsage {
  double cpu_seconds = 0;  // user and system, every thread
  long switches = 0;       // voluntary and involuntary context switches
};

ProcessUsage Usage() {
  struct rusage u {};
  ::getrusage(RUSAGE_SELF, &u);
  return {static_cast<double>(u.ru_utime.tv_sec + u.ru_stime.tv_sec) +
              1e-6 * static_cast<double>(u.ru_utime.tv_usec + u.ru_stime.tv_usec),
          u.ru_nvcsw + u.ru_nivcsw};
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
  // "...-interceptor": every call through the access interceptor (the cost it has).
  const std::string suffix = "-interceptor";
  std::string base = mode;
  if (base.size() > suffix.size() && base.compare(base.size() - suffix.size(), suffix.size(), suffix) == 0) {
    base.erase(base.size() - suffix.size());
    options.access_by_interceptor = true;
  }
  if (mode != "plain") {
    options.token_file = pki + "/tokens";
    if (!client::ReadTokenFile(pki + "/query.token", &t->options.token, error)) return false;
  }
  if (base == "tls" || base == "mtls") {
    options.tls_cert = pki + "/server.pem";
    options.tls_key = pki + "/server.key";
    t->options.tls_ca = pki + "/ca.pem";
  }
  if (base == "mtls") {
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

// One request of a workload on `c` (step `step` of the thread's path); the equilibria it
// answered, or -1 for an error.
long Request(client::Client* c, const std::string& workload, int batch, long step, double phase,
             v1::EquilibriumRequest* request, v1::Equilibrium* answer) {
  if (workload == "batch") {
    v1::EquilibriumBatchRequest b;
    b.set_model_id("paper-catheter");
    b.set_warm_start(true);
    for (int i = 0; i < batch; ++i) {
      auto* u = b.add_currents();
      for (double x : Currents(step * batch + i, phase)) u->add_values(x);
    }
    v1::EquilibriumBatch out;
    bool ok = c->EquilibriumBatch(b, &out).ok() && out.results_size() == batch;
    for (const auto& e : out.results()) ok = ok && e.status() == v1::STATUS_OK;
    return ok ? batch : -1;
  }
  request->clear_currents();
  for (double u : Currents(step, phase)) request->add_currents(u);
  request->clear_start_theta();
  if (workload == "warm" && answer->status() == v1::STATUS_OK) *request->mutable_start_theta() = answer->theta();
  return c->Equilibrium(*request, answer).ok() && answer->status() == v1::STATUS_OK ? 1 : -1;
}

// One run of every target, interleaved: each target's client threads connect and make a
// first request, then the targets take turns in slices of `slice` seconds (the order of a
// round rotating from round to round) until each has had `seconds`. A slow minute of the
// machine (other work starting or stopping) so falls on every target alike, where runs of
// one target after another would give it to one of them. A target's rate is its requests
// over the time its threads were running (each thread from seeing its turn to the end of
// its last request of the slice); its CPU and context switches are the process's during
// its slices.
std::vector<Result> Run(const std::vector<Target>& targets, const std::string& workload, int threads,
                        double seconds, int batch, double slice) {
  const int n = static_cast<int>(targets.size());
  struct Worker {
    std::vector<double> latencies;
    long errors = 0, equilibria = 0;
    double busy_seconds = 0;  // time in its turns
  };
  std::vector<std::vector<Worker>> workers(n, std::vector<Worker>(threads));
  std::mutex mu;
  std::condition_variable turn_cv, parked_cv;
  std::atomic<int> active{-1};  // the target whose turn it is; written under mu
  bool quit = false;            // under mu
  int running = 0, ready = 0;   // under mu
  std::vector<std::thread> pool;
  for (int t = 0; t < n; ++t) {
    for (int k = 0; k < threads; ++k) {
      pool.emplace_back([&, t, k] {
        Worker& w = workers[t][k];
        auto c = Connect(targets[t]);
        if (!c->WaitForConnected(std::chrono::seconds(5))) ++w.errors;
        const double phase = 0.7 * k;
        long step = 0;
        v1::EquilibriumRequest request;
        request.set_model_id("paper-catheter");
        v1::Equilibrium answer;
        if (Request(c.get(), "cold", batch, step, phase, &request, &answer) < 0) ++w.errors;  // the first warm start
        {
          std::lock_guard<std::mutex> lock(mu);
          ++ready;
        }
        parked_cv.notify_all();
        for (;;) {
          {
            std::unique_lock<std::mutex> lock(mu);
            turn_cv.wait(lock, [&] { return quit || active.load() == t; });
            if (quit) return;
            ++running;
          }
          const auto start = Clock::now();
          while (active.load(std::memory_order_relaxed) == t) {
            const auto t0 = Clock::now();
            const long answered = Request(c.get(), workload, batch, ++step, phase, &request, &answer);
            w.latencies.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
            if (answered < 0) ++w.errors;
            else w.equilibria += answered;
          }
          w.busy_seconds += std::chrono::duration<double>(Clock::now() - start).count();
          {
            std::lock_guard<std::mutex> lock(mu);
            --running;
          }
          parked_cv.notify_all();
        }
      });
    }
  }
  {
    std::unique_lock<std::mutex> lock(mu);
    parked_cv.wait(lock, [&] { return ready == n * threads; });
  }
  std::vector<double> cpu(n, 0.0);
  std::vector<long> switches(n, 0);
  const int rounds = std::max(1, static_cast<int>(std::lround(seconds / slice)));
  for (int round = 0; round < rounds; ++round) {
    for (int j = 0; j < n; ++j) {
      const int t = (j + round) % n;
      const ProcessUsage u0 = Usage();
      {
        std::lock_guard<std::mutex> lock(mu);
        active = t;
      }
      turn_cv.notify_all();
      std::this_thread::sleep_for(std::chrono::duration<double>(seconds / rounds));
      {
        std::unique_lock<std::mutex> lock(mu);
        active = -1;
        parked_cv.wait(lock, [&] { return running == 0; });
      }
      const ProcessUsage u1 = Usage();
      cpu[t] += u1.cpu_seconds - u0.cpu_seconds;
      switches[t] += u1.switches - u0.switches;
    }
  }
  {
    std::lock_guard<std::mutex> lock(mu);
    quit = true;
  }
  turn_cv.notify_all();
  for (std::thread& th : pool) th.join();

  std::vector<Result> results(n);
  for (int t = 0; t < n; ++t) {
    Result& r = results[t];
    std::vector<double> all;
    for (const Worker& w : workers[t]) {
      all.insert(all.end(), w.latencies.begin(), w.latencies.end());
      r.errors += w.errors;
      if (w.busy_seconds > 0) {
        r.queries_per_second += static_cast<double>(w.latencies.size()) / w.busy_seconds;
        r.equilibria_per_second += static_cast<double>(w.equilibria) / w.busy_seconds;
      }
    }
    r.requests = static_cast<long>(all.size());
    r.p50_ms = Percentile(all, 0.50);
    r.p99_ms = Percentile(all, 0.99);
    if (!all.empty()) {
      r.cpu_us_per_request = 1e6 * cpu[t] / static_cast<double>(all.size());
      r.switches_per_request = static_cast<double>(switches[t]) / static_cast<double>(all.size());
    }
  }
  return results;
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
  double slice = 0.1;
  client::ConnectFlags connect;
  app.add_option("--server", server_address, "host:port of a running server; none: start one in this process");
  client::AddConnectFlags(&app, &connect);
  app.add_option("--seconds", seconds, "measuring time of each run (s)")->capture_default_str()->check(CLI::PositiveNumber);
  app.add_option("--threads", thread_counts, "client thread counts")->delimiter(',')->check(CLI::Range(1, 256));
  app.add_option("--workloads", workloads, "warm, cold, batch")->delimiter(',')->check(CLI::IsMember({"warm", "cold", "batch"}));
  app.add_option("--batch", batch, "current vectors per EquilibriumBatch")->capture_default_str()->check(CLI::Range(1, 10000));
  app.add_option("--slice", slice, "the turn of one target in an interleaved run (s)")
      ->capture_default_str()->check(CLI::Range(0.01, 60.0));
  app.add_option("--repeat", repeat, "runs of each row; the table shows medians")->capture_default_str()->check(CLI::Range(1, 99));
  app.add_option("--security", security, "in-process servers to compare: plain, tokens (plaintext + tokens), tls (TLS + tokens), "
                 "mtls (mutual TLS + tokens); tokens-, tls-, mtls-interceptor: the same with every call checked by "
                 "the access interceptor")
      ->delimiter(',')
      ->check(CLI::IsMember({"plain", "tokens", "tls", "mtls", "tokens-interceptor", "tls-interceptor",
                             "mtls-interceptor"}))->excludes("--server");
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
  std::printf("| workload | client threads |%s requests/s | equilibria/s | p50 (ms) | p99 (ms) | CPU µs/request | "
              "switches/request | errors |%s\n",
              compare ? " security |" : "", compare ? " requests/s vs plain | CPU vs plain |" : "");
  std::printf("|---|---|%s---|---|---|---|---|---|---|%s\n", compare ? "---|" : "", compare ? "---|---|" : "");
  long total_errors = 0;
  for (const std::string& workload : workloads) {
    for (int threads : thread_counts) {
      const size_t n = targets.size();
      std::vector<std::vector<double>> qps(n), eqps(n), p50(n), p99(n), cpu(n), switches(n);
      std::vector<long> errors(n, 0);
      for (int i = 0; i < repeat; ++i) {
        const std::vector<Result> results = Run(targets, workload, threads, seconds, batch, slice);
        for (size_t k = 0; k < n; ++k) {
          const Result& r = results[k];
          qps[k].push_back(r.queries_per_second);
          eqps[k].push_back(r.equilibria_per_second);
          p50[k].push_back(r.p50_ms);
          p99[k].push_back(r.p99_ms);
          cpu[k].push_back(r.cpu_us_per_request);
          switches[k].push_back(r.switches_per_request);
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
        std::printf("| %s | %d |%s %.0f | %.0f | %.3f | %.3f | %.1f | %.1f | %ld |%s\n", name.c_str(), threads,
                    security_column.c_str(), Median(qps[k]), Median(eqps[k]), Median(p50[k]), Median(p99[k]),
                    Median(cpu[k]), Median(switches[k]), errors[k], ratio_column.c_str());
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
