// The general-purpose backends for eq. (3): Ipopt (interior point, exact Hessian or
// limited-memory) and NLopt (SLSQP; L-BFGS in free space). Each hides its adapter in its
// .cc for the duration of one solve.
#pragma once

#include <atomic>

#include "solver/equilibrium.h"

namespace cathplan {

/// An optional warm start: the multipliers of a nearby solution, one per contact point
/// (Ipopt's init_lambda).
struct WarmStart {
  bool enabled = false;
  VectorXd lambda;
};

/// Ipopt 3.11 with MUMPS. Debian's Ipopt is not thread-safe: every call holds one
/// process-wide mutex for the duration of OptimizeTNLP. `cancel`, when set, stops the
/// solve at the next iteration (status kNotConverged).
EquilibriumResult SolveWithIpopt(const Model& model, const VectorXd& u, const VectorXd& start,
                                 const EquilibriumOptions& options,
                                 const WarmStart& warm = {},
                                 const std::atomic<bool>* cancel = nullptr);

/// NLopt: SLSQP with one constraint per contact point, or L-BFGS when there is no surface.
/// NLopt returns no multipliers: they are the non-negative least-squares fit of eq. (8)
/// over the contacts on the surface.
EquilibriumResult SolveWithNlopt(const Model& model, const VectorXd& u, const VectorXd& start,
                                 const EquilibriumOptions& options);

}  // namespace cathplan
