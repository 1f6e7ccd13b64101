// cathplan_bench_access: the cost of the token check of every call (access.h), the part of
// the tokens' overhead that is this project's own rather than gRPC's.
//
//   build/server/cathplan_bench_access --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
#include <map>
#include <string>
#include <vector>

#include <benchmark/benchmark.h>

#include "server/access.h"

namespace cathplan::server {
namespace {

// A token file of `n` tokens; the one presented is the last (the comparison visits all).
std::shared_ptr<AccessControl> Access(int n, std::string* last_token) {
  std::string text;
  for (int i = 0; i < n; ++i) {
    *last_token = "bench-token-" + std::to_string(i) + "-0123456789abcdef";
    text += "name" + std::to_string(i) + (i % 2 ? " admin " : " query ") + *last_token + "\n";
  }
  std::vector<TokenEntry> tokens;
  std::string error;
  if (!ParseTokenFile(text, "bench", &tokens, &error)) std::abort();
  return std::make_shared<AccessControl>(std::move(tokens), DefaultMethodRoles(), TokenLimits{8, 100});
}

void BM_TokenDigest(benchmark::State& state) {
  const std::string token = "bench-token-0-0123456789abcdef";
  for (auto _ : state) benchmark::DoNotOptimize(TokenDigest(token));
}
BENCHMARK(BM_TokenDigest);

// A call's whole check from its metadata: the authorization entry, the digest, the
// comparison with every token, the method's role, the slot of requests in flight (taken
// and given back).
void BM_AdmitCall(benchmark::State& state) {
  std::string token;
  const auto access = Access(static_cast<int>(state.range(0)), &token);
  const std::string authorization = "Bearer " + token;
  std::multimap<grpc::string_ref, grpc::string_ref> metadata{{"user-agent", "grpc-c++/1.51.1"},
                                                              {"authorization", authorization}};
  const std::string method = "/cathplan.v1.CatheterPlanner/Equilibrium";
  for (auto _ : state) {
    AccessControl::Decision d = access->AdmitCall(method, metadata);
    if (!d.status.ok()) std::abort();
    access->Release(d.principal);
  }
}
BENCHMARK(BM_AdmitCall)->Arg(2)->Arg(16)->Arg(256);

}  // namespace
}  // namespace cathplan::server

BENCHMARK_MAIN();
