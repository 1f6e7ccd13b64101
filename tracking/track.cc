#include "tracking/track.h"

#include <chrono>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "planner/gnuplot.h"
#include "solver/proto_conversions.h"
#include "tracking/settle.h"

namespace cathplan {
namespace {

using Clock = std::chrono::steady_clock;
double Seconds(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

std::string Millimetres(const Eigen::Vector2d& y) {
  char buf[96];
  std::snprintf(buf, sizeof buf, "(%.3f, %.3f) mm", 1e3 * y[0], 1e3 * y[1]);
  return buf;
}

void AddVec(google::protobuf::RepeatedField<double>* f, const VectorXd& v) {
  for (int i = 0; i < v.size(); ++i) f->Add(v[i]);
}

}  // namespace

uint64_t PortableNormal::NextBits() {
  uint64_t z = (state_ += 0x9E3779B97F4A7C15ULL);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
  return z ^ (z >> 31);
}

double PortableNormal::Next() {
  const double u1 = static_cast<double>((NextBits() >> 11) + 1) * 0x1.0p-53;
  const double u2 = static_cast<double>(NextBits() >> 11) * 0x1.0p-53;
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * M_PI * u2);
}

bool SameLayout(const Model& nominal, const Model& truth, std::string* why) {
  if (nominal.num_joints() != truth.num_joints()) {
    *why = "the plant has " + std::to_string(truth.num_joints()) + " joints, the nominal model " +
           std::to_string(nominal.num_joints()) + " (the layout must be the same)";
    return false;
  }
  if (nominal.actuators.size() != truth.actuators.size()) {
    *why = "the plant has " + std::to_string(truth.actuators.size()) + " actuators, the nominal model " +
           std::to_string(nominal.actuators.size());
    return false;
  }
  for (size_t k = 0; k < nominal.actuators.size(); ++k) {
    if (nominal.actuators[k].link != truth.actuators[k].link) {
      *why = "actuator " + std::to_string(k) + " is on link " + std::to_string(truth.actuators[k].link) +
             " in the plant, on link " + std::to_string(nominal.actuators[k].link) + " in the nominal model";
      return false;
    }
  }
  if (!truth.has_surface()) {
    *why = "the plant has no surface to press on";
    return false;
  }
  return true;
}

TrackResult RunTrack(const Model& nominal, const Model& truth, const VectorXd& start_currents,
                     const std::vector<Eigen::Vector2d>& via, const TrackRunOptions& options) {
  const auto t0 = Clock::now();
  TrackResult run;
  auto finish = [&](Status status, const std::string& message) {
    run.status = status;
    run.message = message;
    if (run.first_path_step >= 0) {
      double sum2 = 0.0;
      int count = 0;
      for (size_t s = run.first_path_step; s < run.steps.size(); ++s) {
        sum2 += run.steps[s].error * run.steps[s].error;
        run.max_error = std::max(run.max_error, run.steps[s].error);
        ++count;
      }
      run.rms_error = count ? std::sqrt(sum2 / count) : 0.0;
    }
    run.solve_seconds = Seconds(t0);
    return run;
  };
  std::string why;
  if (!(options.noise >= 0.0) || !std::isfinite(options.noise)) {
    return finish(Status::kInvalidRequest, "noise must be a finite number >= 0 (m)");
  }
  if (options.period_steps < 1) return finish(Status::kInvalidRequest, "period_steps must be >= 1");
  if (!(options.snap_steps > 0.0)) return finish(Status::kInvalidRequest, "snap_steps must be > 0");
  if (options.settle_iterations < 0) return finish(Status::kInvalidRequest, "settle_iterations must be >= 0");
  if (!SameLayout(nominal, truth, &why)) return finish(Status::kInvalidRequest, why);

  TrackingController controller;
  Status status;
  const auto tp = Clock::now();
  if (!controller.Start(nominal, start_currents, via, options.controller, &why, &status)) {
    return finish(status, why);
  }
  run.plan_seconds = Seconds(tp);
  const PlanResult& plan = controller.plan();
  run.first_path_step = plan.first_path_step;
  run.plan_step_seconds = plan.updates ? (plan.update_seconds + plan.simulate_seconds) / plan.updates : 0.0;

  QuasistaticPlant plant(truth);
  const SurfaceChart& chart = *nominal.chart;
  if (!plant.Start(start_currents, &why)) return finish(Status::kNotConverged, "the start: " + why);
  PortableNormal normal(options.seed);
  std::vector<Vec3> true_tips;
  auto record_at = [&](const VectorXd& u, const ControlOutput* out, const Eigen::Vector2d& desired, int via_index) {
    TrackStepRecord s;
    s.currents = u;
    if (out) {
      s.bias = out->bias;
      s.jacobian_correction = out->jacobian_correction;
      s.normal_offset = out->normal_offset;
      s.estimated_force = out->estimated_force;
    }
    s.sticking = !plant.state().contacts.empty() && plant.state().contacts[0].sticking;
    s.true_tip = plant.state().tip;
    s.true_surface = plant.SurfaceCoordinates(chart);
    s.desired = desired;
    s.error = DistanceToPolyline(via, s.true_surface);
    s.in_contact = plant.state().in_contact;
    s.contact_force = plant.state().contact_force;
    s.via_index = via_index;
    true_tips.push_back(s.true_tip);
    run.steps.push_back(std::move(s));
  };
  auto record = [&](int k, const VectorXd& u, const ControlOutput* out) {
    record_at(u, out, plan.steps[k].surface, plan.steps[k].via_index);
  };
  record(0, start_currents, nullptr);
  int base = 0;  // the run's step of the controller's first step
  if (options.settle && !options.settle_oracle) {
    if (!controller.BeginSettle(&why)) return finish(Status::kInvalidRequest, "the settle: " + why);
    for (bool settled = false; !settled;) {
      const int r = static_cast<int>(run.steps.size()) - 1;
      const Vec3 measured = true_tips[std::max(0, r - options.controller.delay)] + normal.Next3(options.noise);
      run.steps[r].measured_tip = measured;
      const bool arrives = r % options.period_steps == 0;
      VectorXd u;
      const auto tc = Clock::now();
      if (!controller.SettleStep(arrives ? &measured : nullptr, &u, &settled, &why)) {
        return finish(Status::kUnreachable, "the settle: " + why);
      }
      run.control_seconds += Seconds(tc);
      if (settled) break;
      if (!plant.Step(u, &why)) {
        return finish(Status::kNotConverged, "the settle's step " + std::to_string(r + 1) + " (" +
                                                 controller.settle_phase() + "): " + why);
      }
      record_at(u, nullptr, via[0], -1);
    }
    if (!plant.state().in_contact) {
      return finish(Status::kUnreachable, "the settle ended with the plant's tip off its surface, at " +
                                              Millimetres(run.steps.back().true_surface) + ", " +
                                              std::to_string(1e3 * -plant.state().contact_gap) + " mm off it");
    }
    base = static_cast<int>(run.steps.size()) - 1;
    run.first_path_step = base;
    run.steps.back().via_index = plan.steps[controller.first_step()].via_index;
    run.steps.back().desired = plan.steps[controller.first_step()].surface;
  } else if (options.settle_oracle) {
    PlanResult oracle;
    if (!PlanOnPlant(nominal, truth, start_currents, via, options.controller.plan, &oracle, &why)) {
      return finish(Status::kInvalidRequest, "the settle: " + why);
    }
    if (oracle.first_path_step < 0) {
      return finish(Status::kUnreachable, "the settle: Algorithm 1 on the plant itself does not bring its tip to via point 0 (" +
                                              std::string(StatusName(oracle.status)) + ": " + oracle.message + ")");
    }
    for (int s = 1; s <= oracle.first_path_step; ++s) {
      if (!plant.Step(oracle.steps[s].currents, &why)) {
        return finish(Status::kNotConverged, "the settle's step " + std::to_string(s) + ": " + why);
      }
      record_at(oracle.steps[s].currents, nullptr, via[0], -1);
    }
    if (!plant.state().in_contact) {
      return finish(Status::kUnreachable, "the settle ended with the plant's tip off its surface, at " +
                                              Millimetres(run.steps.back().true_surface));
    }
    if (!controller.StartOnPath(run.steps.back().currents, &why)) return finish(Status::kInvalidRequest, "the settle: " + why);
    for (int i = 0; i < options.settle_iterations; ++i) {
      VectorXd u;
      if (!controller.Settle(plant.state().tip + normal.Next3(options.noise), &u, &why)) {
        return finish(Status::kInvalidRequest, "the settle: " + why);
      }
      if (!plant.Step(u, &why)) return finish(Status::kNotConverged, "the settle's positioning: " + why);
      record_at(u, nullptr, via[0], -1);
    }
    if (!plant.state().in_contact) {
      return finish(Status::kUnreachable, "the settle's positioning lifted the plant's tip off its surface, at " +
                                              Millimetres(run.steps.back().true_surface));
    }
    base = static_cast<int>(run.steps.size()) - 1;
    run.first_path_step = base;
    run.steps.back().via_index = plan.steps[controller.first_step()].via_index;
    run.steps.back().desired = plan.steps[controller.first_step()].surface;
  }
  // The plant must stay on the surface from its first touch on the path (or the plan's
  // first path step) on: before, a plant whose surface is farther than the model's is still
  // on its way to it.
  bool touched = false;
  const int delay = options.controller.delay;
  const double sigma = options.controller.plan.step;
  const int k0 = controller.first_step();
  for (int k = k0; k < controller.num_steps(); ++k) {
    const int r = base + (k - k0);  // the run's step
    const Vec3 measured = true_tips[std::max(base, r - delay)] + normal.Next3(options.noise);
    run.steps[r].measured_tip = measured;
    ControlOutput out;
    const auto tc = Clock::now();
    const bool arrives = (k - k0) % options.period_steps == 0;
    if (!controller.Update(arrives ? &measured : nullptr, &out, &why)) {
      return finish(Status::kNotConverged, "step " + std::to_string(r + 1) + ": " + why);
    }
    run.control_seconds += Seconds(tc);
    ++run.control_steps;
    const auto ts = Clock::now();
    if (!plant.Step(out.currents, &why)) {
      return finish(Status::kNotConverged, "the plant's step " + std::to_string(r + 1) + " (heading for via point " +
                                               std::to_string(std::max(0, plan.steps[k + 1].via_index)) + ", desired " +
                                               Millimetres(plan.steps[k + 1].surface) + ", from the true tip at " +
                                               Millimetres(run.steps.back().true_surface) + ", " +
                                               plant.DescribeTip() + "): " + why);
    }
    run.plant_seconds += Seconds(ts);
    const Eigen::Vector2d before = run.steps.back().true_surface;
    record(k + 1, out.currents, &out);
    const TrackStepRecord& now = run.steps.back();
    const std::string where = "step " + std::to_string(r + 1) + " (heading for via point " +
                              std::to_string(std::max(0, now.via_index)) + ", desired " +
                              Millimetres(now.desired) + ")";
    if (now.via_index >= 0 && now.in_contact) touched = true;
    const bool must_touch = touched || (run.first_path_step >= 0 && r + 1 >= run.first_path_step);
    if (must_touch && !now.in_contact) {
      return finish(Status::kUnreachable, "the plant's tip left the surface at " + where + ": the true tip is at " +
                                              Millimetres(now.true_surface) + ", " +
                                              std::to_string(1e3 * -plant.state().contact_gap) + " mm off it");
    }
    if ((now.true_surface - before).norm() > options.snap_steps * sigma) {
      return finish(Status::kUnreachable, "the plant snapped at " + where + ": the true tip jumped " +
                                              std::to_string(1e3 * (now.true_surface - before).norm()) +
                                              " mm in one step, to " + Millimetres(now.true_surface));
    }
  }
  // The last step's measurement (delivered after the run), so every step has one.
  const int last = static_cast<int>(run.steps.size()) - 1;
  run.steps.back().measured_tip = true_tips[std::max(base, last - delay)] + normal.Next3(options.noise);
  return finish(Status::kOk, "");
}

void ToProto(const TrackResult& run, v1::TrackRun* out) {
  out->Clear();
  out->set_status(ToProto(run.status));
  out->set_message(run.message);
  for (const TrackStepRecord& s : run.steps) {
    v1::TrackStep* p = out->add_steps();
    AddVec(p->mutable_currents(), s.currents);
    AddVec(p->mutable_true_tip(), s.true_tip);
    p->mutable_true_surface()->set_y1(s.true_surface[0]);
    p->mutable_true_surface()->set_y2(s.true_surface[1]);
    AddVec(p->mutable_measured_tip(), s.measured_tip);
    p->mutable_desired()->set_y1(s.desired[0]);
    p->mutable_desired()->set_y2(s.desired[1]);
    p->set_error(s.error);
    p->set_in_contact(s.in_contact);
    p->set_contact_force(s.contact_force);
    p->set_via_index(static_cast<uint32_t>(std::max(0, s.via_index)));
    p->set_sticking(s.sticking);
    p->mutable_bias()->set_y1(s.bias[0]);
    p->mutable_bias()->set_y2(s.bias[1]);
    p->set_normal_offset(s.normal_offset);
    p->set_estimated_force(s.estimated_force);
    for (int a = 0; a < 4; ++a) p->add_jacobian_correction(s.jacobian_correction.data()[a]);
  }
  const double n = std::max(1, run.control_steps);
  out->set_control_step_seconds(run.control_seconds / n);
  out->set_plant_step_seconds(run.plant_seconds / n);
  out->set_plan_step_seconds(run.plan_step_seconds);
  out->set_first_path_step(run.first_path_step);
  out->set_rms_error(run.rms_error);
  out->set_max_error(run.max_error);
  out->set_solve_seconds(run.solve_seconds);
}

std::string TrackCsv(const TrackResult& run) {
  std::ostringstream os;
  os.precision(12);
  const int m = run.steps.empty() ? 0 : static_cast<int>(run.steps[0].currents.size());
  os << "step,via_index,in_contact,contact_force,desired_y1,desired_y2,true_y1,true_y2,error,"
        "true_x,true_y,true_z,measured_x,measured_y,measured_z,bias_y1,bias_y2,G11,G21,G12,G22,normal_offset,"
        "estimated_force,sticking";
  for (int k = 0; k < m; ++k) os << ",u_" << k + 1;
  os << "\n";
  for (size_t i = 0; i < run.steps.size(); ++i) {
    const TrackStepRecord& s = run.steps[i];
    os << i << "," << s.via_index << "," << (s.in_contact ? 1 : 0) << "," << s.contact_force << ","
       << s.desired[0] << "," << s.desired[1] << "," << s.true_surface[0] << "," << s.true_surface[1]
       << "," << s.error;
    for (int a = 0; a < 3; ++a) os << "," << s.true_tip[a];
    for (int a = 0; a < 3; ++a) os << "," << s.measured_tip[a];
    os << "," << s.bias[0] << "," << s.bias[1];
    for (int a = 0; a < 4; ++a) os << "," << s.jacobian_correction.data()[a];
    os << "," << s.normal_offset << "," << s.estimated_force << "," << (s.sticking ? 1 : 0);
    for (int k = 0; k < m; ++k) os << "," << s.currents[k];
    os << "\n";
  }
  return os.str();
}

bool PlotTrack(const TrackResult& run, const TrackResult* open_loop,
               const std::vector<Eigen::Vector2d>& via, const SurfaceChart& chart,
               const std::string& title, const std::string& path, std::string* why) {
  namespace fs = std::filesystem;
  const std::string ext = fs::path(path).extension().string();
  std::string terminal;
  if (ext == ".svg") {
    terminal = "svg size 1200,520 dynamic noenhanced background rgb 'white'";
  } else if (ext == ".png") {
    terminal = "png size 1200,520 noenhanced";
  } else {
    *why = "--plot: the file must end in .svg or .png (got '" + path + "')";
    return false;
  }
  const fs::path dir = MakePlotDirectory("track");
  auto write = [&](const TrackResult& r, const std::string& name) {
    std::ofstream f(dir / name);
    for (size_t i = 0; i < r.steps.size(); ++i) {
      const TrackStepRecord& s = r.steps[i];
      const Eigen::Vector2d m = chart.Coordinates(s.measured_tip);
      const bool on_path = r.first_path_step >= 0 && static_cast<int>(i) >= r.first_path_step;
      f << i << " " << 1e3 * s.true_surface[0] << " " << 1e3 * s.true_surface[1] << " " << 1e3 * m[0]
        << " " << 1e3 * m[1] << " " << 1e3 * s.error << " " << (on_path ? 1 : 0) << "\n";
    }
  };
  {
    std::ofstream v(dir / "via.dat");
    for (const Eigen::Vector2d& y : via) v << 1e3 * y[0] << " " << 1e3 * y[1] << "\n";
  }
  write(run, "closed.dat");
  if (open_loop) write(*open_loop, "open.dat");
  const std::string closed = "'" + (dir / "closed.dat").string() + "'";
  const std::string open = "'" + (dir / "open.dat").string() + "'";
  std::ostringstream gp;
  gp << "set terminal " << terminal << "\n"
     << "set output '" << path << "'\n"
     << "set multiplot layout 1,2 title '" << title << "'\n"
     << "set title 'tip on the surface (nominal chart)'\nset xlabel 'y1 (mm)'\nset ylabel 'y2 (mm)'\n"
     << "set size ratio -1\nset grid\nset key top left\n"
     << "plot '" << (dir / "via.dat").string()
     << "' using 1:2 with linespoints lw 2 pt 7 ps 0.5 lc rgb '#1f77b4' title 'desired path', ";
  if (open_loop) {
    gp << open << " using ($7==1?$2:1/0):3 with lines lw 1.5 lc rgb '#ff7f0e' title 'true tip, open loop', ";
  }
  gp << closed << " using ($7==1?$4:1/0):5 with points pt 1 ps 0.4 lc rgb '#999999' title 'measured', "
     << closed << " using ($7==1?$2:1/0):3 with lines lw 1.5 lc rgb '#d62728' title 'true tip, "
     << (open_loop ? "closed loop" : "this run") << "'\n"
     << "set size noratio\nset title 'true path error'\nset xlabel 'step'\nset ylabel 'error (mm)'\n"
     << "set key top right\nplot ";
  if (open_loop) gp << open << " using 1:($7==1?$6:1/0) with lines lw 1.5 lc rgb '#ff7f0e' title 'open loop', ";
  gp << closed << " using 1:($7==1?$6:1/0) with lines lw 1.5 lc rgb '#d62728' title '"
     << (open_loop ? "closed loop" : "this run") << "'\nunset multiplot\n";
  return RunGnuplot(dir, gp.str(), why);
}

}  // namespace cathplan
