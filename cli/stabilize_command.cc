#include "cli/stabilize_command.h"

#include <cstdio>

#include "cli/cli_common.h"
#include "cli/replay_command.h"
#include "planner/stabilize.h"
#include "solver/proto_conversions.h"

namespace cathplan::cli {

CLI::App* AddStabilizeCommand(CLI::App* app, StabilizeArgs* a) {
  CLI::App* cmd = app->add_subcommand(
      "stabilize", "the currents that hold the tip where it is with the smallest contact ratio |f_t|/f_n");
  cmd->add_option("model", a->model, "model file (JSON) or bundled model name")->required();
  cmd->add_option("--currents", a->currents, "start currents u1,u2,... (A), 3 per actuator")->delimiter(',');
  cmd->add_option("--previous", a->previous, "an earlier Equilibrium answer whose contact state this continues");
  cmd->add_option("--max-current", a->max_current, "|u_i| <= this (A); 0: unbounded")->capture_default_str();
  cmd->add_option("--max-iterations", a->max_iterations, "Gauss-Newton iterations")->capture_default_str();
  cmd->add_option("--solver", a->solver, "inner backend: default|newton|ipopt")
      ->check(CLI::IsMember({"default", "newton", "ipopt"}));
  cmd->add_option("--flow-direction", a->flow_direction,
                  "x,y,z: also the largest flow speed along it that the contact survives")
      ->delimiter(',');
  cmd->add_option("--flow-diameter", a->flow_diameter, "the drag's diameter (m); 0: the model's flow.diameter")
      ->capture_default_str();
  cmd->add_option("--max-flow-speed", a->max_flow_speed, "the flow search's ceiling (m/s)")->capture_default_str();
  cmd->add_option("--out", a->out, "write the StabilizeResponse JSON here instead of standard output");
  return cmd;
}

int RunStabilize(const StabilizeArgs& a) {
  v1::Model proto;
  Model model;
  LoadModelOrThrow(a.model, &proto, &model);
  v1::StabilizeRequest request;
  const VectorXd u0 = a.currents.empty() ? VectorXd::Zero(model.num_currents())
                                         : CheckedList(a.currents, model.num_currents(), "--currents");
  for (int i = 0; i < u0.size(); ++i) request.add_currents(u0[i]);
  if (!a.flow_direction.empty()) {
    CheckedList(a.flow_direction, 3, "--flow-direction");
    for (double v : a.flow_direction) request.add_flow_direction(v);
  }
  if (a.max_current < 0.0) throw BadInput("--max-current must be >= 0");
  if (a.max_flow_speed <= 0.0) throw BadInput("--max-flow-speed must be > 0");
  request.set_max_current(a.max_current);
  request.set_flow_diameter(a.flow_diameter);
  request.set_max_flow_speed(a.max_flow_speed);
  request.set_max_iterations(a.max_iterations);
  SolverKind solver = SolverKind::kDefault;
  ParseSolverName(a.solver, &solver);
  request.set_solver(ToProto(solver));
  VectorXd u;
  StabilizeOptions options;
  std::string why;
  if (!StabilizeInputFromProto(model, request, &u, &options, &why)) {
    // The request's field names, as the flags spell them.
    for (const auto& [field, flag] : {std::pair{"flow_direction", "--flow-direction"}, {"flow_diameter", "--flow-diameter"},
                                      {"max_flow_speed", "--max-flow-speed"}, {"max_current", "--max-current"}}) {
      for (size_t at = why.find(field); at != std::string::npos; at = why.find(field, at + 1)) {
        why.replace(at, std::string(field).size(), flag);
      }
    }
    throw BadInput("stabilize: " + why);
  }
  EquilibriumResult previous;
  if (!a.previous.empty()) previous = ReadPrevious(a.previous, model);
  const StabilizeResult r = Stabilize(model, u, a.previous.empty() ? nullptr : &previous, options);
  if (r.status == Status::kInvalidRequest) throw BadInput("stabilize: " + r.message);
  v1::StabilizeResponse out;
  ToProto(model, r, &out);
  WriteResult(out, a.out, "", "");
  std::fprintf(stderr, "cathplan stabilize: %s, %s, %.1f ms\n", StatusName(r.status), r.message.c_str(),
               1e3 * r.solve_seconds);
  if (r.flow_searched) {
    std::fprintf(stderr, "cathplan stabilize: survivable flow along (%.3f, %.3f, %.3f): %.4f m/s (%s) at the start currents, %.4f m/s (%s) stabilized\n",
                 r.flow_direction.x(), r.flow_direction.y(), r.flow_direction.z(), r.start_flow.speed,
                 r.start_flow.limit.c_str(), r.stabilized_flow.speed, r.stabilized_flow.limit.c_str());
  }
  return ExitCodeFor(r.status);
}

}  // namespace cathplan::cli
