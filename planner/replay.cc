#include "planner/replay.h"

#include <chrono>
#include <cmath>
#include <limits>

#include "solver/proto_conversions.h"

namespace cathplan {
namespace {

std::string StepName(size_t s) { return "plan.steps[" + std::to_string(s) + "]"; }

}  // namespace

SequenceOptions SequenceOptionsFor(SolverKind solver) {
  SequenceOptions o;
  if (solver == SolverKind::kIpopt || solver == SolverKind::kIpoptLbfgs) {
    o.backend = SequenceBackend::kIpopt;
  }
  return o;
}

bool PlanStepsFromProto(const Model& model, const v1::Plan& plan, std::vector<PlanStep>* steps,
                        std::string* why) {
  steps->clear();
  if (plan.steps_size() == 0) {
    *why = "plan.steps is empty: nothing to replay";
    return false;
  }
  for (int s = 0; s < plan.steps_size(); ++s) {
    const v1::PlanStep& p = plan.steps(s);
    if (p.currents_size() != model.num_currents()) {
      *why = StepName(s) + ".currents must have 3 x actuators = " +
             std::to_string(model.num_currents()) + " numbers (it has " +
             std::to_string(p.currents_size()) + ")";
      return false;
    }
    if (p.tip_size() != 0 && p.tip_size() != 3) {
      *why = StepName(s) + ".tip must have 3 numbers or none";
      return false;
    }
    PlanStep step;
    step.currents.resize(model.num_currents());
    for (int i = 0; i < p.currents_size(); ++i) {
      if (!std::isfinite(p.currents(i))) {
        *why = StepName(s) + ".currents[" + std::to_string(i) + "] must be a finite number";
        return false;
      }
      step.currents[i] = p.currents(i);
    }
    step.tip = Vec3::Constant(std::numeric_limits<double>::quiet_NaN());
    if (p.tip_size() == 3) {
      for (int i = 0; i < 3; ++i) {
        if (!std::isfinite(p.tip(i))) {
          *why = StepName(s) + ".tip[" + std::to_string(i) + "] must be a finite number";
          return false;
        }
        step.tip[i] = p.tip(i);
      }
    }
    step.via_index = static_cast<int>(p.via_index());
    step.desired = Eigen::Vector2d(p.desired().y1(), p.desired().y2());
    steps->push_back(std::move(step));
  }
  return true;
}

PlanResult ReplayPlan(const Model& model, const std::vector<PlanStep>& planned,
                      const SequenceOptions& options, const std::atomic<bool>* cancel) {
  const auto t0 = std::chrono::steady_clock::now();
  PlanResult plan;
  plan.friction = model.friction;
  for (const ContactPoint& c : model.contacts) plan.contact_names.push_back(c.name);
  auto finish = [&](Status status, const std::string& message) {
    plan.status = status;
    plan.message = message;
    double sum2 = 0.0;
    int count = 0;
    for (size_t s = 0; s < plan.steps.size(); ++s) {
      if (!planned[s].tip.allFinite()) continue;
      const double e = (plan.steps[s].tip - planned[s].tip).norm();
      sum2 += e * e;
      plan.max_error = std::max(plan.max_error, e);
      ++count;
    }
    plan.rms_error = count ? std::sqrt(sum2 / count) : 0.0;
    plan.solve_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    plan.simulate_seconds = plan.solve_seconds;
    return plan;
  };
  if (planned.empty()) return finish(Status::kInvalidRequest, "the plan has no steps");
  SequenceSolver sequence(model, options);
  int sliding_steps = 0;
  for (size_t s = 0; s < planned.size(); ++s) {
    if (cancel && cancel->load(std::memory_order_relaxed)) {
      return finish(Status::kNotConverged, "the replay was cancelled");
    }
    const EquilibriumResult r = s == 0 ? sequence.Start(planned[s].currents)
                                       : sequence.Step(planned[s].currents);
    if (r.status == Status::kInvalidRequest) return finish(r.status, StepName(s) + ": " + r.message);
    if (!r.is_success()) {
      return finish(Status::kNotConverged, "the equilibrium of " + StepName(s) + ": " +
                                               StatusName(r.status) + " (" + r.message + ")");
    }
    PlanStep step;
    step.currents = planned[s].currents;
    step.theta = r.theta;
    step.tip = r.tip;
    step.surface = r.surface_coords;
    step.via_index = planned[s].via_index;
    step.desired = planned[s].desired;
    step.in_contact = r.in_contact;
    step.contact_force = r.contact_force;
    step.contacts = r.contacts;
    for (const ContactState& c : r.contacts) {
      if (c.in_contact && !c.sticking && c.tangential.squaredNorm() > 0.0) {
        ++sliding_steps;
        break;
      }
    }
    plan.steps.push_back(std::move(step));
  }
  return finish(Status::kOk, model.friction.enabled()
                                 ? std::to_string(sliding_steps) + " of " +
                                       std::to_string(planned.size()) + " steps slide"
                                 : "");
}

bool ResultFromProto(const Model& model, const v1::Equilibrium& previous, EquilibriumResult* out,
                     std::string* why) {
  *out = EquilibriumResult();
  if (previous.theta_size() != model.num_dofs()) {
    *why = "previous.theta must have 3 x joints = " + std::to_string(model.num_dofs()) +
           " numbers (it has " + std::to_string(previous.theta_size()) + ")";
    return false;
  }
  out->theta.resize(model.num_dofs());
  for (int i = 0; i < previous.theta_size(); ++i) {
    if (!std::isfinite(previous.theta(i))) {
      *why = "previous.theta[" + std::to_string(i) + "] must be a finite number";
      return false;
    }
    out->theta[i] = previous.theta(i);
  }
  out->status = FromProto(previous.status());
  out->contacts.assign(model.num_contacts(), ContactState());
  for (int c = 0; c < previous.contacts_size(); ++c) {
    const v1::Contact& pc = previous.contacts(c);
    const std::string field = "previous.contacts[" + std::to_string(c) + "]";
    int k = -1;
    for (int j = 0; j < model.num_contacts(); ++j) {
      if (model.contacts[j].name == pc.point()) k = j;
    }
    if (k < 0) {
      *why = field + ".point '" + pc.point() + "' is not a contact point of the model";
      return false;
    }
    if (pc.position_size() != 3 || (pc.tangential_size() != 0 && pc.tangential_size() != 3)) {
      *why = field + ": position must have 3 numbers and tangential 3 or none";
      return false;
    }
    ContactState& st = out->contacts[k];
    bool finite = std::isfinite(pc.force()) && pc.force() >= 0.0;
    for (int i = 0; i < 3; ++i) {
      st.position[i] = pc.position(i);
      st.tangential[i] = pc.tangential_size() == 3 ? pc.tangential(i) : 0.0;
      finite = finite && std::isfinite(st.position[i]) && std::isfinite(st.tangential[i]);
    }
    if (!finite) {
      *why = field + ": force (>= 0), position and tangential must be finite numbers";
      return false;
    }
    st.in_contact = pc.in_contact();
    st.force = pc.force();
    st.sticking = pc.sticking();
    st.gap = pc.gap();
  }
  return true;
}

EquilibriumResult EquilibriumAfter(const Model& model, const VectorXd& u,
                                   const EquilibriumResult& previous,
                                   const SequenceOptions& options) {
  SequenceSolver sequence(model, options);
  sequence.set_state(SequenceSolver::StateFromResult(previous));
  return sequence.Step(u);
}

void NoteFrictionless(const Model& model, EquilibriumResult* result) {
  if (!model.friction.enabled() || result->frictional) return;
  result->message += (result->message.empty() ? "" : "; ") +
                     std::string("frictionless: one equilibrium from nothing has no contact "
                                 "history (friction acts in sequences: previous, plan, replay)");
}

}  // namespace cathplan
