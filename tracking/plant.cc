#include "tracking/plant.h"

namespace cathplan {

SequenceOptions QuasistaticPlant::DefaultOptions() {
  SequenceOptions o;
  o.equilibrium.check_stability = true;
  return o;
}

QuasistaticPlant::QuasistaticPlant(const Model& truth, const SequenceOptions& options)
    : sequence_(truth, options) {}

bool QuasistaticPlant::Start(const VectorXd& u0, std::string* why) {
  if (u0.size() != model().num_currents()) {
    *why = "the start currents have " + std::to_string(u0.size()) + " numbers, the plant needs " +
           std::to_string(model().num_currents());
    return false;
  }
  EquilibriumResult r = sequence_.Start(u0);
  if (!r.is_success()) {
    *why = std::string("the plant's equilibrium: ") + StatusName(r.status) + " (" + r.message + ")";
    return false;
  }
  eq_ = std::move(r);
  return true;
}

bool QuasistaticPlant::Step(const VectorXd& u, std::string* why) {
  EquilibriumResult r = sequence_.Step(u);
  if (!r.is_success()) {
    *why = std::string("the plant's equilibrium: ") + StatusName(r.status) + " (" + r.message + ")";
    return false;
  }
  eq_ = std::move(r);
  return true;
}

}  // namespace cathplan
