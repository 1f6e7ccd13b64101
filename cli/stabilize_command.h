// `cathplan stabilize MODEL --currents ... [--previous EQ.json]`: the currents that hold the
// tip where it is with the smallest contact ratio |f_t| / f_n (planner/stabilize.h), and with
// --flow-direction the largest flow the contact survives.
#pragma once

#include <string>
#include <vector>

#include <CLI/CLI.hpp>

namespace cathplan::cli {

struct StabilizeArgs {
  std::string model, previous, out;
  std::vector<double> currents, flow_direction;
  double max_current = 0.0;
  double flow_diameter = 0.0;
  double max_flow_speed = 5.0;
  unsigned max_iterations = 30;
  std::string solver = "default";
};

/// Adds the `stabilize` subcommand to `app`.
CLI::App* AddStabilizeCommand(CLI::App* app, StabilizeArgs* args);
int RunStabilize(const StabilizeArgs& args);

}  // namespace cathplan::cli
