#include "solver/equilibrium.h"

#include <algorithm>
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
    case SolverKind::kIpoptReduced: return "ipopt-reduced";
    case SolverKind::kIpoptLbfgs: return "ipopt-lbfgs";
    case SolverKind::kNlopt: return "nlopt";
    case SolverKind::kNewton: return "newton";
  }
  return "unknown";
}

bool ParseSolverName(const std::string& name, SolverKind* solver) {
  for (SolverKind k : {SolverKind::kDefault, SolverKind::kIpopt, SolverKind::kIpoptReduced,
                       SolverKind::kIpoptLbfgs, SolverKind::kNlopt, SolverKind::kNewton}) {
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

VectorXd EquilibriumResult::lambda() const {
  VectorXd l(contacts.size());
  for (size_t k = 0; k < contacts.size(); ++k) l[k] = contacts[k].force;
  return l;
}

std::vector<int> EquilibriumResult::active_contacts() const {
  std::vector<int> active;
  for (size_t k = 0; k < contacts.size(); ++k) {
    if (contacts[k].in_contact) active.push_back(static_cast<int>(k));
  }
  return active;
}

namespace {

// The projection's scratch, one per thread: it runs in every line-search trial of Newton.
struct ProjectionScratch {
  VectorXd h, step;
  MatrixXd A, G;
  Eigen::LLT<MatrixXd> llt;
};

// Gram pivots within this ratio of the largest: the rows are far from dependent, and the
// normal equations lose at most ~1e-8 of the step (the projection iterates anyway).
constexpr double kWellSeparatedRows = 1e-8;

// step = the least-norm solution of A^T step = h. One row: h g / |g|^2. A few rows whose
// Gram matrix A^T A is well conditioned: by its Cholesky factor, O(N a^2). Otherwise
// (nearly dependent gradients: a rod lying flat) the complete orthogonal decomposition,
// which allows dependent rows. False when the gradients vanish.
bool LeastNormStep(ProjectionScratch& s) {
  const int a = static_cast<int>(s.A.cols());
  if (a == 1) {
    const double gg = s.A.col(0).squaredNorm();
    if (!(gg > 0.0)) return false;
    s.step = s.A.col(0) * (s.h[0] / gg);
    return true;
  }
  if (!(s.A.squaredNorm() > 0.0)) return false;
  s.G.resize(a, a);
  s.G.noalias() = s.A.transpose() * s.A;
  s.llt.compute(s.G);
  if (s.llt.info() == Eigen::Success) {
    const auto diag = s.llt.matrixLLT().diagonal();
    const double lo = diag.minCoeff(), hi = diag.maxCoeff();
    if (lo * lo >= kWellSeparatedRows * hi * hi) {
      VectorXd& y = s.h;  // G y = h, then step = A y
      s.llt.solveInPlace(y);
      s.step.noalias() = s.A * y;
      return true;
    }
  }
  s.step = Eigen::CompleteOrthogonalDecomposition<MatrixXd>(s.A.transpose()).solve(s.h);
  return true;
}

}  // namespace

bool ProjectOntoContacts(const Model& model, const std::vector<int>& active, VectorXd& theta,
                         Data& data) {
  const int a = static_cast<int>(active.size());
  thread_local ProjectionScratch s;
  s.h.resize(a);
  for (int k = 0; k < 20; ++k) {
    ForwardKinematics(model, theta, data);
    bool on = true;  // (false for a NaN too)
    for (int c = 0; c < a; ++c) {
      s.h[c] = ContactFunction(model, data, active[c]);
      on = on && std::abs(s.h[c]) <= 1e-14;
    }
    if (on) return true;
    ContactGradients(model, data, active, &s.A);
    // The least-norm step with A^T dtheta = h (dependent gradients allowed).
    if (!LeastNormStep(s) || !s.step.allFinite()) return false;
    theta -= s.step;
    s.h.resize(a);
  }
  ForwardKinematics(model, theta, data);
  for (int c = 0; c < a; ++c) s.h[c] = ContactFunction(model, data, active[c]);
  return s.h.cwiseAbs().maxCoeff() <= 1e-12;
}

double ReducedHessianMinEigenvalue(const Model& model, const Data& data,
                                   const std::vector<int>& active) {
  const int N = model.num_dofs();
  MatrixXd H(N, N);
  Hessian(model, data, H);
  if (!active.empty()) {
    MatrixXd A;
    ContactGradients(model, data, active, &A);
    // Z: an orthonormal basis of the tangent space {d : A^T d = 0}, from a rank-revealing QR.
    Eigen::ColPivHouseholderQR<MatrixXd> qr(A);
    qr.setThreshold(1e-10);
    const int rank = static_cast<int>(qr.rank());
    if (rank >= N) return std::numeric_limits<double>::infinity();
    if (rank > 0) {
      const MatrixXd Q = qr.householderQ();
      const MatrixXd Z = Q.rightCols(N - rank);
      const MatrixXd Hz = Z.transpose() * H * Z;
      return Eigen::SelfAdjointEigenSolver<MatrixXd>(Hz, Eigen::EigenvaluesOnly)
          .eigenvalues()
          .minCoeff();
    }
  }
  return Eigen::SelfAdjointEigenSolver<MatrixXd>(H, Eigen::EigenvaluesOnly).eigenvalues().minCoeff();
}

namespace {

// A contact in contact with a force at or below this (N) has no force to speak of: it is
// reported as degenerate (zero force at zero gap).
constexpr double kZeroForce = 1e-12;
// A contact gradient whose part orthogonal to the other active gradients is below this
// fraction of its norm is dependent on them (a point on a rigid link between two others).
constexpr double kDependentGradient = 1e-6;

}  // namespace

void FinishEquilibrium(const Model& model, const VectorXd& u, const VectorXd& theta,
                       const VectorXd& lambda_in, bool converged, const EquilibriumOptions& options,
                       Data& data, EquilibriumResult* result, const bool* known_stable) {
  const int N = model.num_dofs();
  const int m = model.num_contacts();
  result->theta = theta;
  // (A solver that ends with theta's kinematics in data has them computed already.)
  if (data.theta.size() != theta.size() || data.theta != theta) ForwardKinematics(model, theta, data);
  result->tip = data.tip;
  result->energy = Energy(model, u, data);
  result->surface_coords = model.chart ? SurfaceCoordinates(model, data) : Eigen::Vector2d::Zero();
  result->contacts.assign(m, ContactState());
  VectorXd lambda = VectorXd::Zero(m);
  std::vector<int> active;
  for (int k = 0; k < m; ++k) {
    ContactState& c = result->contacts[k];
    c.position = data.contact_point[k];
    c.gap = ContactFunction(model, data, k);
    c.in_contact = std::abs(c.gap) <= kContactTolerance;
    // Complementarity: no force off the surface.
    if (c.in_contact) {
      if (lambda_in.size() == m) lambda[k] = lambda_in[k];
      c.force = lambda[k];
      active.push_back(k);
    }
  }
  if (m > 0) {
    result->contact_gap = result->contacts[0].gap;
    result->in_contact = result->contacts[0].in_contact;
    result->contact_force = result->contacts[0].force;
  } else {
    result->contact_gap = 0.0;
    result->in_contact = false;
    result->contact_force = 0.0;
  }

  VectorXd grad(N), grad_L(N);
  ComputeLoads(model, u, Vec3::Zero(), data);
  Gradient(model, data, grad);
  grad_L = grad;
  MatrixXd A;
  ContactGradients(model, data, active, &A);
  for (size_t c = 0; c < active.size(); ++c) grad_L += lambda[active[c]] * A.col(c);
  const double scale = std::max(1.0, grad.norm());
  result->kkt_residual = grad_L.norm() / scale;

  // Degenerate contacts: zero force, or a gradient dependent on those of larger force (the
  // contacts that carry the load are kept, the ones they determine named).
  std::string degenerate;
  std::vector<int> by_force = active;
  std::stable_sort(by_force.begin(), by_force.end(),
                   [&](int x, int y) { return lambda[x] > lambda[y]; });
  const std::vector<int> independent = IndependentContacts(model, data, by_force, kDependentGradient);
  for (int k : active) {
    ContactState& st = result->contacts[k];
    const bool dependent = std::find(independent.begin(), independent.end(), k) == independent.end();
    if (st.force <= kZeroForce || dependent) {
      st.degenerate = true;
      degenerate += (degenerate.empty() ? "" : ", ") + model.contacts[k].name +
                    (dependent ? " (gradient dependent on the other contacts')" : " (zero force)");
    }
  }

  if (known_stable && *known_stable) {
    result->stable = true;
  } else if (options.check_stability) {
    ComputeLagrangianLoads(model, u, lambda, data);
    // A tolerance relative to the stiffness: eigenvalues of K are the scale of H.
    double k_min = std::numeric_limits<double>::infinity();
    for (const Vec3& k : model.stiffness) k_min = std::min(k_min, k.minCoeff());
    const double min_eig = ReducedHessianMinEigenvalue(model, data, active);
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
  if (!degenerate.empty()) {
    result->message += (result->message.empty() ? "" : "; ") + std::string("degenerate contacts: ") +
                       degenerate;
  }
}

}  // namespace cathplan
