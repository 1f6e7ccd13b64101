#include "solver/equilibrium.h"

#include <cmath>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/QR>

namespace cathplan {

const char* StatusName(Status status) {
  switch (status) {
    case Status::kOk: return "OK";
    case Status::kNotConverged: return "NOT_CONVERGED";
    case Status::kUnstable: return "UNSTABLE";
    case Status::kUnreachable: return "UNREACHABLE";
    case Status::kInvalidModel: return "INVALID_MODEL";
    case Status::kInvalidRequest: return "INVALID_REQUEST";
  }
  return "UNKNOWN";
}

const char* SolverName(SolverKind solver) {
  switch (solver) {
    case SolverKind::kDefault: return "default";
    case SolverKind::kIpopt: return "ipopt";
    case SolverKind::kIpoptLbfgs: return "ipopt-lbfgs";
    case SolverKind::kNlopt: return "nlopt";
    case SolverKind::kNewton: return "newton";
  }
  return "unknown";
}

bool ParseSolverName(const std::string& name, SolverKind* solver) {
  for (SolverKind k : {SolverKind::kDefault, SolverKind::kIpopt, SolverKind::kIpoptLbfgs,
                       SolverKind::kNlopt, SolverKind::kNewton}) {
    if (name == SolverName(k)) {
      *solver = k;
      return true;
    }
  }
  return false;
}

bool EquilibriumOptions::IsValid(std::string* why) const {
  if (max_iterations < 1) {
    *why = "max_iterations must be >= 1";
    return false;
  }
  if (!(max_seconds > 0.0) || !std::isfinite(max_seconds)) {
    *why = "max_seconds must be a finite number > 0";
    return false;
  }
  if (!(tolerance > 0.0) || !std::isfinite(tolerance)) {
    *why = "tolerance must be a finite number > 0";
    return false;
  }
  return true;
}

bool CheckEquilibriumInput(const Model& model, const VectorXd& u, const VectorXd& start,
                           std::string* why) {
  if (u.size() != model.num_currents()) {
    *why = "currents must have 3 x actuators = " + std::to_string(model.num_currents()) +
           " numbers (it has " + std::to_string(u.size()) + ")";
    return false;
  }
  if (start.size() != model.num_dofs()) {
    *why = "start_theta must have 3 x joints = " + std::to_string(model.num_dofs()) +
           " numbers (it has " + std::to_string(start.size()) + ")";
    return false;
  }
  for (int i = 0; i < u.size(); ++i) {
    if (!std::isfinite(u[i])) {
      *why = "currents[" + std::to_string(i) + "] must be a finite number";
      return false;
    }
  }
  for (int i = 0; i < start.size(); ++i) {
    if (!std::isfinite(start[i])) {
      *why = "start_theta[" + std::to_string(i) + "] must be a finite number";
      return false;
    }
  }
  return true;
}

bool ProjectOntoPlane(const Model& model, VectorXd& theta, Data& data, VectorXd& a) {
  a.resize(model.num_dofs());
  for (int k = 0; k < 20; ++k) {
    ForwardKinematics(model, theta, data);
    const double h = ContactFunction(model, data);
    if (std::abs(h) <= 1e-14) return true;
    ContactGradient(model, data, a);
    const double aa = a.squaredNorm();
    if (!(aa > 0.0)) return false;
    theta -= a * (h / aa);
  }
  ForwardKinematics(model, theta, data);
  return std::abs(ContactFunction(model, data)) <= 1e-12;
}

double ReducedHessianMinEigenvalue(const Model& model, const Data& data, bool active) {
  const int N = model.num_dofs();
  MatrixXd H(N, N);
  Hessian(model, data, H);
  if (active) {
    VectorXd a(N);
    ContactGradient(model, data, a);
    if (a.norm() > 0.0) {
      // Z: an orthonormal basis of a's orthogonal complement, from a Householder QR.
      Eigen::HouseholderQR<MatrixXd> qr(a);
      const MatrixXd Q = qr.householderQ();
      const MatrixXd Z = Q.rightCols(N - 1);
      const MatrixXd Hz = Z.transpose() * H * Z;
      if (N == 1) return std::numeric_limits<double>::infinity();
      return Eigen::SelfAdjointEigenSolver<MatrixXd>(Hz, Eigen::EigenvaluesOnly)
          .eigenvalues()
          .minCoeff();
    }
  }
  return Eigen::SelfAdjointEigenSolver<MatrixXd>(H, Eigen::EigenvaluesOnly).eigenvalues().minCoeff();
}

void FinishEquilibrium(const Model& model, const VectorXd& u, const VectorXd& theta,
                       double lambda, bool converged, const EquilibriumOptions& options,
                       Data& data, EquilibriumResult* result, const bool* known_stable) {
  const int N = model.num_dofs();
  result->theta = theta;
  ForwardKinematics(model, theta, data);
  result->tip = data.tip;
  result->energy = Energy(model, u, data);
  if (model.plane) {
    result->surface_coords = SurfaceCoordinates(model, data);
    result->contact_gap = ContactFunction(model, data);
    result->in_contact = std::abs(result->contact_gap) <= kContactTolerance;
  } else {
    result->surface_coords.setZero();
    result->contact_gap = 0.0;
    result->in_contact = false;
    lambda = 0.0;
  }
  if (!result->in_contact) lambda = 0.0;  // complementarity: no force off the surface
  result->contact_force = lambda;

  VectorXd grad(N), grad_h(N);
  ComputeLoads(model, u, Vec3::Zero(), data);
  Gradient(model, data, grad);
  ContactGradient(model, data, grad_h);
  const double scale = std::max(1.0, grad.norm());
  result->kkt_residual = (grad + lambda * grad_h).norm() / scale;

  if (known_stable && *known_stable) {
    result->stable = true;
  } else if (options.check_stability) {
    ComputeLoads(model, u, model.plane ? Vec3(lambda * model.plane->normal) : Vec3::Zero(), data);
    // A tolerance relative to the stiffness: eigenvalues of K are the scale of H.
    double k_min = std::numeric_limits<double>::infinity();
    for (const Vec3& k : model.stiffness) k_min = std::min(k_min, k.minCoeff());
    const double min_eig = ReducedHessianMinEigenvalue(model, data, result->in_contact);
    result->stable = min_eig > 1e-10 * k_min;
  } else {
    result->stable = true;
  }

  const bool ok_point = std::isfinite(result->kkt_residual) && result->theta.allFinite();
  if (!ok_point) {
    result->status = Status::kNotConverged;
    if (result->message.empty()) result->message = "the solver produced a non-finite point";
  } else if (!converged) {
    result->status = Status::kNotConverged;
  } else if (!result->stable) {
    result->status = Status::kUnstable;
    result->message = "a stationary point that is not a minimum: the Hessian of the Lagrangian"
                      " is not positive definite on the tangent space (a saddle)";
  } else {
    result->status = Status::kOk;
  }
}

}  // namespace cathplan
