// The experiment's side that the controller never sees (README § Closed-loop tracking):
// the plant's own plan (the oracle: what Algorithm 1 does with a perfect model, a bound on
// what any controller of the nominal model can hope for) and the settle, which brings the
// plant's tip onto its surface at via point 0 before the tracked path starts, as an
// operator positions the catheter under imaging before an experiment.
#pragma once

#include <string>
#include <vector>

#include "planner/planner.h"

namespace cathplan {

/// The nominal chart's via points read in the plant's chart: each nominal chart point in
/// space (o + e1 y1 + e2 y2), projected onto the plant's surface along its gradient
/// (ProjectViaPoints). The plants of the experiment move the plane's point, which is the
/// origin of their own chart, so the same numbers name other places in the two charts.
bool ViaInPlantChart(const Model& nominal, const Model& truth, const std::vector<Eigen::Vector2d>& via,
                     std::vector<Eigen::Vector2d>* out, std::string* why);

/// Algorithm 1 on the plant itself (its friction included, as PlanPath plans on friction)
/// along the nominal via points read in its chart: the oracle. False with *why when the
/// via points cannot be read there; the plan's own status says whether it reached them.
bool PlanOnPlant(const Model& nominal, const Model& truth, const VectorXd& start_currents,
                 const std::vector<Eigen::Vector2d>& via, const PlanOptions& options, PlanResult* plan,
                 std::string* why);

}  // namespace cathplan
