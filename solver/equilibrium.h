// The quasistatic equilibrium of eq. (3): options, result, and the shared finishing step.
//
//   minimise    U(theta, u)              (eq. 3a, model/kinematics.h)
//   subject to  h_k(theta) <= 0          (eq. 3b, every contact point on the free side:
//                                         the tip, and with contacts "body" the joints)
//
// from a given start (default: theta = 0, the straight catheter). A backend (Ipopt,
// NLopt, Newton) returns (theta, lambda_k); FinishEquilibrium() then measures everything a
// result reports, the same way for every backend: energy, tip, contacts, the scaled KKT
// residual of eq. (8), and stability (the Hessian of the Lagrangian on the tangent space
// of every active constraint).
#pragma once

#include <string>

#include <Eigen/Core>

#include "model/kinematics.h"
#include "model/model.h"

namespace cathplan {

enum class Status { kOk, kNotConverged, kUnstable, kUnreachable, kInvalidModel, kInvalidRequest };
/// kIpopt: Ipopt on the lifted formulation (solver/lifted_nlp.h, sparse, O(n) an
/// iteration); kIpoptReduced: Ipopt in theta with the dense Hessian; kIpoptLbfgs: Ipopt in
/// theta with a limited-memory Hessian.
enum class SolverKind { kDefault, kIpopt, kIpoptLbfgs, kNlopt, kNewton, kIpoptReduced };

const char* StatusName(Status status);
const char* SolverName(SolverKind solver);
/// "ipopt", "ipopt-reduced", "ipopt-lbfgs", "nlopt", "newton", "default" -> kind; false if
/// unknown.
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

/// One contact point's state in a result (contact.md § Which points touch).
struct ContactState {
  Vec3 position = Vec3::Zero();  // q_k (m), spatial
  double gap = 0.0;          // h_k (m), <= 0 when feasible
  bool in_contact = false;   // |h_k| <= kContactTolerance
  double force = 0.0;        // lambda_k (N), >= 0; 0 off contact
  Vec3 tangential = Vec3::Zero();  // friction force (N), spatial
  bool sticking = false;
  /// In contact with zero force, or a gradient dependent on the other active contacts'
  /// (its force is then not determined by the model: reported as 0).
  bool degenerate = false;
};

struct EquilibriumResult {
  Status status = Status::kNotConverged;
  std::string message;
  VectorXd theta;                               // (rad), 3n
  Vec3 tip = Vec3::Zero();                      // x (m)
  Eigen::Vector2d surface_coords = Eigen::Vector2d::Zero();  // y (m), with a surface
  double contact_gap = 0.0;                     // h of the tip (m), <= 0 when feasible
  bool in_contact = false;                      // the tip's |h| <= kContactTolerance
  double contact_force = 0.0;                   // the tip's lambda (N)
  std::vector<ContactState> contacts;           // one per model.contacts (tip first)
  double energy = 0.0;                          // U (J)
  bool stable = false;
  double kkt_residual = 0.0;
  int iterations = 0;
  double solve_seconds = 0.0;
  SolverKind solver = SolverKind::kDefault;
  /// Friction acted: a step of a sequence with contact history (kkt/sequence.h).
  bool frictional = false;

  bool is_success() const { return status == Status::kOk; }
  /// The multipliers lambda_k of every contact point (N), num_contacts entries.
  VectorXd lambda() const;
  /// The contact points in contact, in model order.
  std::vector<int> active_contacts() const;
};

/// Fills every measured field of *result from (theta, lambda) at currents u (lambda: one
/// multiplier per contact point, or empty for none), and the status from `converged`: kOk
/// when converged and stable, kUnstable when converged but the reduced Hessian is not
/// positive definite, kNotConverged otherwise (message kept). `known_stable`, when given, is
/// a proof of stability that the caller already holds (a factorisation of the KKT system at
/// theta) and skips the dense check.
void FinishEquilibrium(const Model& model, const VectorXd& u, const VectorXd& theta,
                       const VectorXd& lambda, bool converged, const EquilibriumOptions& options,
                       Data& data, EquilibriumResult* result, const bool* known_stable = nullptr);

/// Smallest eigenvalue of the Hessian of the Lagrangian restricted to the tangent space of
/// the constraints `active` (the whole space when empty). Needs ComputeLagrangianLoads with the
/// multipliers. Dense, O(n^3).
double ReducedHessianMinEigenvalue(const Model& model, const Data& data,
                                   const std::vector<int>& active);

/// Moves theta by the least-norm Gauss-Newton steps until h_k(theta) = 0 to round-off for
/// every k in `active` (h is nearly linear near the surface). False when the gradients
/// vanish or it does not converge. Leaves data at the final theta.
bool ProjectOntoContacts(const Model& model, const std::vector<int>& active, VectorXd& theta,
                         Data& data);

/// Checks currents and start for size and finiteness; names the field in *why.
bool CheckEquilibriumInput(const Model& model, const VectorXd& u, const VectorXd& start,
                           std::string* why);

}  // namespace cathplan
