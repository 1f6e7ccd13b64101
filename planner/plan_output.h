// A plan's outputs: the Plan message, a CSV of the steps, and the plot (gnuplot).
#pragma once

#include <string>
#include <vector>

#include "cathplan/v1/cathplan.pb.h"
#include "planner/planner.h"

namespace cathplan {

void ToProto(const PlanResult& plan, v1::Plan* out);

/// step,via_index,in_contact,contact_force,y1,y2,tip_x,tip_y,tip_z,u_1..u_3m, then the tip's
/// friction: sticking,ratio,slip_margin,tangential_x..z, and contacts (touching), sliding.
std::string PlanCsv(const PlanResult& plan);

/// Draws the desired path (the via polyline) against the simulated tip path on the
/// surface, and the currents against the step (the analogue of the paper's Fig. 4), with
/// gnuplot into `path` (.svg or .png). False with a message if gnuplot fails.
bool PlotPlan(const PlanResult& plan, const std::vector<Eigen::Vector2d>& via,
              const std::string& title, const std::string& path, std::string* why);

}  // namespace cathplan
