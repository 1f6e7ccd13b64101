// `cathplan_bench_suite`: the harness of `cathplan bench` as a program of its own, with the
// same flags (bench_flags.h).
#include <iostream>

#include <CLI/CLI.hpp>

#include "benchmarks/harness/bench_flags.h"
#include "benchmarks/harness/harness.h"

int main(int argc, char** argv) {
  CLI::App app{"every equilibrium backend on a suite of problems: table, JSON, CSV, plots"};
  cathplan::bench::BenchOptions options;
  cathplan::bench::AddBenchFlags(&app, &options);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::cerr << "cathplan_bench_suite: " << e.what() << "\n";
    return 2;
  }
  return cathplan::bench::RunBench(options);
}
