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

/// How an Ipopt solve with a surface ends, once the interior point has converged
/// (solver/ipopt_solver.cc). The interior point leaves every contact a complementarity gap
/// s_k lambda_k ~ mu, so its answer is finished on the active set it names:
///  - kNewton (the default): Newton's active-set method on eq. (8) (kkt/newton.h) from the
///    interior point, its step QP dropping a contact whose force comes out negative and
///    taking in one pushed through the surface, all within one solve (PolishInteriorPoint);
///    where it does not end kOk, the kIpoptPolish rounds follow as before.
///  - kIpoptPolish: Ipopt re-solves with the active set as equalities, a new application a
///    round, dropping and adding contacts between rounds (at most 8). Independent of the
///    KKT module: the agreement tests' second opinion.
enum class IpoptFinish { kNewton, kIpoptPolish };

/// Ipopt 3.11 with MUMPS. Debian's Ipopt is not thread-safe: every call holds one
/// process-wide mutex for the duration of OptimizeTNLP (not during the Newton finish).
/// `cancel`, when set, stops the solve at the next iteration (status kNotConverged).
/// `result.iterations` counts Ipopt's iterations and the finish's.
EquilibriumResult SolveWithIpopt(const Model& model, const VectorXd& u, const VectorXd& start,
                                 const EquilibriumOptions& options,
                                 const WarmStart& warm = {},
                                 const std::atomic<bool>* cancel = nullptr,
                                 IpoptFinish finish = IpoptFinish::kNewton);

/// The kNewton finish of an interior point (theta, lambda: one multiplier per contact
/// point, >= 0): the contacts with lambda_k > max(gap_k, 0) (force in N against gap in m; at
/// the crossover both are ~sqrt(mu)) start as the active set, with those forces and the
/// others' zero, and SolveWithNewton (kkt/newton.h) converges from theta, at most
/// `max_iterations` iterations. Returns Newton's result (solver kNewton).
EquilibriumResult PolishInteriorPoint(const Model& model, const VectorXd& u, const VectorXd& theta,
                                      const VectorXd& lambda, const EquilibriumOptions& options,
                                      int max_iterations = 20);

/// NLopt's stopping tests. xtol_rel and ftol_rel are NLopt's own (0 switches one off, but
/// L-BFGS reads an ftol_rel of 0 as 1e-14; the defaults are what the library has always
/// used). NLopt's L-BFGS also stops, always, once
/// max_i |dF/dtheta_i| <= 1e-8 (a constant of its Luksan code): it sees the objective
/// F = objective_scale * U (J), so a scale s moves that test to |grad U|_inf <= 1e-8 / s.
/// NLopt has no test on the KKT residual, so `kkt_stop` > 0 adds one of ours: the solve
/// stops at the first evaluated point that is feasible (h <= kContactTolerance) and whose
/// scaled KKT residual of eq. (8), measured as FinishEquilibrium measures it (lambda
/// fitted as below), is at most kkt_stop.
struct NloptStopping {
  double xtol_rel = 1e-12;
  double ftol_rel = 1e-15;
  double objective_scale = 1.0;  // (1/J), > 0
  double kkt_stop = 0.0;
};

/// NLopt: SLSQP with one constraint per contact point, or L-BFGS when there is no surface.
/// NLopt returns no multipliers: they are the non-negative least-squares fit of eq. (8)
/// over the contacts on the surface.
EquilibriumResult SolveWithNlopt(const Model& model, const VectorXd& u, const VectorXd& start,
                                 const EquilibriumOptions& options,
                                 const NloptStopping& stopping = {});

}  // namespace cathplan
