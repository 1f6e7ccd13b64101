// The flags of `cathplan bench` (CLI11), filling BenchOptions (harness.h):
//
//   cathplan bench [--suite DIR] [--solvers ipopt,ipopt-reduced,ipopt-lbfgs,nlopt,newton] [--repeat N]
//                  [--out RESULTS.json] [--csv F.csv] [--plot F.svg|png] [--no-scipy]
//                  [--max-seconds S] [--budget-seconds S] [--no-progress]
#pragma once

#include <string>
#include <vector>

#include <CLI/CLI.hpp>

#include "benchmarks/harness/harness.h"

namespace cathplan::bench {

inline void AddBenchFlags(CLI::App* cmd, BenchOptions* o) {
  cmd->add_option("--suite", o->suite_dir,
                  "folder of problem files (EquilibriumRequest or Model JSON); default: the "
                  "bundled suite, " + DefaultSuiteDir());
  std::vector<std::string> names = AllBackends();
  std::string list;
  for (const std::string& n : names) list += (list.empty() ? "" : ",") + n;
  cmd->add_option("--solvers", o->solvers, "backends, comma-separated (default: " + list + ")")
      ->delimiter(',')
      ->check(CLI::IsMember(names));
  cmd->add_option("--repeat", o->repeat, "timed solves per problem and backend")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  cmd->add_option("--out", o->out_json, "write the results as JSON (BenchReport, bench.proto)");
  cmd->add_option("--csv", o->out_csv, "write the table as CSV");
  cmd->add_option("--plot", o->plot, "draw time vs n and time vs accuracy (.svg or .png, gnuplot)");
  cmd->add_flag_callback("--no-scipy", [o] { o->scipy = false; },
                         "do not run the scipy SLSQP baseline");
  cmd->add_flag_callback("--no-progress", [o] { o->progress = false; },
                         "no progress bar on stderr");
  cmd->add_option("--max-seconds", o->max_seconds, "time limit of each solve (s)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  cmd->add_option("--budget-seconds", o->budget_seconds,
                  "repeats of one backend on one problem stop past this total (s)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
}

}  // namespace cathplan::bench
