// The one entry point for an equilibrium: picks the backend of options.solver.
//
// kDefault is Newton on the KKT conditions (kkt/newton.h) with Ipopt as the fallback when
// Newton does not converge; every other kind forces that backend. The result's `solver`
// says which one produced it.
#pragma once

#include <atomic>

#include "solver/backends.h"
#include "solver/equilibrium.h"

namespace cathplan {

/// Validates u and start (an INVALID_REQUEST result names the field), then solves eq. (3).
/// `lambda_start` is the contact force of the equilibrium `start` came from (warm start).
EquilibriumResult SolveEquilibrium(const Model& model, const VectorXd& u, const VectorXd& start,
                                   const EquilibriumOptions& options, double lambda_start = 0.0,
                                   const std::atomic<bool>* cancel = nullptr);

}  // namespace cathplan
