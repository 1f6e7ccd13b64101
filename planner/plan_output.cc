#include "planner/plan_output.h"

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
    for (size_t k = 0; k < s.contacts.size(); ++k) {
      if (s.contacts[k].in_contact) ContactToProto(plan, static_cast<int>(k), s.contacts[k], p->add_contacts());
    }
  }
  out->set_rms_error(plan.rms_error);
  out->set_max_error(plan.max_error);
  out->set_solve_seconds(plan.solve_seconds);
}

std::string PlanCsv(const PlanResult& plan) {
  std::ostringstream os;
  os.precision(12);
  const int m = plan.steps.empty() ? 0 : static_cast<int>(plan.steps[0].currents.size());
  os << "step,via_index,in_contact,contact_force,y1,y2,tip_x,tip_y,tip_z";
  for (int k = 0; k < m; ++k) os << ",u_" << k + 1;
  os << ",sticking,ratio,slip_margin,tangential_x,tangential_y,tangential_z,contacts,sliding\n";
  for (size_t s = 0; s < plan.steps.size(); ++s) {
    const PlanStep& p = plan.steps[s];
    os << s << "," << p.via_index << "," << (p.in_contact ? 1 : 0) << "," << p.contact_force << ","
       << p.surface[0] << "," << p.surface[1] << "," << p.tip[0] << "," << p.tip[1] << "," << p.tip[2];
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
