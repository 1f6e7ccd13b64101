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
/// `lambda_start` holds the contact forces of the equilibrium `start` came from, one per
/// contact point (warm start; empty: none).
EquilibriumResult SolveEquilibrium(const Model& model, const VectorXd& u, const VectorXd& start,
                                   const EquilibriumOptions& options, const VectorXd& lambda_start,
                                   const std::atomic<bool>* cancel = nullptr);
/// The same with only the tip's contact force known (0: none).
EquilibriumResult SolveEquilibrium(const Model& model, const VectorXd& u, const VectorXd& start,
                                   const EquilibriumOptions& options, double lambda_tip = 0.0,
                                   const std::atomic<bool>* cancel = nullptr);

}  // namespace cathplan
