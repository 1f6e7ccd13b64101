#include "cli/replay_command.h"

#include <cstdio>
#include <fstream>
#include <iostream>

#include "cli/cli_common.h"
#include "planner/plan_output.h"
#include "planner/replay.h"
#include "proto/json.h"

namespace cathplan::cli {

CLI::App* AddReplayCommand(CLI::App* app, ReplayArgs* a) {
  CLI::App* cmd = app->add_subcommand(
      "replay", "execute a plan's currents in order on a model (friction, other parameters): the tips that result");
  cmd->add_option("model", a->model, "model file (JSON) or bundled model name")->required();
  cmd->add_option("plan", a->plan, "a Plan JSON file (cathplan plan's output)")->required();
  cmd->add_option("--solver", a->solver, "inner backend: default|newton|ipopt")
      ->check(CLI::IsMember({"default", "newton", "ipopt"}));
  cmd->add_option("--out", a->out, "write the Plan JSON here instead of standard output");
  cmd->add_option("--csv", a->csv, "write the steps as CSV");
  return cmd;
}

int RunReplay(const ReplayArgs& a) {
  v1::Model proto;
  Model model;
  LoadModelOrThrow(a.model, &proto, &model);
  v1::Plan planned;
  std::string why;
  if (!proto::ParseJson(ReadFile(a.plan), &planned, &why)) {
    throw BadInput(a.plan + ": not a Plan JSON document (" + why + ")");
  }
  std::vector<PlanStep> steps;
  if (!PlanStepsFromProto(model, planned, &steps, &why)) throw BadInput(a.plan + ": " + why);
  SolverKind solver = SolverKind::kDefault;
  ParseSolverName(a.solver, &solver);
  const PlanResult replay = ReplayPlan(model, steps, SequenceOptionsFor(solver));
  if (replay.status == Status::kInvalidRequest) throw BadInput(a.plan + ": " + replay.message);
  v1::Plan out;
  ToProto(replay, &out);
  WriteResult(out, a.out, a.csv, a.csv.empty() ? std::string() : PlanCsv(replay));
  std::fprintf(stderr, "cathplan replay: %s, %zu of %zu steps, tips from the plan's: rms %.6f mm, max %.6f mm, %.2f ms\n",
               StatusName(replay.status), replay.steps.size(), steps.size(), 1e3 * replay.rms_error,
               1e3 * replay.max_error, 1e3 * replay.solve_seconds);
  if (!replay.message.empty()) std::fprintf(stderr, "cathplan replay: %s\n", replay.message.c_str());
  return ExitCodeFor(replay.status);
}

EquilibriumResult ReadPrevious(const std::string& path, const Model& model) {
  v1::Equilibrium previous;
  std::string why;
  if (!proto::ParseJson(ReadFile(path), &previous, &why)) {
    throw BadInput("--previous " + path + ": not an Equilibrium JSON document (" + why + ")");
  }
  EquilibriumResult r;
  if (!ResultFromProto(model, previous, &r, &why)) throw BadInput("--previous " + path + ": " + why);
  return r;
}

}  // namespace cathplan::cli
