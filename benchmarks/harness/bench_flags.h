// The flags of `cathplan bench` (CLI11), filling BenchOptions (harness.h):
//
//   cathplan bench [--suite DIR] [--solvers ipopt,ipopt-lbfgs,nlopt,nlopt+polish,newton]
//                  [--repeat N] [--out RESULTS.json] [--csv F.csv] [--sweep-csv F.csv]
//                  [--plot F.svg|png] [--accuracy-plot F.svg|png] [--no-scipy]
//                  [--tolerance T] [--no-tighten] [--sweep T1,T2,...|none] [--sweep-repeat N]
//                  [--sweep-budget-seconds S] [--max-seconds S] [--budget-seconds S]
//                  [--no-progress]
#pragma once

#include <sstream>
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
  cmd->add_option("--sweep-csv", o->sweep_csv, "write every measured setting (the sweep) as CSV");
  cmd->add_option("--plot", o->plot,
                  "draw the time to the tolerance against n and per problem (.svg or .png, gnuplot)");
  cmd->add_option("--accuracy-plot", o->accuracy_plot,
                  "draw the residual reached against time per problem, from the sweep (.svg or .png)");
  cmd->add_option("--tolerance", o->tolerance,
                  "the rule's tolerance on the contract's kkt_residual (OK: at most this, feasible, "
                  "stable)")
      ->capture_default_str();
  cmd->add_flag_callback("--no-tighten", [o] { o->tighten = false; },
                         "do not tighten a backend that misses the tolerance (defaults only)");
  cmd->add_option_function<std::string>(
         "--sweep",
         [o](const std::string& text) {
           o->sweep.clear();
           if (text == "none") return;
           std::stringstream ss(text);
           for (std::string item; std::getline(ss, item, ',');) {
             size_t used = 0;
             double t = 0.0;
             try {
               t = std::stod(item, &used);
             } catch (const std::exception&) {
               used = 0;
             }
             if (used != item.size() || item.empty()) {
               throw CLI::ValidationError("--sweep", "'" + item + "' is not a number");
             }
             o->sweep.push_back(t);
           }
         },
         "the targets of the time-against-accuracy sweep, comma-separated, or none (default: "
         "1e-5,1e-6,...,1e-14)");
  cmd->add_option("--sweep-repeat", o->sweep_repeat, "timed solves per setting other than the default")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  cmd->add_option("--sweep-budget-seconds", o->sweep_budget_seconds,
                  "a backend's sweep on one problem takes no new setting past this total (s)")
      ->capture_default_str();
  cmd->add_flag_callback("--no-scipy", [o] { o->scipy = false; },
                         "do not run the scipy SLSQP baseline");
  cmd->add_flag_callback("--no-progress", [o] { o->progress = false; },
                         "no progress bar on stderr");
  cmd->add_option("--max-seconds", o->max_seconds, "time limit of each solve (s)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
  cmd->add_option("--budget-seconds", o->budget_seconds,
                  "the repeats of one setting stop past this total (s)")
      ->check(CLI::PositiveNumber)
      ->capture_default_str();
}

}  // namespace cathplan::bench
