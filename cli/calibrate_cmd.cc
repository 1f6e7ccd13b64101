#include "cli/calibrate_cmd.h"

#include <algorithm>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <sstream>

#include "calibration/calibrate.h"
#include "cli/cli_common.h"
#include "planner/gnuplot.h"
#include "proto/json.h"

namespace cathplan::cli {
namespace {

std::vector<std::string> Groups(const std::string& fit, const Model& model) {
  return SplitGroups(fit, model);
}

// Residual norms before and after, one point per observation (mm).
bool PlotResiduals(const CalibrationResult& r, const std::string& path, std::string* why) {
  const auto dir = MakePlotDirectory("calibrate");
  {
    std::ofstream f(dir / "res.dat");
    for (size_t i = 0; i < r.residual_before.size(); ++i) {
      f << i << " " << 1e3 * r.residual_before[i].norm() << " " << 1e3 * r.residual_after[i].norm() << " "
        << (r.down_weighted[i] ? 1e3 * r.residual_after[i].norm() : -1.0) << "\n";
    }
  }
  const std::string data = (dir / "res.dat").string();
  const bool png = path.size() > 4 && path.substr(path.size() - 4) == ".png";
  std::ostringstream s;
  s << "set terminal " << (png ? "png size 900,500 noenhanced" : "svg size 900,500 noenhanced background rgb 'white'") << "\n"
    << "set output '" << path << "'\n"
    << "set title 'calibration residuals |predicted - measured| (rms " << 1e3 * r.rms_before << " mm before, "
    << 1e3 * r.rms_after << " mm after)'\n"
    << "set xlabel 'observation'\nset ylabel 'mm'\nset logscale y\nset key top right\n"
    << "plot '" << data << "' using 1:2 with points pt 7 ps 0.6 title 'nominal model', "
    << "'" << data << "' using 1:3 with points pt 7 ps 0.6 title 'fitted model', "
    << "'" << data << "' using 1:($4 > 0 ? $4 : 1/0) with points pt 6 ps 1.5 lc rgb 'red' title 'down-weighted'\n";
  return RunGnuplot(dir, s.str(), why);
}

int RunCalibrate(const CalibrationCommands& c) {
  v1::Model proto;
  Model model;
  LoadModelOrThrow(c.model, &proto, &model);
  std::vector<TipObservation> obs;
  std::string why;
  if (!ParseObservationsCsv(ReadFile(c.observations), model.num_currents(), c.observations, &obs, &why)) {
    throw BadInput("--observations " + why);
  }
  CalibrationOptions options;
  options.groups = Groups(c.fit, model);
  options.noise = c.noise;
  options.loss = c.loss;
  const CalibrationResult r = Calibrate(proto, model, obs, options);
  if (r.status == Status::kInvalidRequest) throw BadInput(r.message);
  if (r.status != Status::kOk) {
    std::cerr << "cathplan calibrate: " << StatusName(r.status) << ": " << r.message << "\n";
    return kExitNotOk;
  }
  v1::CalibrationReport report;
  ToProto(r, &report);
  if (!c.out.empty()) WriteFileOrThrow(c.out, proto::PrintJson(r.fitted) + "\n", "--out");
  if (!c.report.empty()) {
    WriteFileOrThrow(c.report, proto::PrintJson(report) + "\n", "--report");
  } else if (c.out.empty()) {
    std::cout << proto::PrintJson(report) << std::endl;
  }
  std::fprintf(stderr, "cathplan calibrate: %s\n", r.message.c_str());
  for (size_t j = 0; j < r.info.size(); ++j) {
    if (r.identifiable[j]) {
      std::fprintf(stderr, "  %-24s %12.6g -> %12.6g +- %.3g %s\n", r.info[j].name.c_str(), r.initial[j],
                   r.value[j], r.standard_error[j], r.info[j].unit.c_str());
    } else {
      std::fprintf(stderr, "  %-24s %12.6g    not identifiable from these data (held)\n",
                   r.info[j].name.c_str(), r.initial[j]);
    }
  }
  for (const auto& d : r.unidentifiable) {
    std::fprintf(stderr, "  undetermined direction: %s\n", d.description().c_str());
  }
  for (size_t i = 0; i < r.down_weighted.size(); ++i) {
    if (!r.down_weighted[i]) continue;
    std::fprintf(stderr, "  down-weighted: observation %zu (line %d), residual %.3f mm\n", i, obs[i].line,
                 1e3 * r.residual_after[i].norm());
  }
  std::fprintf(stderr, "  residual rms %.4f mm (max %.4f) before, %.4f mm (max %.4f) after; %.0f ms\n",
               1e3 * r.rms_before, 1e3 * r.max_before, 1e3 * r.rms_after, 1e3 * r.max_after, 1e3 * r.solve_seconds);
  if (!c.plot.empty()) {
    if (!PlotResiduals(r, c.plot, &why)) {
      std::cerr << "cathplan: " << why << "\n";
      return kExitNotOk;
    }
  }
  return kExitOk;
}

int RunDesign(const CalibrationCommands& c) {
  v1::Model proto;
  Model model;
  LoadModelOrThrow(c.model, &proto, &model);
  DesignOptions options;
  options.groups = Groups(c.fit, model);
  options.count = c.count;
  options.max_current = c.max_current;
  options.noise = c.noise;
  options.seed = c.seed;
  options.candidates = c.candidates;
  if (c.candidates < c.count) throw BadInput("--candidates must be >= --count");
  const ExperimentDesign d = DesignExperiment(proto, model, options);
  if (d.status == Status::kInvalidRequest) throw BadInput(d.message);
  if (d.status != Status::kOk) {
    std::cerr << "cathplan design-experiment: " << StatusName(d.status) << ": " << d.message << "\n";
    return kExitNotOk;
  }
  std::ostringstream csv;
  csv.precision(17);
  for (int i = 0; i < model.num_currents(); ++i) csv << (i ? "," : "") << "u" << i + 1;
  csv << "\n";
  for (const VectorXd& u : d.currents) {
    for (int i = 0; i < u.size(); ++i) csv << (i ? "," : "") << u[i];
    csv << "\n";
  }
  if (c.out.empty()) {
    std::cout << csv.str();
  } else {
    WriteFileOrThrow(c.out, csv.str(), "--out");
  }
  const int contacts = std::count(d.in_contact.begin(), d.in_contact.end(), true);
  std::fprintf(stderr, "cathplan design-experiment: %s; %d in contact, %zu in free space\n", d.message.c_str(),
               contacts, d.currents.size() - contacts);
  std::fprintf(stderr, "  expected standard errors at noise %.3g m:\n", c.noise);
  for (size_t j = 0; j < d.info.size(); ++j) {
    if (d.identifiable[j]) {
      std::fprintf(stderr, "  %-24s %.4g %s\n", d.info[j].name.c_str(), d.expected_standard_error[j],
                   d.info[j].unit.c_str());
    } else {
      std::fprintf(stderr, "  %-24s not identifiable\n", d.info[j].name.c_str());
    }
  }
  return kExitOk;
}

}  // namespace

void AddCalibrationCommands(CLI::App* app, CalibrationCommands* c) {
  c->calibrate = app->add_subcommand("calibrate", "fit model parameters to observed tips (calibration.md)");
  c->calibrate->add_option("model", c->model, "model file (JSON) or bundled model name")->required();
  c->calibrate->add_option("--observations", c->observations, "OBS.csv: header, then u1..u3m,x,y,z[,sigma] a line")->required();
  c->calibrate->add_option("--fit", c->fit, "groups: rest,rest-curvature,surface,stiffness,moment,field,base (default: rest-curvature,stiffness and surface when there is one)");
  c->calibrate->add_option("--noise", c->noise, "default sigma of a measurement (m)")->capture_default_str();
  c->calibrate->add_option("--loss", c->loss, "robust loss: huber|cauchy|none")->check(CLI::IsMember({"huber", "cauchy", "none"}))->capture_default_str();
  c->calibrate->add_option("--out", c->out, "write the fitted model (JSON) here");
  c->calibrate->add_option("--report", c->report, "write the CalibrationReport (JSON) here (default: standard output when no --out)");
  c->calibrate->add_option("--plot", c->plot, "draw the residuals before and after (.svg or .png, with gnuplot)");

  c->design = app->add_subcommand("design-experiment", "D-optimal currents for a calibration (calibration.md)");
  c->design->add_option("model", c->model, "model file (JSON) or bundled model name")->required();
  c->design->add_option("--fit", c->fit, "groups, as for calibrate");
  c->design->add_option("--count", c->count, "how many current vectors")->required();
  c->design->add_option("--max-current", c->max_current, "bound on every coil's current (A); 0: from the model (0.5 rad of bending)")->capture_default_str();
  c->design->add_option("--noise", c->noise, "sigma of a measurement (m), for the expected standard errors")->capture_default_str();
  c->design->add_option("--seed", c->seed, "random candidates' seed")->capture_default_str();
  c->design->add_option("--candidates", c->candidates, "random candidate currents")->capture_default_str();
  c->design->add_option("--out", c->out, "write the plan (CSV: u1..u3m a line) here instead of standard output");
}

int RunCalibrationCommands(const CalibrationCommands& c) {
  if (c.calibrate->parsed()) return RunCalibrate(c);
  if (c.design->parsed()) return RunDesign(c);
  return -1;
}

}  // namespace cathplan::cli
