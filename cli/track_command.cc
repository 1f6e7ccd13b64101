#include "cli/track_command.h"

#include <fstream>
#include <iostream>

#include "cli/cli_common.h"
#include "proto/json.h"
#include "tracking/settle.h"
#include "tracking/track.h"

namespace cathplan::cli {

struct TrackArgs {
  std::string nominal, plant, trajectory, via, out, csv, plot;
  std::vector<double> start_currents, center;
  double size = kDefaultTrajectorySize;
  double step = PlanOptions().step, max_current = 0.0;
  double noise = TrackRunOptions().noise;
  int delay = TrackingOptions().delay, period_steps = 1, horizon = 0;
  double gain = TrackingOptions().gain, bias_walk = TrackingOptions().bias_walk;
  bool open_loop = false, no_delay_compensation = false, no_bias_filter = false;
  bool estimate_jacobian = false, estimate_normal = false, press_only_before_path = false;
  double force_floor = 0.0;
  std::vector<double> force_band;
  bool keep_model_contact = false, task_space = false, settle = false;
  double along_share = TrackingOptions().along_share;
  int settle_iterations = TrackRunOptions().settle_iterations;
  bool oracle = false, hold_force = false, settle_oracle = false;
  double settle_height = TrackingOptions().settle_height, stick_share = TrackingOptions().stick_share;
  int settle_max_steps = TrackingOptions().settle_max_steps;
  double press_margin = 0.0, bias_walk_per_motion = TrackingOptions().bias_walk_per_motion;
  uint64_t seed = 1;
  CLI::App* cmd = nullptr;
};

namespace {
TrackArgs args;
}  // namespace

CLI::App* AddTrackCommand(CLI::App* app) {
  TrackArgs& a = args;
  CLI::App* t = app->add_subcommand("track", "closed loop on a simulated catheter that is not the model (calibration.md)");
  a.cmd = t;
  t->add_option("nominal", a.nominal, "the controller's model (JSON file or bundled name)")->required();
  t->add_option("--plant", a.plant, "the simulated true catheter (JSON file or bundled name); the controller never reads it")->required();
  auto* traj = t->add_option("--trajectory", a.trajectory, "circle|rectangle|rhomboid")
                   ->check(CLI::IsMember({"circle", "rectangle", "rhomboid"}));
  auto* via = t->add_option("--via", a.via, "CSV of via points in the NOMINAL chart ('y1,y2') or in space ('x,y,z')");
  traj->excludes(via);
  t->add_option("--center", a.center, "trajectory centre y1,y2 (m)")->delimiter(',');
  t->add_option("--size", a.size, "circle radius / polygon half-width (m)")->capture_default_str();
  t->add_option("--step", a.step, "the plan's sigma (m)")->capture_default_str();
  t->add_option("--start-currents", a.start_currents, "currents at the start (A)")->delimiter(',');
  t->add_option("--noise", a.noise, "measurement noise per axis (m)")->capture_default_str();
  t->add_option("--delay", a.delay, "measurement delay (control steps)")->capture_default_str();
  t->add_option("--period-steps", a.period_steps, "a measurement every this many control steps")->capture_default_str();
  t->add_option("--gain", a.gain, "feedback gain in [0, 1.5]")->capture_default_str();
  t->add_option("--bias-walk", a.bias_walk, "the bias filter's random walk per step (m)")->capture_default_str();
  t->add_option("--horizon", a.horizon, "receding horizon of N steps (0: the one-step law)")->capture_default_str();
  t->add_flag("--no-delay-compensation", a.no_delay_compensation, "read the delayed measurement as the present one");
  t->add_flag("--no-bias-filter", a.no_bias_filter, "use each measurement's offset unfiltered");
  t->add_option("--bias-walk-per-motion", a.bias_walk_per_motion, "the bias walk's share of each step's nominal motion")
      ->capture_default_str();
  t->add_flag("--estimate-jacobian", a.estimate_jacobian, "adapt a 2x2 correction of the task Jacobian (README § Closed-loop tracking)");
  t->add_flag("--estimate-normal", a.estimate_normal, "estimate the true surface's offset and tilt; the controller's model follows it");
  t->add_option("--press-margin", a.press_margin, "hold the estimated contact force above k_n times this depth (m); 0: off")
      ->capture_default_str();
  t->add_flag("--press-only-before-path", a.press_only_before_path, "no path correction before the plan reaches via point 0");
  t->add_option("--force-floor", a.force_floor, "the nominal plan's contact force floor (N), beside the catheter's")
      ->capture_default_str();
  t->add_option("--force-band", a.force_band, "the nominal plan's contact force band min,max (N)")->delimiter(',');
  t->add_flag("--keep-model-contact", a.keep_model_contact,
             "halve a correction that lifts the controller's model off its surface or snaps it (experimental)");
  t->add_flag("--task-space", a.task_space,
             "feedback on the measured tip with the plan's Jacobians; the model is never re-solved (README)");
  t->add_option("--along-share", a.along_share, "the share of the error along the path fed back, in [0, 1]")
      ->capture_default_str();
  t->add_option("--settle-iterations", a.settle_iterations, "with --settle-oracle: positioning steps at via point 0 after it")
      ->capture_default_str();
  t->add_flag("--hold-force", a.hold_force, "with --task-space: hold the model's force at the start's (README)");
  t->add_flag("--oracle", a.oracle,
             "instead: Algorithm 1 on the plant itself along the same via points (what a perfect model could do)");
  t->add_flag("--settle", a.settle,
             "bring the tip onto the surface at via point 0 first, on measurements and the nominal model (README), then track");
  t->add_flag("--settle-oracle", a.settle_oracle,
             "instead of --settle: the plant follows its own plan (a perfect model) to via point 0; for comparison");
  t->add_option("--settle-height", a.settle_height, "the settle's hover height over the nominal surface (m)")
      ->capture_default_str();
  t->add_option("--settle-max-steps", a.settle_max_steps, "the settle's steps at most")->capture_default_str();
  t->add_option("--stick-share", a.stick_share,
                "with --task-space --estimate-jacobian: a step measured to move less than this share of its prediction sticks (G not updated)")
      ->capture_default_str();
  t->add_flag("--open-loop", a.open_loop, "replay the nominal plan's currents (the paper's experiment)");
  t->add_option("--seed", a.seed, "the noise's seed")->capture_default_str();
  t->add_option("--max-current", a.max_current, "bound on every coil's current (A); 0: none")->capture_default_str();
  t->add_option("--out", a.out, "write the TrackRun JSON here instead of standard output");
  t->add_option("--csv", a.csv, "write the steps as CSV");
  t->add_option("--plot", a.plot, "draw the run, and the open loop beside it (.svg or .png, gnuplot)");
  return t;
}

int RunTrackCommand() {
  const TrackArgs& a = args;
  if (a.trajectory.empty() && a.via.empty()) {
    throw BadInput("track: give --trajectory circle|rectangle|rhomboid or --via FILE.csv");
  }
  v1::Model nominal_proto, plant_proto;
  Model nominal, plant;
  LoadModelOrThrow(a.nominal, &nominal_proto, &nominal);
  LoadModelOrThrow(a.plant, &plant_proto, &plant);
  if (!nominal.has_surface() || !nominal.chart) {
    throw BadInput(a.nominal + ": the nominal model needs a surface with a chart to track on");
  }
  std::string why;
  if (!SameLayout(nominal, plant, &why)) throw BadInput("--plant " + a.plant + ": " + why);
  const VectorXd u0 = a.cmd->count("--start-currents")
                          ? CheckedList(a.start_currents, nominal.num_currents(), "--start-currents")
                          : VectorXd::Zero(nominal.num_currents());
  std::vector<Eigen::Vector2d> via;
  std::string title;
  if (!a.via.empty()) {
    via = ReadViaPoints(a.via, nominal);
    title = "tracking via points from " + a.via;
  } else {
    Eigen::Vector2d center = DefaultTrajectoryCenter();
    if (a.cmd->count("--center")) center = CheckedList(a.center, 2, "--center");
    if (!(a.size > 0.0) || !std::isfinite(a.size)) throw BadInput("--size must be a number > 0 (m)");
    via = Trajectory(a.trajectory, center, a.size, 2.0 * a.step);
    title = a.trajectory + ": " + nominal.name + " controlling " + plant.name;
  }
  TrackRunOptions options;
  options.noise = a.noise;
  options.seed = a.seed;
  options.period_steps = a.period_steps;
  TrackingOptions& c = options.controller;
  c.plan.step = a.step;
  c.plan.max_current = a.max_current;
  c.plan.force_floor = a.force_floor;
  c.keep_model_contact = a.keep_model_contact;
  c.task_space = a.task_space;
  c.hold_force = a.hold_force;
  c.along_share = a.along_share;
  options.settle = a.settle || a.settle_oracle;
  options.settle_oracle = a.settle_oracle;
  c.settle_height = a.settle_height;
  c.settle_max_steps = a.settle_max_steps;
  c.stick_share = a.stick_share;
  options.settle_iterations = a.settle_iterations;
  if (a.settle_iterations < 0) throw BadInput("--settle-iterations must be >= 0");
  if ((a.settle || a.settle_oracle) && !a.task_space && !a.open_loop) throw BadInput("--settle needs --task-space or --open-loop");
  if (a.cmd->count("--force-band")) {
    const VectorXd band = CheckedList(a.force_band, 2, "--force-band");
    c.plan.force_policy = ForcePolicy::kBand;
    c.plan.force_min = band[0];
    c.plan.force_max = band[1];
  }
  c.gain = a.gain;
  c.delay = a.delay;
  c.compensate_delay = !a.no_delay_compensation;
  c.measurement_noise = a.noise;
  c.bias_walk = a.bias_walk;
  c.estimate_bias = !a.no_bias_filter;
  c.open_loop = a.open_loop;
  c.horizon = a.horizon;
  c.estimate_jacobian = a.estimate_jacobian;
  c.bias_walk_per_motion = a.bias_walk_per_motion;
  c.estimate_normal = a.estimate_normal;
  c.press_margin = a.press_margin;
  c.press_only_before_path = a.press_only_before_path;
  if (!c.IsValid(&why)) throw BadInput(why);
  if (!(a.noise >= 0.0) || !std::isfinite(a.noise)) throw BadInput("--noise must be a finite number >= 0 (m)");
  if (a.period_steps < 1) throw BadInput("--period-steps must be >= 1");

  if (a.oracle) {
    PlanResult oracle;
    if (!PlanOnPlant(nominal, plant, u0, via, c.plan, &oracle, &why)) throw BadInput("--oracle: " + why);
    std::fprintf(stderr, "cathplan track --oracle: the plant's own plan: %s, %zu steps, first path step %d, rms error %.3f mm, max %.3f mm%s%s\n",
                 StatusName(oracle.status), oracle.steps.size(), oracle.first_path_step, 1e3 * oracle.rms_error,
                 1e3 * oracle.max_error, oracle.message.empty() ? "" : ": ", oracle.message.c_str());
    return ExitCodeFor(oracle.status);
  }
  const TrackResult run = RunTrack(nominal, plant, u0, via, options);
  if (run.status == Status::kInvalidRequest) throw BadInput(run.message);
  v1::TrackRun out;
  ToProto(run, &out);
  WriteResult(out, a.out, a.csv, a.csv.empty() ? std::string() : TrackCsv(run));
  const int n = std::max(1, run.control_steps);
  std::fprintf(stderr,
               "cathplan track: %s (%s), %zu steps, true rms error %.3f mm, max %.3f mm; "
               "%.1f us per control step, %.1f us per plant step, %.1f us per plan step\n",
               StatusName(run.status), a.open_loop ? "open loop" : "closed loop", run.steps.size(),
               1e3 * run.rms_error, 1e3 * run.max_error, 1e6 * run.control_seconds / n,
               1e6 * run.plant_seconds / n, 1e6 * run.plan_step_seconds);
  if (!run.message.empty()) std::fprintf(stderr, "cathplan track: %s\n", run.message.c_str());
  if (run.is_success() && !run.steps.empty()) {
    // The path error does not see a tip that stays on the path without moving along it.
    double lag = 0.0;
    for (size_t k = std::max(0, run.first_path_step); k < run.steps.size(); ++k) {
      lag = std::max(lag, (run.steps[k].true_surface - run.steps[k].desired).norm());
    }
    std::fprintf(stderr, "cathplan track: the true tip was at most %.3f mm from the plan's point on the path\n", 1e3 * lag);
  }
  if (!a.plot.empty()) {
    TrackResult open;
    const bool overlay = !a.open_loop;
    if (overlay) {
      TrackRunOptions o = options;
      o.controller.open_loop = true;
      open = RunTrack(nominal, plant, u0, via, o);
      std::fprintf(stderr, "cathplan track: open loop for the plot: %s, true rms error %.3f mm, max %.3f mm\n",
                   StatusName(open.status), 1e3 * open.rms_error, 1e3 * open.max_error);
    }
    if (!PlotTrack(run, overlay ? &open : nullptr, via, *nominal.chart, title, a.plot, &why)) {
      std::cerr << "cathplan: " << why << "\n";
      return kExitNotOk;
    }
    std::fprintf(stderr, "cathplan track: wrote %s\n", a.plot.c_str());
  }
  return ExitCodeFor(run.status);
}

}  // namespace cathplan::cli
