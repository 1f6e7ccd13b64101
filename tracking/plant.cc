#include "tracking/plant.h"

#include "solver/backends.h"

namespace cathplan {

QuasistaticPlant::QuasistaticPlant(const Model& truth) : model_(truth), ws_(truth) {
  options_.check_stability = true;
}

bool QuasistaticPlant::Solve(const VectorXd& u, const VectorXd& start, const VectorXd& lambda,
                             std::string* why) {
  EquilibriumResult r = SolveWithNewton(model_, u, start, lambda, options_, ws_);
  if (!r.is_success()) {
    WarmStart warm{lambda.size() > 0 && lambda.maxCoeff() > 0.0, lambda};
    r = SolveWithIpopt(model_, u, start, options_, warm);
  }
  if (!r.is_success()) {
    *why = std::string("the plant's equilibrium: ") + StatusName(r.status) + " (" + r.message + ")";
    return false;
  }
  eq_ = std::move(r);
  return true;
}

bool QuasistaticPlant::Start(const VectorXd& u0, std::string* why) {
  if (u0.size() != model_.num_currents()) {
    *why = "the start currents have " + std::to_string(u0.size()) + " numbers, the plant needs " +
           std::to_string(model_.num_currents());
    return false;
  }
  return Solve(u0, VectorXd::Zero(model_.num_dofs()), VectorXd::Zero(model_.num_contacts()), why);
}

bool QuasistaticPlant::Step(const VectorXd& u, std::string* why) {
  const VectorXd lambda = eq_.contacts.empty() ? VectorXd::Zero(model_.num_contacts()) : eq_.lambda();
  return Solve(u, eq_.theta, lambda, why);
}

}  // namespace cathplan
