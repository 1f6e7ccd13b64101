// Sequences outside the planner: a plan's currents executed on a model (the paper's
// open-loop experiment), and one equilibrium that continues an earlier answer's contact
// state (contact.md § Friction). Both run on the sequence solver (kkt/sequence.h); the
// command line and the server call these, so their answers are the same.
#pragma once

#include <atomic>
#include <string>
#include <vector>

#include "cathplan/v1/cathplan.pb.h"
#include "kkt/sequence.h"
#include "planner/planner.h"

namespace cathplan {

/// Executes the currents of `planned` (steps[0] is the start, solved from the straight
/// catheter without friction: nothing has touched before) in order on `model`. The result
/// has one step per planned step with the currents, the equilibrium that results, its
/// contacts, and the planned via_index; rms_error / max_error are the distances of the
/// tips from the planned ones (m) over every step. Stops at the first step whose
/// equilibrium fails (NOT_CONVERGED naming it), keeping the steps before.
PlanResult ReplayPlan(const Model& model, const std::vector<PlanStep>& planned,
                      const SequenceOptions& options,
                      const std::atomic<bool>* cancel = nullptr);

/// The planned steps of a Plan message: currents (3 per actuator, finite) and tips.
/// False with *why naming the step and field.
bool PlanStepsFromProto(const Model& model, const v1::Plan& plan, std::vector<PlanStep>* steps,
                        std::string* why);

/// The contact state of an earlier answer, for the model: theta (3n) and every listed
/// contact by its point name. False with *why naming what does not fit the model.
bool ResultFromProto(const Model& model, const v1::Equilibrium& previous,
                     EquilibriumResult* out, std::string* why);

/// One equilibrium at u continuing `previous` (a step of the sequence solver from its
/// contact state, starting at its theta).
EquilibriumResult EquilibriumAfter(const Model& model, const VectorXd& u,
                                   const EquilibriumResult& previous,
                                   const SequenceOptions& options);

/// Appends to a result of one equilibrium from nothing, on a model with friction, that
/// friction did not act (contact.md: one equilibrium from nothing is frictionless).
void NoteFrictionless(const Model& model, EquilibriumResult* result);

/// The sequence options of a request's solver name: ipopt selects the Ipopt backend,
/// everything else Newton (with the Ipopt fallback).
SequenceOptions SequenceOptionsFor(SolverKind solver);

}  // namespace cathplan
