// A plan's outputs: the Plan message, a CSV of the steps, and the plot (gnuplot).
#pragma once

#include <string>
#include <vector>

#include "cathplan/v1/cathplan.pb.h"
#include "planner/planner.h"

namespace cathplan {

void ToProto(const PlanResult& plan, v1::Plan* out);

/// The planner's options of a PlanRequest, every interface's one reading of it: a field
/// left out (0, or absent for the proto3 `optional` gamma and relaxation) reads as
/// PlanOptions' default. False with a message naming the field for an enum value that is
/// not known; the numbers are then checked by PlanOptions::IsValid.
bool FromProto(const v1::PlanRequest& request, PlanOptions* options, std::string* why);

/// step,via_index,in_contact,contact_force (N),y1,y2 (m),tip_x,tip_y,tip_z (m),
/// internal_motion (rad),desired_y1,desired_y2 (m),u_1..u_3m (A), then the tip's friction:
/// sticking,ratio,slip_margin,tangential_x..z (N), and contacts (touching), sliding.
std::string PlanCsv(const PlanResult& plan);

/// Draws the desired path (the via polyline) against the simulated tip path on the
/// surface, and the currents against the step (the analogue of the paper's Fig. 4), with
/// gnuplot into `path` (.svg or .png). False with a message if gnuplot fails.
bool PlotPlan(const PlanResult& plan, const std::vector<Eigen::Vector2d>& via,
              const std::string& title, const std::string& path, std::string* why);

}  // namespace cathplan
