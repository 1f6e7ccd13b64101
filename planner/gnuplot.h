// Running gnuplot, the plotting tool of the planner's and the benchmark harness's pictures.
#pragma once

#include <filesystem>
#include <string>

namespace cathplan {

/// A fresh temporary folder for a plot's data files (named after `tag` and the process).
std::filesystem::path MakePlotDirectory(const std::string& tag);

/// Runs gnuplot on `script` (written into `dir`, beside the data files the caller put
/// there), then removes `dir`. False with gnuplot's own message in *why when it fails.
bool RunGnuplot(const std::filesystem::path& dir, const std::string& script, std::string* why);

}  // namespace cathplan
