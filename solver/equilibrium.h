// The quasistatic equilibrium of eq. (3): options, result, and the shared finishing step.
//
//   minimise    U(theta, u)              (eq. 3a, model/kinematics.h)
//   subject to  h(theta) <= 0            (eq. 3b, the tip on the free side of the plane)
//
// from a given start (default: theta = 0, the straight catheter). A backend (Ipopt,
// NLopt, Newton) returns (theta, lambda); FinishEquilibrium() then measures everything a
// result reports, the same way for every backend: energy, tip, contact, the scaled KKT
// residual of eq. (8), and stability (the reduced Hessian of the Lagrangian).
#pragma once

#include <string>

#include <Eigen/Core>

#include "model/kinematics.h"
#include "model/model.h"

namespace cathplan {

enum class Status { kOk, kNotConverged, kUnstable, kUnreachable, kInvalidModel, kInvalidRequest };
enum class SolverKind { kDefault, kIpopt, kIpoptLbfgs, kNlopt, kNewton };

const char* StatusName(Status status);
const char* SolverName(SolverKind solver);
/// "ipopt", "ipopt-lbfgs", "nlopt", "newton", "default" -> kind; false if unknown.
bool ParseSolverName(const std::string& name, SolverKind* solver);

struct EquilibriumOptions {
  SolverKind solver = SolverKind::kDefault;
  int max_iterations = 500;
  double max_seconds = 10.0;
  /// Target of the scaled KKT residual ||grad U + lambda grad h|| / max(1, ||grad U||).
  double tolerance = 1e-11;
  /// Compute `stable` (a dense reduced-Hessian factorisation, O(n^3)).
  bool check_stability = true;

  bool IsValid(std::string* why) const;
};

struct EquilibriumResult {
  Status status = Status::kNotConverged;
  std::string message;
  VectorXd theta;                               // (rad), 3n
  Vec3 tip = Vec3::Zero();                      // x (m)
  Eigen::Vector2d surface_coords = Eigen::Vector2d::Zero();  // y (m), with a surface
  double contact_gap = 0.0;                     // h (m), <= 0 when feasible
  bool in_contact = false;                      // |h| <= kContactTolerance
  double contact_force = 0.0;                   // lambda (N)
  double energy = 0.0;                          // U (J)
  bool stable = false;
  double kkt_residual = 0.0;
  int iterations = 0;
  double solve_seconds = 0.0;
  SolverKind solver = SolverKind::kDefault;

  bool is_success() const { return status == Status::kOk; }
};

/// Fills every measured field of *result from (theta, lambda) at currents u, and the
/// status from `converged`: kOk when converged and stable, kUnstable when converged but
/// the reduced Hessian is not positive definite, kNotConverged otherwise (message kept).
/// `known_stable`, when given, is a proof of stability that the caller already holds (a
/// Cholesky factorisation of the KKT system at theta) and skips the dense check.
void FinishEquilibrium(const Model& model, const VectorXd& u, const VectorXd& theta,
                       double lambda, bool converged, const EquilibriumOptions& options,
                       Data& data, EquilibriumResult* result, const bool* known_stable = nullptr);

/// Smallest eigenvalue of the Hessian of the Lagrangian restricted to the tangent space of
/// the active constraint (the whole space when `active` is false). Needs ComputeLoads with
/// f_tip = lambda n. Dense, O(n^3).
double ReducedHessianMinEigenvalue(const Model& model, const Data& data, bool active);

/// Moves theta along grad h until h(theta) = 0 to round-off (Gauss-Newton; h is nearly
/// linear near the plane). False when grad h vanishes or it does not converge.
bool ProjectOntoPlane(const Model& model, VectorXd& theta, Data& data, VectorXd& grad_h);

/// Checks currents and start for size and finiteness; names the field in *why.
bool CheckEquilibriumInput(const Model& model, const VectorXd& u, const VectorXd& start,
                           std::string* why);

}  // namespace cathplan
