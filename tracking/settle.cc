#include "tracking/settle.h"

namespace cathplan {

bool ViaInPlantChart(const Model& nominal, const Model& truth, const std::vector<Eigen::Vector2d>& via,
                     std::vector<Eigen::Vector2d>* out, std::string* why) {
  if (!nominal.chart) {
    *why = "the nominal model has no chart";
    return false;
  }
  std::vector<Vec3> points;
  points.reserve(via.size());
  const SurfaceChart& c = *nominal.chart;
  for (const Eigen::Vector2d& y : via) points.push_back(c.origin + y[0] * c.e1 + y[1] * c.e2);
  return ProjectViaPoints(truth, points, out, why);
}

bool PlanOnPlant(const Model& nominal, const Model& truth, const VectorXd& start_currents,
                 const std::vector<Eigen::Vector2d>& via, const PlanOptions& options, PlanResult* plan,
                 std::string* why) {
  std::vector<Eigen::Vector2d> via_plant;
  if (!ViaInPlantChart(nominal, truth, via, &via_plant, why)) {
    *why = "the via points on the plant's surface: " + *why;
    return false;
  }
  *plan = PlanPath(truth, start_currents, via_plant, options);
  return true;
}

}  // namespace cathplan
