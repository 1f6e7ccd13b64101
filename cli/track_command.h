// `cathplan track` (calibration.md § cathplan track): closed loop on a simulated catheter.
#pragma once

#include <CLI/CLI.hpp>

namespace cathplan::cli {

/// Adds the subcommand to `app`; RunTrackCommand() runs it once parsed.
CLI::App* AddTrackCommand(CLI::App* app);
int RunTrackCommand();

}  // namespace cathplan::cli
