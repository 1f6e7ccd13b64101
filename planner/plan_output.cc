#include "planner/plan_output.h"

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <unistd.h>
#include <fstream>
#include <sstream>

#include "planner/gnuplot.h"
#include "solver/proto_conversions.h"

namespace cathplan {

namespace {

// As ToProto(Model, k, ContactState) but without the model: the name and the chart
// coordinates come from the plan (names of the model's contact points are "tip" first).
void ContactToProto(const PlanResult& plan, int k, const ContactState& c, v1::Contact* out) {
  out->set_point(k < static_cast<int>(plan.contact_names.size()) ? plan.contact_names[k] : (k == 0 ? "tip" : "contact " + std::to_string(k)));
  out->set_in_contact(c.in_contact);
  out->set_force(c.force);
  for (int i = 0; i < 3; ++i) out->add_tangential(c.tangential[i]);
  out->set_sticking(c.sticking);
  const double ft = c.tangential.norm();
  out->set_ratio(c.force > 0.0 ? ft / c.force : 0.0);
  out->set_slip_margin(plan.friction.mu_s * c.force - ft);
  for (int i = 0; i < 3; ++i) out->add_position(c.position[i]);
  out->set_gap(c.gap);
  out->set_degenerate(c.degenerate);
}

}  // namespace

void ToProto(const PlanResult& plan, v1::Plan* out) {
  out->Clear();
  out->set_status(ToProto(plan.status));
  out->set_message(plan.message);
  for (const PlanStep& s : plan.steps) {
    v1::PlanStep* p = out->add_steps();
    for (int i = 0; i < s.currents.size(); ++i) p->add_currents(s.currents[i]);
    for (int i = 0; i < s.theta.size(); ++i) p->add_theta(s.theta[i]);
    for (int i = 0; i < 3; ++i) p->add_tip(s.tip[i]);
    p->mutable_surface()->set_y1(s.surface[0]);
    p->mutable_surface()->set_y2(s.surface[1]);
    // The approach phase heads for via point 0.
    p->set_via_index(static_cast<uint32_t>(std::max(0, s.via_index)));
    p->set_in_contact(s.in_contact);
    p->set_contact_force(s.contact_force);
    p->set_internal_motion(s.internal_motion);
    p->mutable_desired()->set_y1(s.desired[0]);
    p->mutable_desired()->set_y2(s.desired[1]);
    for (size_t k = 0; k < s.contacts.size(); ++k) {
      if (s.contacts[k].in_contact) ContactToProto(plan, static_cast<int>(k), s.contacts[k], p->add_contacts());
    }
  }
  out->set_rms_error(plan.rms_error);
  out->set_max_error(plan.max_error);
  out->set_solve_seconds(plan.solve_seconds);
  out->set_force_policy(plan.force_policy);
}

bool FromProto(const v1::PlanRequest& request, PlanOptions* options, std::string* why) {
  PlanOptions o;
  if (request.step() != 0.0) o.step = request.step();
  if (request.alpha() != 0.0) o.alpha = request.alpha();
  if (request.has_gamma()) o.gamma = request.gamma();
  if (request.max_steps() != 0) o.max_steps = static_cast<int>(std::min<uint32_t>(request.max_steps(), 1u << 30));
  o.max_current = request.max_current();
  switch (request.force_policy()) {
    case v1::FORCE_POLICY_UNSPECIFIED:
    case v1::FORCE_POLICY_FLOOR: o.force_policy = ForcePolicy::kFloor; break;
    case v1::FORCE_POLICY_BAND: o.force_policy = ForcePolicy::kBand; break;
    case v1::FORCE_POLICY_TARGET: o.force_policy = ForcePolicy::kTarget; break;
    case v1::FORCE_POLICY_NONE: o.force_policy = ForcePolicy::kNone; break;
    default:
      *why = "force_policy " + std::to_string(static_cast<int>(request.force_policy())) +
             " is not a known ForcePolicy value";
      return false;
  }
  o.force_floor = request.force_floor();
  o.force_min = request.force_min();
  o.force_max = request.force_max();
  o.force_target = request.force_target();
  if (request.force_rate() != 0.0) o.force_rate = request.force_rate();
  if (request.force_slack() != 0.0) o.force_slack = request.force_slack();
  if (request.has_relaxation()) o.relaxation = request.relaxation();
  if (request.stall_steps() != 0) o.stall_steps = static_cast<int>(std::min<uint32_t>(request.stall_steps(), 1u << 30));
  switch (request.kkt_backend()) {
    case v1::KKT_BACKEND_UNSPECIFIED: o.backend = KktBackend::kAuto; break;
    case v1::KKT_BACKEND_DENSE: o.backend = KktBackend::kDense; break;
    case v1::KKT_BACKEND_STRUCTURED: o.backend = KktBackend::kStructured; break;
    case v1::KKT_BACKEND_SPARSE: o.backend = KktBackend::kSparse; break;
    default:
      *why = "kkt_backend " + std::to_string(static_cast<int>(request.kkt_backend())) +
             " is not a known KktBackend value";
      return false;
  }
  *options = o;
  return true;
}

std::string PlanCsv(const PlanResult& plan) {
  std::ostringstream os;
  os.precision(12);
  const int m = plan.steps.empty() ? 0 : static_cast<int>(plan.steps[0].currents.size());
  os << "step,via_index,in_contact,contact_force,y1,y2,tip_x,tip_y,tip_z,internal_motion,desired_y1,desired_y2";
  for (int k = 0; k < m; ++k) os << ",u_" << k + 1;
  os << ",sticking,ratio,slip_margin,tangential_x,tangential_y,tangential_z,contacts,sliding\n";
  for (size_t s = 0; s < plan.steps.size(); ++s) {
    const PlanStep& p = plan.steps[s];
    os << s << "," << p.via_index << "," << (p.in_contact ? 1 : 0) << "," << p.contact_force << ","
       << p.surface[0] << "," << p.surface[1] << "," << p.tip[0] << "," << p.tip[1] << "," << p.tip[2] << ","
       << p.internal_motion << "," << p.desired[0] << "," << p.desired[1];
    for (int k = 0; k < m; ++k) os << "," << p.currents[k];
    // The tip's friction, and how many contact points touch and how many of them slide.
    const ContactState tip = p.contacts.empty() ? ContactState() : p.contacts[0];
    const double ft = tip.tangential.norm();
    int touching = 0, sliding = 0;
    for (const ContactState& c : p.contacts) {
      touching += c.in_contact;
      sliding += c.in_contact && !c.sticking && c.tangential.squaredNorm() > 0.0;
    }
    os << "," << (tip.sticking ? 1 : 0) << "," << (tip.force > 0.0 ? ft / tip.force : 0.0) << ","
       << (tip.in_contact ? plan.friction.mu_s * tip.force - ft : 0.0) << "," << tip.tangential[0]
       << "," << tip.tangential[1] << "," << tip.tangential[2] << "," << touching << "," << sliding;
    os << "\n";
  }
  return os.str();
}

bool PlotPlan(const PlanResult& plan, const std::vector<Eigen::Vector2d>& via,
              const std::string& title, const std::string& path, std::string* why) {
  namespace fs = std::filesystem;
  const std::string ext = fs::path(path).extension().string();
  std::string terminal;
  if (ext == ".svg") {
    terminal = "svg size 1100,480 dynamic noenhanced background rgb 'white'";
  } else if (ext == ".png") {
    terminal = "png size 1100,480 noenhanced";
  } else {
    *why = "--plot: the file must end in .svg or .png (got '" + path + "')";
    return false;
  }
  const fs::path dir = MakePlotDirectory("plot");
  {
    std::ofstream v(dir / "via.dat"), p(dir / "path.dat"), c(dir / "currents.dat");
    for (const Eigen::Vector2d& y : via) v << 1e3 * y[0] << " " << 1e3 * y[1] << "\n";
    for (size_t s = 0; s < plan.steps.size(); ++s) {
      const PlanStep& st = plan.steps[s];
      const bool on_path = plan.first_path_step >= 0 && static_cast<int>(s) >= plan.first_path_step;
      p << 1e3 * st.surface[0] << " " << 1e3 * st.surface[1] << " " << (on_path ? 1 : 0) << "\n";
      c << s;
      for (int k = 0; k < st.currents.size(); ++k) c << " " << st.currents[k];
      c << "\n";
    }
  }
  const int m = plan.steps.empty() ? 0 : static_cast<int>(plan.steps[0].currents.size());
  std::ostringstream gp;
  gp << "set terminal " << terminal << "\n"
     << "set output '" << path << "'\n"
     << "set multiplot layout 1,2 title '" << title << "'\n"
     << "set title 'tip on the surface'\nset xlabel 'y1 (mm)'\nset ylabel 'y2 (mm)'\n"
     << "set size ratio -1\nset grid\nset key top left\n"
     << "plot '" << (dir / "via.dat").string() << "' using 1:2 with linespoints lw 2 pt 7 ps 0.5 lc rgb '#1f77b4' title 'desired path', "
     << "'" << (dir / "path.dat").string() << "' using ($3==0?$1:1/0):2 with lines dt 2 lc rgb '#999999' title 'approach', "
     << "'" << (dir / "path.dat").string() << "' using ($3==1?$1:1/0):2 with lines lw 1.5 lc rgb '#d62728' title 'simulated tip'\n"
     << "set size noratio\nset title 'coil currents'\nset xlabel 'step'\nset ylabel 'current (A)'\nset key outside right\n"
     << "plot ";
  for (int k = 0; k < m; ++k) {
    gp << (k ? ", " : "") << "'" << (dir / "currents.dat").string() << "' using 1:" << k + 2
       << " with lines lw 1.5 title 'u" << k + 1 << "'";
  }
  gp << "\nunset multiplot\n";
  return RunGnuplot(dir, gp.str(), why);
}

}  // namespace cathplan
