// `cathplan`: the command line of interfaces.md § Command line.
#include <fstream>
#include <iostream>
#include <sstream>

#include <unistd.h>

#include <CLI/CLI.hpp>

#include "benchmarks/harness/bench_flags.h"
#include "cli/calibrate_cmd.h"
#include "cli/cli_common.h"
#include "cli/replay_command.h"
#include "cli/stabilize_command.h"
#include "cli/track_command.h"
#include "kkt/jacobians.h"
#include "kkt/solve.h"
#include "planner/plan_output.h"
#include "planner/planner.h"
#include "planner/replay.h"
#include "proto/json.h"
#include "server/serve_flags.h"
#include "server/server.h"
#include "solver/proto_conversions.h"

namespace cathplan::cli {
namespace {

struct EquilibriumArgs {
  std::string model;
  std::vector<double> currents;
  bool currents_given = false;
  std::string start;
  std::string solver = "default";
  std::string previous;  // equilibrium only: an earlier answer's contact state
};

void AddEquilibriumFlags(CLI::App* cmd, EquilibriumArgs* a) {
  cmd->add_option("model", a->model, "model file (JSON) or bundled model name (paper-catheter)")
      ->required();
  cmd->add_option("--currents", a->currents, "coil currents u (A), comma-separated, 3 per actuator")
      ->delimiter(',')
      ->allow_extra_args(false)
      ->expected(1, 1 << 20);
  cmd->add_option("--start", a->start, "starting theta: an Equilibrium JSON file or a JSON list");
  cmd->add_option("--solver", a->solver, "default|newton|ipopt|ipopt-reduced|ipopt-lbfgs|nlopt")
      ->check(CLI::IsMember({"default", "newton", "ipopt", "ipopt-reduced", "ipopt-lbfgs", "nlopt"}));
}

// Loads the model and the request of an equilibrium-like command.
struct Problem {
  v1::Model proto;
  Model model;
  VectorXd u, start;
  EquilibriumOptions options;
};

Problem ReadProblem(const EquilibriumArgs& a, const CLI::App* cmd) {
  Problem p;
  LoadModelOrThrow(a.model, &p.proto, &p.model);
  const bool given = cmd->count("--currents") > 0;
  p.u = given ? CheckedList(a.currents, p.model.num_currents(), "--currents")
              : VectorXd::Zero(p.model.num_currents());
  p.start = a.start.empty() ? VectorXd::Zero(p.model.num_dofs())
                            : ReadStartTheta(a.start, p.model.num_dofs());
  ParseSolverName(a.solver, &p.options.solver);
  return p;
}

int RunEquilibrium(const EquilibriumArgs& a, const CLI::App* cmd) {
  Problem p = ReadProblem(a, cmd);
  EquilibriumResult r;
  if (!a.previous.empty()) {
    // A step of a sequence: friction acts (contact.md § Friction).
    r = EquilibriumAfter(p.model, p.u, ReadPrevious(a.previous, p.model),
                         SequenceOptionsFor(p.options.solver));
    if (r.status == Status::kInvalidRequest) throw BadInput("--previous: " + r.message);
  } else {
    r = SolveEquilibrium(p.model, p.u, p.start, p.options);
    NoteFrictionless(p.model, &r);
  }
  v1::Equilibrium out;
  ToProto(p.model, r, &out);
  std::cout << proto::PrintJson(out) << std::endl;
  if (!r.is_success()) std::cerr << "cathplan: " << StatusName(r.status) << ": " << r.message << "\n";
  return ExitCodeFor(r.status);
}

int RunJacobian(const EquilibriumArgs& a, const CLI::App* cmd) {
  Problem p = ReadProblem(a, cmd);
  const EquilibriumResult r = SolveEquilibrium(p.model, p.u, p.start, p.options);
  v1::Jacobians out;
  ToProto(p.model, p.u, r, &out);
  const Status status = FromProto(out.equilibrium().status());
  std::cout << proto::PrintJson(out) << std::endl;
  if (status != Status::kOk) {
    std::cerr << "cathplan: " << StatusName(status) << ": " << out.equilibrium().message() << "\n";
  }
  return ExitCodeFor(status);
}

struct PlanArgs {
  std::string model;
  std::string trajectory;
  std::string via;
  // The library's defaults, one source for every interface.
  double step = PlanOptions().step, alpha = PlanOptions().alpha, gamma = PlanOptions().gamma,
         max_current = PlanOptions().max_current;
  int max_steps = PlanOptions().max_steps, stall_steps = PlanOptions().stall_steps;
  std::string force_policy = ForcePolicyName(PlanOptions().force_policy);
  double force_floor = PlanOptions().force_floor, force_target = PlanOptions().force_target,
         force_rate = PlanOptions().force_rate, force_slack = PlanOptions().force_slack,
         relaxation = PlanOptions().relaxation;
  std::vector<double> force_band;
  std::string kkt_backend = KktBackendName(PlanOptions().backend);
  std::vector<double> start_currents, center;
  double size = kDefaultTrajectorySize;
  std::string out, plot, csv;
};

// Via points, one a line: 'y1,y2' in the surface chart, or 'x,y,z' in space, projected
// onto the surface (contact.md § Surface coordinates on any surface).
std::vector<Eigen::Vector2d> ReadViaCsv(const std::string& path, const Model& model) {
  std::istringstream in(ReadFile(path));
  std::vector<Eigen::Vector2d> via;
  std::vector<Vec3> spatial;
  std::string line;
  int line_no = 0, columns = 0;
  while (std::getline(in, line)) {
    ++line_no;
    if (line.find_first_not_of(" \t\r") == std::string::npos || line[0] == '#') continue;
    const std::string where = path + ":" + std::to_string(line_no);
    const std::string expected = "expected 'y1,y2' (surface coordinates) or 'x,y,z' (a point in space), in metres";
    std::istringstream ls(line);
    std::vector<double> values;
    std::string field;
    while (std::getline(ls, field, ',')) {
      try {
        size_t pos;
        const double v = std::stod(field, &pos);
        if (field.find_first_not_of(" \t\r", pos) != std::string::npos) throw std::invalid_argument("trailing text");
        values.push_back(v);
      } catch (const std::exception&) {
        throw BadInput(where + ": " + expected + ", got '" + line + "'");
      }
    }
    if (values.size() != 2 && values.size() != 3) throw BadInput(where + ": " + expected);
    if (columns != 0 && static_cast<int>(values.size()) != columns) {
      throw BadInput(where + ": every line must have the same number of columns (" +
                     std::to_string(columns) + ")");
    }
    columns = static_cast<int>(values.size());
    for (double v : values) {
      if (!std::isfinite(v)) throw BadInput(where + ": via points must be finite");
    }
    if (columns == 2) {
      via.emplace_back(values[0], values[1]);
    } else {
      spatial.emplace_back(values[0], values[1], values[2]);
    }
  }
  if (via.empty() && spatial.empty()) throw BadInput("--via " + path + ": no via points");
  if (!spatial.empty()) {
    std::string why;
    if (!ProjectViaPoints(model, spatial, &via, &why)) throw BadInput("--via " + path + ": " + why);
  }
  return via;
}

int RunPlan(const PlanArgs& a, const CLI::App* cmd) {
  v1::Model proto;
  Model model;
  LoadModelOrThrow(a.model, &proto, &model);
  if (!model.has_surface()) throw BadInput(a.model + ": the model has no surface to plan on");
  const VectorXd u0 = cmd->count("--start-currents")
                          ? CheckedList(a.start_currents, model.num_currents(), "--start-currents")
                          : VectorXd::Zero(model.num_currents());
  std::vector<Eigen::Vector2d> via;
  std::string title;
  if (!a.via.empty()) {
    via = ReadViaCsv(a.via, model);
    title = "via points from " + a.via;
  } else {
    Eigen::Vector2d center = DefaultTrajectoryCenter();
    if (cmd->count("--center")) {
      const VectorXd c = CheckedList(a.center, 2, "--center");
      center = c;
    }
    if (!(a.size > 0.0) || !std::isfinite(a.size)) throw BadInput("--size must be a number > 0 (m)");
    via = Trajectory(a.trajectory, center, a.size, 2.0 * a.step);
    title = a.trajectory + " on " + model.name;
  }
  PlanOptions options;
  options.step = a.step;
  options.alpha = a.alpha;
  options.gamma = a.gamma;
  options.max_current = a.max_current;
  options.max_steps = a.max_steps;
  options.stall_steps = a.stall_steps;
  if (!ParseForcePolicy(a.force_policy, &options.force_policy)) {
    throw BadInput("--force-policy must be floor, band, target or none (got '" + a.force_policy + "')");
  }
  options.force_floor = a.force_floor;
  options.force_target = a.force_target;
  options.force_rate = a.force_rate;
  options.force_slack = a.force_slack;
  options.relaxation = a.relaxation;
  if (cmd->count("--force-band")) {
    const VectorXd band = CheckedList(a.force_band, 2, "--force-band");
    options.force_min = band[0];
    options.force_max = band[1];
    if (!cmd->count("--force-policy")) options.force_policy = ForcePolicy::kBand;
  }
  if (cmd->count("--force-target") && !cmd->count("--force-policy")) options.force_policy = ForcePolicy::kTarget;
  if (options.force_policy == ForcePolicy::kBand && !cmd->count("--force-band")) {
    throw BadInput("--force-policy band needs --force-band=min,max (N)");
  }
  if (options.force_policy == ForcePolicy::kTarget && !cmd->count("--force-target")) {
    throw BadInput("--force-policy target needs --force-target N");
  }
  if (!ParseKktBackendName(a.kkt_backend, &options.backend)) {
    throw BadInput("--kkt-backend must be auto, dense, structured or sparse (got '" + a.kkt_backend + "')");
  }
  std::string why;
  if (!options.IsValid(&why)) throw BadInput(why);

  const bool tty = isatty(2);
  const PlanResult plan = PlanPath(model, u0, via, options, [&](const PlanProgress& p) {
    if (tty && p.step % 25 == 0) {
      std::fprintf(stderr, "\rcathplan plan: step %d, via point %d/%d", p.step, p.via_index + 1, p.via_count);
    }
    return true;
  });
  if (tty) std::fprintf(stderr, "\r\033[K");
  if (plan.status == Status::kInvalidRequest) throw BadInput(plan.message);

  v1::Plan out;
  ToProto(plan, &out);
  WriteResult(out, a.out, a.csv, a.csv.empty() ? std::string() : PlanCsv(plan));
  std::fprintf(stderr,
               "cathplan plan: %s, %zu steps (%d updates), rms error %.3f mm, max error %.3f mm, "
               "%.2f ms (%.1f us per update, %.1f us per simulate)\n",
               StatusName(plan.status), plan.steps.size(), plan.updates, 1e3 * plan.rms_error,
               1e3 * plan.max_error, 1e3 * plan.solve_seconds,
               plan.updates ? 1e6 * plan.update_seconds / plan.updates : 0.0,
               plan.updates ? 1e6 * plan.simulate_seconds / plan.updates : 0.0);
  std::fprintf(stderr, "cathplan plan: force policy %s\n", plan.force_policy.c_str());
  if (!plan.message.empty()) std::fprintf(stderr, "cathplan plan: %s\n", plan.message.c_str());
  if (!a.plot.empty()) {
    if (!PlotPlan(plan, via, title, a.plot, &why)) {
      std::cerr << "cathplan: " << why << "\n";
      return kExitNotOk;
    }
    std::fprintf(stderr, "cathplan plan: wrote %s\n", a.plot.c_str());
  }
  return ExitCodeFor(plan.status);
}

}  // namespace

std::vector<Eigen::Vector2d> ReadViaPoints(const std::string& path, const Model& model) {
  return ReadViaCsv(path, model);
}

int Main(int argc, char** argv) {
  CLI::App app{"cathplan: equilibria, Jacobians and task-space plans for MRI-actuated catheters"};
  app.require_subcommand(1);
  EquilibriumArgs eq_args;
  CLI::App* eq = app.add_subcommand("equilibrium", "quasistatic equilibrium of eq. (3)");
  AddEquilibriumFlags(eq, &eq_args);
  eq->add_option("--previous", eq_args.previous,
                 "an earlier Equilibrium JSON answer: continue its contact state (friction acts; its theta is the start)");

  EquilibriumArgs jac_args;
  CLI::App* jac = app.add_subcommand("jacobian", "the Jacobians J_k, J_q, tip and surface at the equilibrium");
  AddEquilibriumFlags(jac, &jac_args);

  PlanArgs plan_args;
  CLI::App* plan = app.add_subcommand("plan", "Algorithm 1: currents that steer the tip along a path on the surface");
  plan->add_option("model", plan_args.model, "model file (JSON) or bundled model name")->required();
  auto* traj = plan->add_option("--trajectory", plan_args.trajectory, "circle|rectangle|rhomboid|star|figure-eight")
                   ->check(CLI::IsMember({"circle", "rectangle", "rhomboid", "star", "figure-eight"}));
  auto* via = plan->add_option("--via", plan_args.via, "CSV of via points, one a line: 'y1,y2' in the surface chart or 'x,y,z' in space (m), projected onto the surface");
  traj->excludes(via);
  plan->add_option("--step", plan_args.step, "sigma (m)")->capture_default_str();
  plan->add_option("--alpha", plan_args.alpha, "a via point is reached within alpha sigma")->capture_default_str();
  plan->add_option("--gamma", plan_args.gamma, "internal-motion weight")->capture_default_str();
  plan->add_option("--start-currents", plan_args.start_currents, "currents at the start (A)")->delimiter(',');
  plan->add_option("--max-current", plan_args.max_current, "bound on every coil's current (A); 0: none")->capture_default_str();
  plan->add_option("--max-steps", plan_args.max_steps, "bound on the plan's steps")->capture_default_str();
  plan->add_option("--stall-steps", plan_args.stall_steps,
                   "steps without progress before a via point is declared out of reach")->capture_default_str();
  plan->add_option("--force-policy", plan_args.force_policy,
                   "contact force: floor (eq. 12 within a factor --force-slack of the start force, above a floor), "
                   "band, target, none (eq. 12 as printed)")
      ->capture_default_str()
      ->check(CLI::IsMember({"floor", "band", "target", "none"}));
  plan->add_option("--force-slack", plan_args.force_slack, "floor: eq. 12 runs free within this factor of the start force")
      ->capture_default_str();
  plan->add_option("--force-floor", plan_args.force_floor, "floor: the force kept above this (N), beside the catheter's floor")
      ->capture_default_str();
  plan->add_option("--force-band", plan_args.force_band, "band: min,max contact force (N); implies --force-policy band")
      ->delimiter(',');
  plan->add_option("--force-target", plan_args.force_target, "target: contact force (N); implies --force-policy target");
  plan->add_option("--force-rate", plan_args.force_rate,
                   "largest force change a step, in units of the force that presses the tip by the step (k_n |dy|)")
      ->capture_default_str();
  plan->add_option("--relaxation", plan_args.relaxation,
                   "revisits (laps): share of the drift from the first visit's currents taken back per catheter length of path; 0: none")
      ->capture_default_str();
  plan->add_option("--kkt-backend", plan_args.kkt_backend, "auto|dense|structured|sparse")
      ->capture_default_str()
      ->check(CLI::IsMember({"auto", "dense", "structured", "sparse"}));
  plan->add_option("--center", plan_args.center, "trajectory centre y1,y2 (m)")->delimiter(',');
  plan->add_option("--size", plan_args.size, "circle radius / polygon, figure-eight half-width / star radius (m)")
      ->capture_default_str();
  plan->add_option("--out", plan_args.out, "write the Plan JSON here instead of standard output");
  plan->add_option("--csv", plan_args.csv, "write the steps as CSV");
  plan->add_option("--plot", plan_args.plot, "draw the plan (.svg or .png, with gnuplot)");

  ReplayArgs replay_args;
  CLI::App* replay = AddReplayCommand(&app, &replay_args);
  StabilizeArgs stabilize_args;
  CLI::App* stabilize = AddStabilizeCommand(&app, &stabilize_args);
  CLI::App* track = AddTrackCommand(&app);

  bench::BenchOptions bench_options;
  CLI::App* bench_cmd = app.add_subcommand("bench", "every equilibrium backend on a suite of problems: table, JSON, CSV, plots");
  bench::AddBenchFlags(bench_cmd, &bench_options);
  CalibrationCommands calibration;
  AddCalibrationCommands(&app, &calibration);
  server::ServerOptions serve_options;
  CLI::App* serve = app.add_subcommand("serve", "the gRPC service cathplan.v1.CatheterPlanner, with health checking and reflection");
  server::AddServeFlags(serve, &serve_options);

  if (argc > 1 && argv[1][0] != '-') {
    // CLI11 would only say "a subcommand is required": name the unknown one.
    bool known = false;
    std::string names;
    for (const CLI::App* sub : app.get_subcommands({})) {
      known = known || sub->get_name() == argv[1];
      names += (names.empty() ? "" : ", ") + sub->get_name();
    }
    if (!known) {
      std::cerr << "cathplan: unknown subcommand '" << argv[1] << "' (expected one of: " << names << ")\n";
      return kExitBadInput;
    }
  }
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::cerr << "cathplan: " << e.what() << "\n";
    return kExitBadInput;
  }
  try {
    if (serve->parsed()) return server::RunServer(serve_options);
    if (eq->parsed()) return RunEquilibrium(eq_args, eq);
    if (jac->parsed()) return RunJacobian(jac_args, jac);
    if (replay->parsed()) return RunReplay(replay_args);
    if (stabilize->parsed()) return RunStabilize(stabilize_args);
    if (bench_cmd->parsed()) return bench::RunBench(bench_options);
    if (track->parsed()) return RunTrackCommand();
    if (const int rc = RunCalibrationCommands(calibration); rc >= 0) return rc;
    if (plan->parsed()) {
      if (plan_args.trajectory.empty() && plan_args.via.empty()) {
        throw BadInput("plan: give --trajectory circle|rectangle|rhomboid|star|figure-eight or --via FILE.csv");
      }
      return RunPlan(plan_args, plan);
    }
  } catch (const BadInput& e) {
    std::cerr << "cathplan: " << e.what() << "\n";
    return kExitBadInput;
  }
  return kExitBadInput;
}

}  // namespace cathplan::cli

int main(int argc, char** argv) { return cathplan::cli::Main(argc, argv); }
