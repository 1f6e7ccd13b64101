// `cathplan calibrate` and `cathplan design-experiment` (calibration.md).
#pragma once

#include <string>
#include <vector>

#include <CLI/CLI.hpp>

namespace cathplan::cli {

struct CalibrationCommands {
  CLI::App* calibrate = nullptr;
  CLI::App* design = nullptr;
  std::string model, observations, fit, loss = "huber", out, report, plot;
  double noise = 1e-4;
  int count = 0;
  double max_current = 0.0;
  unsigned seed = 1;
  int candidates = 300;
};

/// Adds both subcommands to `app`.
void AddCalibrationCommands(CLI::App* app, CalibrationCommands* c);
/// Runs the one parsed; -1 when neither was. Throws BadInput for bad input.
int RunCalibrationCommands(const CalibrationCommands& c);

}  // namespace cathplan::cli
