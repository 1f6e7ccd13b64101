// `cathplan replay MODEL PLAN.json`: a plan's currents executed in order on a model
// (planner/replay.h), and `cathplan equilibrium --previous EQ.json`'s reading of an
// earlier answer.
#pragma once

#include <string>

#include <CLI/CLI.hpp>

#include "model/model.h"
#include "solver/equilibrium.h"

namespace cathplan::cli {

struct ReplayArgs {
  std::string model, plan, out, csv;
  std::string solver = "default";
};

/// Adds the `replay` subcommand to `app`.
CLI::App* AddReplayCommand(CLI::App* app, ReplayArgs* args);
int RunReplay(const ReplayArgs& args);

/// --previous FILE: an Equilibrium JSON answer, read as the contact state to continue.
EquilibriumResult ReadPrevious(const std::string& path, const Model& model);

}  // namespace cathplan::cli
