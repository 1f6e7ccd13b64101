#include "planner/planner.h"

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <unordered_map>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>

#include "kkt/sequence.h"
#include "planner/friction_update.h"
#include "solver/backends.h"

namespace cathplan {
namespace {

using Clock = std::chrono::steady_clock;
double Seconds(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

std::string FormatPoint(const Eigen::Vector2d& y) {
  char buf[96];
  std::snprintf(buf, sizeof buf, "(%.4f, %.4f) m", y[0], y[1]);
  return buf;
}

std::string FormatForce(double f) {
  char buf[48];
  std::snprintf(buf, sizeof buf, "%.4g mN", 1e3 * f);
  return buf;
}

std::string ViaName(int i, const Eigen::Vector2d& y) {
  return "via point " + std::to_string(i) + " " + FormatPoint(y);
}

// Rows of unit norm whose Schur pivot in C W^-1 C^T (entries <= 1, W >= I) falls below
// this are dependent to working precision.
constexpr double kDependentRows = 1e-12;
// A violation of a row of unit norm (in A) or a multiplier below this share of the
// problem's scale is zero: round-off, not an active bound.
constexpr double kActiveSetTolerance = 1e-13;
// kFloor's floor, in steps of press: k_n sigma / 2.
constexpr double kFloorPress = 0.5;

// The inequalities of the bounded update as rows q^T du <= b, each q of unit norm: 0 and 1
// the force's upper and lower bound (q = +-dlambda/du / |dlambda/du|), 2 + 2k and 3 + 2k
// coil k's upper and lower current limit.
struct Inequalities {
  const VectorXd& g;  // dlambda/du
  const VectorXd& u;
  double g_norm = 0.0;
  double dl_min = -std::numeric_limits<double>::infinity();
  double dl_max = std::numeric_limits<double>::infinity();
  double u_max = 0.0;
  bool force_rows = false;

  int count() const { return 2 + 2 * static_cast<int>(u.size()); }
  bool exists(int i) const {
    if (i == 0) return force_rows && std::isfinite(dl_max);
    if (i == 1) return force_rows && std::isfinite(dl_min);
    return u_max > 0.0;
  }
  bool is_force(int i) const { return i < 2; }
  double sign(int i) const { return i % 2 == 0 ? 1.0 : -1.0; }
  int coil(int i) const { return (i - 2) / 2; }
  double Bound(int i) const {
    if (i == 0) return dl_max / g_norm;
    if (i == 1) return -dl_min / g_norm;
    return u_max - sign(i) * u[coil(i)];
  }
  double Value(int i, const VectorXd& du) const {
    if (i < 2) return sign(i) * g.dot(du) / g_norm;
    return sign(i) * du[coil(i)];
  }
  template <typename RowRef>
  void Row(int i, RowRef&& row) const {
    if (i < 2) {
      row = (sign(i) / g_norm) * g.transpose();
    } else {
      row.setZero();
      row[coil(i)] = sign(i);
    }
  }
};

// Fills ws.C, ws.d with the task rows, the force row (when `force_row`: g^T du = force
// value, or g^T du = 0 for RelaxCurrents) and the working inequalities (skipping the force
// ones when `skip_force`), every row scaled to unit norm. Returns the number of rows.
int AssembleRows(const MatrixXd& task, const VectorXd& dy, const Inequalities& ineq,
                 bool force_row, double force_value, bool skip_force, UpdateWorkspace& ws) {
  const int M = static_cast<int>(ineq.u.size());
  const int max_rows = static_cast<int>(task.rows()) + 1 + static_cast<int>(ws.working.size());
  if (ws.C.rows() < max_rows || ws.C.cols() != M) {
    ws.C.resize(std::max<int>(max_rows, static_cast<int>(task.rows()) + 1 + 2 * M + 2), M);
  }
  if (ws.d.size() < ws.C.rows()) ws.d.resize(ws.C.rows());
  int r = 0;
  for (int q = 0; q < task.rows(); ++q, ++r) {
    const double norm = task.row(q).norm();
    ws.C.row(r) = task.row(q) / norm;
    ws.d[r] = dy[q] / norm;
  }
  if (force_row) {
    ws.C.row(r) = ineq.g.transpose() / ineq.g_norm;
    ws.d[r] = force_value / ineq.g_norm;
    ++r;
  }
  for (int i : ws.working) {
    if (skip_force && ineq.is_force(i)) continue;
    ineq.Row(i, ws.C.row(r));
    ws.d[r] = ineq.Bound(i);
    ++r;
  }
  return r;
}

// The equality-constrained problem of the active set,
//   minimise 1/2 du^T W du + c^T du  subject to  C du = d   (the first `rows` rows),
// in closed form: du = W^-1 (C^T nu - c), nu = (C W^-1 C^T)^-1 (d + C W^-1 c). With
// `zero_rhs` d = 0; with `linear` the term c is ws.c. False when the rows are dependent.
bool SolveEquality(int rows, bool linear, UpdateWorkspace& ws, VectorXd* du) {
  const int M = static_cast<int>(ws.W.rows());
  if (static_cast<int>(ws.by_rows.size()) <= rows) ws.by_rows.resize(rows + 1);
  UpdateWorkspace::Equality& e = ws.by_rows[rows];
  e.Winv_Ct.resize(M, rows);
  e.Winv_Ct = ws.C.topRows(rows).transpose();
  for (int r = 0; r < rows; ++r) {  // column by column (a blocked solve's packing costs more)
    auto column = e.Winv_Ct.col(r);
    ws.W_llt.solveInPlace(column);
  }
  e.S.resize(rows, rows);
  e.S.noalias() = ws.C.topRows(rows) * e.Winv_Ct;
  e.S_ldlt.compute(e.S);
  if (e.S_ldlt.info() != Eigen::Success) return false;
  const double dmax = e.S_ldlt.vectorD().cwiseAbs().maxCoeff();
  if (!(e.S_ldlt.vectorD().cwiseAbs().minCoeff() > kDependentRows * std::max(dmax, 1e-300))) {
    return false;
  }
  e.nu = ws.d.head(rows);
  if (linear) {
    ws.Winv_c = ws.c;
    ws.W_llt.solveInPlace(ws.Winv_c);
    e.nu.noalias() += ws.C.topRows(rows) * ws.Winv_c;
  }
  e.S_ldlt.solveInPlace(e.nu);
  du->resize(M);
  du->noalias() = e.Winv_Ct * e.nu;
  if (linear) *du -= ws.Winv_c;
  return du->allFinite();
}

}  // namespace

const char* ForcePolicyName(ForcePolicy policy) {
  switch (policy) {
    case ForcePolicy::kFloor: return "floor";
    case ForcePolicy::kBand: return "band";
    case ForcePolicy::kTarget: return "target";
    case ForcePolicy::kNone: return "none";
  }
  return "unknown";
}

bool ParseForcePolicy(const std::string& name, ForcePolicy* policy) {
  for (ForcePolicy p : {ForcePolicy::kFloor, ForcePolicy::kBand, ForcePolicy::kTarget, ForcePolicy::kNone}) {
    if (name == ForcePolicyName(p)) {
      *policy = p;
      return true;
    }
  }
  return false;
}

bool PlanOptions::IsValid(std::string* why) const {
  auto bad = [&](const std::string& s) {
    *why = s;
    return false;
  };
  auto finite_nonneg = [](double x) { return x >= 0.0 && std::isfinite(x); };
  if (!(step > 0.0) || !std::isfinite(step)) return bad("step must be a finite number > 0 (m)");
  if (!(alpha > 0.0 && alpha < 1.0)) return bad("alpha must lie in (0, 1)");
  if (!finite_nonneg(gamma)) return bad("gamma must be a finite number >= 0");
  if (max_steps < 1) return bad("max_steps must be >= 1");
  if (stall_steps < 1) return bad("stall_steps must be >= 1");
  if (!finite_nonneg(max_current)) return bad("max_current must be a finite number >= 0 (0: unbounded)");
  if (!finite_nonneg(force_floor)) return bad("force_floor must be a finite number >= 0 (N)");
  if (!finite_nonneg(force_min) || !finite_nonneg(force_max)) {
    return bad("force_min and force_max must be finite numbers >= 0 (N)");
  }
  if (!finite_nonneg(force_target)) return bad("force_target must be a finite number >= 0 (N)");
  if (!(force_rate > 0.0) || !std::isfinite(force_rate)) return bad("force_rate must be a finite number > 0");
  if (!(force_slack >= 1.0) || !std::isfinite(force_slack)) return bad("force_slack must be a finite number >= 1");
  if (!finite_nonneg(relaxation)) return bad("relaxation must be a finite number >= 0");
  if (force_policy == ForcePolicy::kBand && !(force_max > force_min)) {
    return bad("the force band needs force_max > force_min (N)");
  }
  if (force_policy == ForcePolicy::kTarget && !(force_target > 0.0)) {
    return bad("the force target must be > 0 (N)");
  }
  return true;
}

std::string PlanOptions::ForcePolicySummary() const {
  char buf[320];
  const std::string rate = "changing by at most " + std::to_string(force_rate).substr(0, 5) + " k_n |dy| a step";
  switch (force_policy) {
    case ForcePolicy::kFloor:
      std::snprintf(buf, sizeof buf,
                    "floor: eq. (12) as printed while the contact force stays within a factor %g of where the "
                    "path found it and above %s + max(k_n sigma / 2, twice its prediction error); those "
                    "bounds as inequalities where not, re-entered %s",
                    force_slack, FormatForce(force_floor).c_str(), rate.c_str());
      break;
    case ForcePolicy::kBand:
      std::snprintf(buf, sizeof buf, "band: %s <= contact force <= %s (inequalities), entered %s",
                    FormatForce(force_min).c_str(), FormatForce(force_max).c_str(), rate.c_str());
      break;
    case ForcePolicy::kTarget:
      std::snprintf(buf, sizeof buf, "target: contact force towards %s, %s", FormatForce(force_target).c_str(),
                    rate.c_str());
      break;
    case ForcePolicy::kNone:
      std::snprintf(buf, sizeof buf, "none: eq. (12) as printed, the contact force unbounded");
      break;
  }
  return buf;
}

void PrepareUpdate(const Jacobians& J, double gamma, UpdateWorkspace* ws) {
  // gram = J_q^T P J_q, P = I - J_k^T (J_k J_k^T)^+ J_k: |dv|^2 = du^T gram du (eq. 12).
  // The pseudo-inverse: the straight catheter's J_k has rank 2 (its tip cannot move along
  // itself).
  // (The products of this size are lazy, coefficient-wise: GEMM's packing costs more.)
  const Mat3 G = J.J_tip_theta.lazyProduct(J.J_tip_theta.transpose());
  const Eigen::SelfAdjointEigenSolver<Mat3> eig(G);
  const Vec3 ev = eig.eigenvalues();
  Vec3 inv;
  for (int k = 0; k < 3; ++k) inv[k] = ev[k] > 1e-12 * ev[2] ? 1.0 / ev[k] : 0.0;
  const Mat3 G_pinv = eig.eigenvectors() * inv.asDiagonal() * eig.eigenvectors().transpose();
  const int M = static_cast<int>(J.dtheta_du.cols());
  ws->tip_solve.resize(3, M);
  ws->tip_solve.noalias() = G_pinv * J.J_tip_u;
  ws->gram.resize(M, M);
  ws->gram.noalias() = J.dtheta_du.transpose().lazyProduct(J.dtheta_du);
  ws->gram.noalias() -= J.J_tip_u.transpose() * ws->tip_solve;
  ws->W = gamma * ws->gram;
  ws->W.diagonal().array() += 1.0;
  ws->W_llt.compute(ws->W);
}

double InternalMotion(const UpdateWorkspace& ws, const VectorXd& du) {
  ws.scratch.noalias() = ws.gram * du;
  return std::sqrt(std::max(0.0, du.dot(ws.scratch)));
}

bool SolveUpdate(const MatrixXd& task, const Jacobians& J, const VectorXd& dy, const VectorXd& u,
                 const PlanOptions& options, const UpdateTerms& terms, UpdateWorkspace& ws,
                 VectorXd* du, std::string* why) {
  for (int q = 0; q < task.rows(); ++q) {
    if (!(task.row(q).norm() > 0.0)) {
      *why = "the task Jacobian has a zero row: the currents cannot move the tip that way";
      return false;
    }
  }
  Inequalities ineq{J.dlambda_du, u};
  ineq.u_max = options.max_current;
  ineq.g_norm = J.contact_active ? J.dlambda_du.norm() : 0.0;
  ineq.dl_min = terms.dlambda_min;
  ineq.dl_max = terms.dlambda_max;
  const bool wants_force = std::isfinite(terms.dlambda_min) || std::isfinite(terms.dlambda_max);
  if (wants_force && !(ineq.g_norm > 0.0)) {
    *why = "the contact force does not respond to the currents here";
    return false;
  }
  ineq.force_rows = wants_force;
  const bool force_equality = wants_force && terms.dlambda_min == terms.dlambda_max;
  if (force_equality) ineq.force_rows = false;  // the equality row instead

  ws.working.clear();
  const int n_ineq = ineq.count();
  const int max_iterations = 4 * n_ineq + 10;
  const int fixed_rows = static_cast<int>(task.rows()) + (force_equality ? 1 : 0);
  for (int iter = 0; iter < max_iterations; ++iter) {
    const int rows = AssembleRows(task, dy, ineq, force_equality, terms.dlambda_min, false, ws);
    if (!SolveEquality(rows, false, ws, du)) {
      bool limits = false, force = force_equality;
      for (int i : ws.working) (ineq.is_force(i) ? force : limits) = true;
      if (limits) {
        *why = "the current limit of " + std::to_string(options.max_current) + " A" +
               (force ? " and the contact force's bounds leave" : " leaves") +
               " too few coils free to move the tip that way";
      } else if (force) {
        *why = "the task and the contact force's row are dependent: the currents cannot move the "
               "tip that way at that force";
      } else {
        *why = "the task Jacobian is rank-deficient: the currents cannot move the tip that way";
      }
      return false;
    }
    const double scale = std::max(1e-300, du->cwiseAbs().maxCoeff());
    // A working bound whose multiplier says it pushes the wrong way is let go.
    const VectorXd& nus = ws.by_rows[rows].nu;
    int drop = -1;
    double worst_nu = kActiveSetTolerance * std::max(1e-300, nus.cwiseAbs().maxCoeff());
    for (size_t w = 0; w < ws.working.size(); ++w) {
      const double nu = nus[fixed_rows + static_cast<int>(w)];  // > 0: the wrong sign
      if (nu > worst_nu) {
        worst_nu = nu;
        drop = static_cast<int>(w);
      }
    }
    if (drop >= 0) {
      ws.working.erase(ws.working.begin() + drop);
      continue;
    }
    // The bound violated most joins the working set.
    int add = -1;
    double worst = 0.0;
    for (int i = 0; i < n_ineq; ++i) {
      if (!ineq.exists(i) || std::find(ws.working.begin(), ws.working.end(), i) != ws.working.end()) {
        continue;
      }
      const double b = ineq.Bound(i);
      const double excess = ineq.Value(i, *du) - b;
      if (excess > kActiveSetTolerance * (scale + std::abs(b)) && excess > worst) {
        worst = excess;
        add = i;
      }
    }
    if (add < 0) return true;
    ws.working.push_back(add);
  }
  *why = "the bounded update did not settle (cycling active set)";
  return false;
}

void RelaxCurrents(const MatrixXd& task, const Jacobians& J, const VectorXd& u,
                   const VectorXd& u_ref, const PlanOptions& options, double share,
                   UpdateWorkspace& ws, VectorXd* du) {
  if (!(share > 0.0)) return;
  Inequalities ineq{J.dlambda_du, u};
  ineq.u_max = options.max_current;
  ineq.g_norm = J.contact_active ? J.dlambda_du.norm() : 0.0;
  const bool force_row = false;
  const VectorXd zero = VectorXd::Zero(task.rows());
  const int rows = AssembleRows(task, zero, ineq, force_row, 0.0, /*skip_force=*/true, ws);
  ws.d.head(rows).setZero();
  // minimise 1/2 r^T W r + share (u + du)^T r in the null space of the rows: with W = I,
  // r = -share (u + du).
  ws.c = share * (u + *du - u_ref);
  VectorXd r;
  if (!SolveEquality(rows, /*linear=*/true, ws, &r)) return;
  // As far as the bounds that are not held allow.
  double t = 1.0;
  if (options.max_current > 0.0) {
    for (int k = 0; k < u.size(); ++k) {
      const double next = u[k] + (*du)[k];
      if (r[k] > 0.0) t = std::min(t, std::max(0.0, options.max_current - next) / r[k]);
      if (r[k] < 0.0) t = std::min(t, std::max(0.0, options.max_current + next) / -r[k]);
    }
  }
  *du += t * r;
}

bool ActuationUpdate(const MatrixXd& task, const Jacobians& J, const VectorXd& dy,
                     const VectorXd& u, const PlanOptions& options, VectorXd* du,
                     double* internal_motion, std::string* why) {
  UpdateWorkspace ws;
  PrepareUpdate(J, options.gamma, &ws);
  if (!SolveUpdate(task, J, dy, u, options, UpdateTerms{}, ws, du, why)) return false;
  *internal_motion = InternalMotion(ws, *du);
  return true;
}

bool ProjectViaPoints(const Model& model, const std::vector<Vec3>& points,
                      std::vector<Eigen::Vector2d>* via, std::string* why) {
  if (!model.has_surface() || !model.chart) {
    *why = "the model has no surface chart to read points in (surface.origin, surface.axis)";
    return false;
  }
  via->clear();
  for (size_t i = 0; i < points.size(); ++i) {
    Vec3 on;
    if (!model.surface->Project(points[i], &on)) {
      *why = "point " + std::to_string(i) + " cannot be projected onto the surface";
      return false;
    }
    via->push_back(model.chart->Coordinates(on));
  }
  return true;
}

double DistanceToPolyline(const std::vector<Eigen::Vector2d>& via, const Eigen::Vector2d& y) {
  if (via.size() == 1) return (y - via[0]).norm();
  double best = std::numeric_limits<double>::infinity();
  for (size_t i = 0; i + 1 < via.size(); ++i) {
    const Eigen::Vector2d d = via[i + 1] - via[i];
    const double len2 = d.squaredNorm();
    const double t = len2 > 0.0 ? std::clamp((y - via[i]).dot(d) / len2, 0.0, 1.0) : 0.0;
    best = std::min(best, (y - (via[i] + t * d)).norm());
  }
  return best;
}

std::vector<Eigen::Vector2d> Trajectory(const std::string& kind, const Eigen::Vector2d& c,
                                        double size, double spacing) {
  std::vector<Eigen::Vector2d> corners, out;
  if (kind == "circle") {
    const int n = std::max(8, static_cast<int>(std::ceil(2 * M_PI * size / spacing)));
    for (int k = 0; k <= n; ++k) {
      const double phi = 2 * M_PI * (k % n) / n;
      out.push_back(c + size * Eigen::Vector2d(std::cos(phi), std::sin(phi)));
    }
    return out;
  }
  if (kind == "figure-eight") {
    // The lemniscate of Gerono, y = c + size (sin t, sin t cos t): its speed is at most
    // sqrt(2) size.
    const int n = std::max(16, static_cast<int>(std::ceil(2 * M_PI * std::sqrt(2.0) * size / spacing)));
    for (int k = 0; k <= n; ++k) {
      const double t = 2 * M_PI * (k % n) / n;
      out.push_back(c + size * Eigen::Vector2d(std::sin(t), std::sin(t) * std::cos(t)));
    }
    return out;
  }
  const double a = size, b = 0.7 * size;
  if (kind == "rectangle") {
    corners = {c + Eigen::Vector2d(-a, -b), c + Eigen::Vector2d(a, -b), c + Eigen::Vector2d(a, b),
               c + Eigen::Vector2d(-a, b)};
  } else if (kind == "rhomboid") {
    corners = {c + Eigen::Vector2d(a, 0), c + Eigen::Vector2d(0, b), c + Eigen::Vector2d(-a, 0),
               c + Eigen::Vector2d(0, -b)};
  } else if (kind == "star") {
    // Five points at radius `size`, the inner corners at the regular star's sin 18 / sin 54.
    const double inner = size * std::sin(M_PI / 10) / std::sin(3 * M_PI / 10);
    for (int k = 0; k < 10; ++k) {
      const double phi = M_PI / 2 + M_PI * k / 5;
      const double r = k % 2 == 0 ? size : inner;
      corners.push_back(c + r * Eigen::Vector2d(std::cos(phi), std::sin(phi)));
    }
  } else {
    return {};
  }
  corners.push_back(corners.front());
  for (size_t i = 0; i + 1 < corners.size(); ++i) {
    const Eigen::Vector2d d = corners[i + 1] - corners[i];
    const int pieces = std::max(1, static_cast<int>(std::ceil(d.norm() / spacing)));
    for (int k = 0; k < pieces; ++k) out.push_back(corners[i] + d * (double(k) / pieces));
  }
  out.push_back(corners.back());
  return out;
}

PlanResult PlanPath(const Model& model, const VectorXd& start_currents,
                    const std::vector<Eigen::Vector2d>& via, const PlanOptions& options,
                    const PlanCallback& callback) {
  const auto t0 = Clock::now();
  PlanResult plan;
  plan.force_policy = options.ForcePolicySummary();
  plan.friction = model.friction;
  for (const ContactPoint& c : model.contacts) plan.contact_names.push_back(c.name);
  auto finish = [&](Status status, const std::string& message) {
    plan.status = status;
    plan.message = message;
    if (plan.first_path_step >= 0) {
      double sum2 = 0.0;
      int count = 0;
      for (size_t s = plan.first_path_step; s < plan.steps.size(); ++s) {
        const double e = DistanceToPolyline(via, plan.steps[s].surface);
        sum2 += e * e;
        plan.max_error = std::max(plan.max_error, e);
        ++count;
      }
      plan.rms_error = count ? std::sqrt(sum2 / count) : 0.0;
    }
    plan.solve_seconds = Seconds(t0);
    return std::move(plan);  // every call is the return of PlanPath
  };

  std::string why;
  if (!options.IsValid(&why)) return finish(Status::kInvalidRequest, why);
  if (!model.has_surface()) return finish(Status::kInvalidRequest, "the model has no surface to plan on");
  if (!model.chart) {
    return finish(Status::kInvalidRequest,
                  "the surface has no chart to plan in: give surface.origin and surface.axis");
  }
  if (via.empty()) return finish(Status::kInvalidRequest, "via_points must not be empty");
  for (size_t i = 0; i < via.size(); ++i) {
    if (!via[i].allFinite()) {
      return finish(Status::kInvalidRequest, "via_points[" + std::to_string(i) + "] must be finite");
    }
  }
  if (start_currents.size() != model.num_currents()) {
    return finish(Status::kInvalidRequest,
                  "start_currents must have 3 x actuators = " + std::to_string(model.num_currents()) +
                      " numbers (it has " + std::to_string(start_currents.size()) + ")");
  }
  if (!start_currents.allFinite()) {
    return finish(Status::kInvalidRequest, "start_currents must be finite numbers");
  }
  if (options.max_current > 0.0 && start_currents.cwiseAbs().maxCoeff() > options.max_current) {
    return finish(Status::kInvalidRequest, "start_currents exceed max_current");
  }

  EquilibriumOptions eq_options;
  NewtonWorkspace ws(model, options.backend);
  UpdateWorkspace uw;

  // simulate: a step of the sequence solver (kkt/sequence.h) from the previous
  // equilibrium's contact state, warm-started from the first-order prediction, then from
  // the previous equilibrium, then Ipopt from it (frictionless: exactly those solves).
  SequenceOptions sequence_options;
  sequence_options.equilibrium = eq_options;
  sequence_options.kkt = options.backend;
  SequenceSolver sequence(model, sequence_options);
  // The second-order term of the last prediction (its error, theta - guess) and the du it
  // was made for: successive steps of a smooth path are alike, so the next prediction adds
  // it scaled by (|du| / |du_last|)^2 where du points the same way (only the re-solve's
  // start: its answer and its stopping rule do not depend on it).
  VectorXd last_error, last_du, last_theta;
  bool have_last = false;  // whether last_error, last_du are of the last re-solve
  // The sequence's state is StateFromResult(eq) (a successful Step's result became eq):
  // set_state is then not needed (the state advances on success, stays on failure).
  EquilibriumResult eq;  // the plan's current equilibrium
  bool sequence_at_eq = false;
  bool frictional = false;  // [friction] the update at eq is friction's (jacobians below)
  StepGuess guess;
  VectorXd first_order;  // J_q du (m), the prediction's first-order term
  auto simulate = [&](const EquilibriumResult& prev, const Jacobians* J, const VectorXd& du,
                      const VectorXd& u) {
    const auto ts = Clock::now();
    EquilibriumResult r;
    if (prev.contacts.empty()) {
      r = sequence.Start(u, prev.theta);
    } else {
      // (Friction's updates run steps of their own: the state is set afresh there.)
      if (!sequence_at_eq || frictional || &prev != &eq) sequence.set_state(SequenceSolver::StateFromResult(prev));
      if (J) {
        first_order.noalias() = J->dtheta_du * du;
        guess.theta = prev.theta + first_order;
        guess.lambda.resize(static_cast<int>(prev.contacts.size()));
        for (size_t k = 0; k < prev.contacts.size(); ++k) guess.lambda[k] = prev.contacts[k].force;
        for (size_t c = 0; c < J->active.size(); ++c) {
          guess.lambda[J->active[c]] =
              std::max(0.0, guess.lambda[J->active[c]] + J->dlambdas_du.row(c).dot(du));
        }
        const double dn = du.norm(), ln = have_last && last_du.size() == du.size() ? last_du.norm() : 0.0;
        if (ln > 0.0 && last_theta.size() == prev.theta.size() && last_theta == prev.theta &&
            du.dot(last_du) > 0.95 * dn * ln) {
          const double s = dn / ln;
          if (((s * s) * last_error).norm() < 0.5 * (guess.theta - prev.theta).norm()) {
            guess.theta += (s * s) * last_error;
          }
        }
      }
      r = sequence.Step(u, J ? &guess : nullptr);
      have_last = false;
      if (J && r.is_success()) {
        last_error = r.theta - prev.theta - first_order;  // the first order's error
        last_du = du;
        last_theta = r.theta;
        have_last = true;
      }
    }
    sequence_at_eq = false;  // until the caller makes r its eq
    plan.newton_iterations += sequence.last_stats().newton_iterations;
    ++plan.simulates;
    plan.simulate_seconds += Seconds(ts);
    return r;
  };

  VectorXd u = start_currents;
  {
    // From the catheter's rest shape (theta = rest; the straight catheter when it has none).
    EquilibriumResult none;
    none.theta.resize(model.num_dofs());
    for (int j = 0; j < model.num_joints(); ++j) none.theta.segment<3>(3 * j) = model.rest[j];
    eq = simulate(none, nullptr, VectorXd(), u);
    plan.start_seconds = plan.simulate_seconds;
  }
  if (!eq.is_success()) {
    return finish(Status::kNotConverged, "the start equilibrium: " + std::string(StatusName(eq.status)) +
                                             " (" + eq.message + ")");
  }
  auto record = [&](int via_index, double internal, const Eigen::Vector2d& desired) {
    PlanStep s;
    s.currents = u;
    s.theta = eq.theta;
    s.tip = eq.tip;
    s.surface = eq.surface_coords;
    s.desired = desired;
    s.via_index = via_index;
    s.in_contact = eq.in_contact;
    s.contact_force = eq.contact_force;
    s.contact_forces = eq.contacts.empty() ? VectorXd() : eq.lambda();
    s.internal_motion = internal;
    s.contacts = eq.contacts;
    plan.steps.push_back(std::move(s));
    if (callback) {
      PlanProgress p{static_cast<int>(plan.steps.size()) - 1, std::max(0, via_index),
                     static_cast<int>(via.size()), eq.surface_coords};
      return callback(p);
    }
    return true;
  };
  record(-1, 0.0, eq.surface_coords);

  Jacobians J;
  VectorXd du;
  // The Jacobians at eq, and the metric of eq. (12) there.
  // [friction] On a frictional surface with the tip touching, the next step's stuck and
  // dead-load Jacobians (planner/friction_update.h); J gets the dead-load ones.
  FrictionUpdate friction;
  int reshape_run = 0;  // [friction] reshaping steps in a row
  auto jacobians = [&](std::string* fail) {
    frictional = FrictionUpdate::Applies(model, eq);
    const bool ok = frictional ? friction.Prepare(model, u, eq, &J, fail)
                               : sequence.ComputeJacobians(u, eq, &J, fail);
    if (ok) PrepareUpdate(J, options.gamma, &uw);
    return ok;
  };

  const double sigma = options.step;
  const SurfaceChart& chart = *model.chart;
  // Far enough along the chart's normal to find the surface for any via point of a path.
  const double reach = model.length();
  // Approach: drive the tip onto the surface (free-space tip Jacobian), aiming a little
  // past the plane so that the re-solve lands in contact, and towards the first via point
  // along the plane: a tip pushed straight down in a plane of symmetry can land on a
  // saddle, and the path starts there anyway.
  {
    double best_gap = -eq.contact_gap;
    int stall = 0;
    while (!eq.in_contact) {
      if (static_cast<int>(plan.steps.size()) > options.max_steps) {
        return finish(Status::kUnreachable, ViaName(0, via[0]) + " not reached: max_steps ran out before the tip reached the surface");
      }
      const std::string where = "approaching the surface towards " + ViaName(0, via[0]) + ": ";
      // Aim at the first via point itself, a quarter step below the plane: the tip lands
      // near it, where the path starts (landing far from it can leave a fold between).
      Vec3 on_surface;
      if (!ChartPoint(*model.surface, chart, via[0], reach, &on_surface)) {
        return finish(Status::kUnreachable, ViaName(0, via[0]) + " is not on the surface: the chart point has no surface point along the normal");
      }
      const Vec3 target = on_surface - model.surface->FreeNormal(on_surface) * (0.25 * sigma);
      Vec3 dx3 = target - eq.tip;
      if (dx3.norm() > sigma) dx3 *= sigma / dx3.norm();
      const auto tu = Clock::now();
      std::string fail;
      if (!jacobians(&fail)) return finish(Status::kUnreachable, where + fail);
      // The straight tip cannot move along itself (J_tip has a tiny singular value there),
      // so aim for dx in the least-squares sense, damped in the metric W of eq. (12)
      // (Levenberg-Marquardt), rather than as a hard constraint.
      const MatrixXd& T = J.J_tip_u;
      const Mat3 TTt = T * T.transpose();
      const double mu = 1e-4 * Eigen::SelfAdjointEigenSolver<Mat3>(TTt, Eigen::EigenvaluesOnly).eigenvalues()[2];
      du = (T.transpose() * T + mu * uw.W).ldlt().solve(T.transpose() * dx3);
      if (options.max_current > 0.0) {
        // Keep within the limits by shortening the step.
        double s = 1.0;
        for (int k = 0; k < du.size(); ++k) {
          const double room = options.max_current - std::copysign(u[k], du[k]);
          if (std::abs(du[k]) > room) s = std::min(s, std::max(0.0, room) / std::abs(du[k]));
        }
        du *= s;
      }
      const double internal = InternalMotion(uw, du);
      ++plan.updates;
      plan.update_seconds += Seconds(tu);
      if (!(du.norm() > 0.0) || !du.allFinite()) {
        return finish(Status::kUnreachable, where + "the currents cannot move the tip towards the surface");
      }
      const EquilibriumResult next = simulate(eq, &J, du, u + du);
      if (!next.is_success()) {
        return finish(Status::kNotConverged, where + "the equilibrium solve failed: " + next.message);
      }
      u += du;
      eq = next;
      sequence_at_eq = true;  // next was the last Step's (successful) result
        if (!record(-1, internal, chart.Coordinates(plan.steps.back().tip + dx3))) {
        return finish(Status::kNotConverged, "the plan was cancelled");
      }
      if (-eq.contact_gap < best_gap * (1 - 1e-3)) {
        best_gap = -eq.contact_gap;
        stall = 0;
      } else if (++stall > options.stall_steps) {
        return finish(Status::kUnreachable, ViaName(0, via[0]) + " is out of reach: the surface cannot be reached, the gap stopped closing at " +
                                                std::to_string(best_gap) + " m");
      }
    }
  }

  // The force policy's state: the errors of the force's first-order prediction over the
  // last steps (their largest, doubled, is the margin every bound keeps), and the force
  // where the path found it (kFloor's bounds are relative to it).
  std::array<double, 10> force_errors{};
  int force_error_count = 0;
  auto note_force_error = [&](double e) { force_errors[force_error_count++ % force_errors.size()] = e; };
  auto force_margin = [&] { return 2.0 * *std::max_element(force_errors.begin(), force_errors.end()); };
  const double inf = std::numeric_limits<double>::infinity();
  // The bounds the policy keeps the force within once it is inside them (N).
  double keep_lo = 0.0, keep_hi = inf;
  if (options.force_policy == ForcePolicy::kFloor) keep_lo = options.force_floor;
  if (options.force_policy == ForcePolicy::kBand) {
    keep_lo = options.force_min;
    keep_hi = options.force_max;
  }
  double held = -1.0;  // N; < 0 until the first update on the surface
  // The rows of the force policy for one update of length |dy| (m), given du12, the update
  // without them (eq. 12 with the current limits). k_n = 1 / (n^T J_k K^-1 J_k^T n) is the
  // force that pressing the tip into the surface costs the joints' stiffness K per metre:
  // a force outside its bounds moves back by at most Delta = force_rate k_n |dy| a step,
  // and the floor is k_n sigma / 2 (half a step's press) or twice the measured error of the
  // force's prediction, whichever is larger.
  VectorXd normal_load;  // J_k^T n (force_terms)
  auto force_terms = [&](double dy_norm, const VectorXd& du12) {
    UpdateTerms terms;
    if (!J.contact_active || !(J.dlambda_du.norm() > 0.0) || options.force_policy == ForcePolicy::kNone) {
      return terms;
    }
    const double lambda = eq.contact_force, dl12 = J.dlambda_du.dot(du12);
    // The tip's normal (the force policy concerns the tip's force, contact.md).
    normal_load.noalias() = J.J_tip_theta.transpose() * model.surface->FreeNormal(eq.tip);
    const VectorXd& v = normal_load;
    double compliance = 0.0;  // 1 / k_n (m/N)
    for (int j = 0; j < model.num_joints(); ++j) {
      compliance += v.segment<3>(3 * j).cwiseAbs2().cwiseQuotient(model.stiffness[j]).sum();
    }
    const double k_n = compliance > 0.0 ? 1.0 / compliance : inf;
    const double delta = options.force_rate * dy_norm * k_n;
    const double margin = force_margin();
    const double floor = keep_lo + std::max(margin, kFloorPress * sigma * k_n);
    if (held < 0.0) held = lambda;  // the force where the path found it
    if (options.force_policy == ForcePolicy::kTarget) {
      terms.dlambda_min = terms.dlambda_max = std::clamp(options.force_target - lambda, -delta, delta);
      return terms;
    }
    double lo, hi;
    if (options.force_policy == ForcePolicy::kFloor) {
      const double ref = std::max(held, floor);
      lo = std::max(ref / options.force_slack, floor);
      hi = ref * options.force_slack;
    } else {
      lo = keep_lo + margin;
      hi = keep_hi - margin;
    }
    if (lo > hi) lo = hi = 0.5 * (lo + hi);
    double dmin = lo - lambda, dmax = hi - lambda;
    if (lambda < lo) {  // below: up towards the bounds, no faster than delta
      dmin = std::min(dmin, delta);
      dmax = std::min(dmax, delta);
    } else if (lambda > hi) {  // above: down towards them
      dmin = std::max(dmin, -delta);
      dmax = std::max(dmax, -delta);
    }
    // Within the bounds: eq. (12) as printed, the bounds as inequalities where it would
    // leave them.
    if (dl12 >= dmin && dl12 <= dmax) return terms;
    terms.dlambda_min = dmin;
    terms.dlambda_max = dmax;
    return terms;
  };

  // Long paths: the first step that came within sigma of a surface point, at least 4 sigma
  // of path before the current one (a revisit: a later lap of a closed path), from a grid
  // of cells of size sigma that keeps the earliest step in each.
  std::unordered_map<long long, int> first_in_cell;
  std::vector<double> travelled{0.0};  // path length at each step (m)
  auto cell_of = [&](const Eigen::Vector2d& y, int dx, int dy_) {
    const long long cx = static_cast<long long>(std::floor(y[0] / sigma)) + dx;
    const long long cy = static_cast<long long>(std::floor(y[1] / sigma)) + dy_;
    return static_cast<long long>(static_cast<unsigned long long>(cx) << 32) ^ (cy & 0xffffffffLL);
  };
  auto note_step = [&]() {
    const size_t s = plan.steps.size() - 1;
    if (s > 0) travelled.push_back(travelled.back() + (plan.steps[s].surface - plan.steps[s - 1].surface).norm());
    if (plan.steps[s].in_contact) first_in_cell.emplace(cell_of(plan.steps[s].surface, 0, 0), static_cast<int>(s));
  };
  for (size_t s = 0; s < plan.steps.size(); ++s) {
    if (s > 0) travelled.push_back(travelled.back() + (plan.steps[s].surface - plan.steps[s - 1].surface).norm());
    if (plan.steps[s].in_contact) first_in_cell.emplace(cell_of(plan.steps[s].surface, 0, 0), static_cast<int>(s));
  }
  auto revisit = [&](const Eigen::Vector2d& y) {
    if (!(options.relaxation > 0.0)) return -1;
    int best = -1;
    for (int dx = -1; dx <= 1; ++dx) {
      for (int dy_ = -1; dy_ <= 1; ++dy_) {
        const auto it = first_in_cell.find(cell_of(y, dx, dy_));
        if (it == first_in_cell.end()) continue;
        const int k = it->second;
        if ((plan.steps[k].surface - y).norm() > sigma) continue;
        if (travelled.back() - travelled[k] < 4.0 * sigma) continue;
        if (best < 0 || k < best) best = k;
      }
    }
    return best;
  };

  // Algorithm 1.
  VectorXd du12;
  Eigen::Vector2d surface_motion;  // A du (m), of the last update
  const double catheter_length = model.length();
  for (int i = 0; i < static_cast<int>(via.size()); ++i) {
    Eigen::Vector2d dy = via[i] - eq.surface_coords;
    double best = dy.norm();
    int stall = 0;
    while (dy.norm() > options.alpha * sigma) {
      if (static_cast<int>(plan.steps.size()) > options.max_steps) {
        return finish(Status::kUnreachable, ViaName(i, via[i]) + " not reached within max_steps = " +
                                                std::to_string(options.max_steps));
      }
      if (!eq.in_contact) {
        return finish(Status::kUnreachable, ViaName(i, via[i]) + " is out of reach: the tip left the surface at " +
                                                FormatPoint(eq.surface_coords));
      }
      if (dy.norm() > sigma) dy *= sigma / dy.norm();
      std::string fail;
      {
        const auto tu = Clock::now();
        const bool ok = jacobians(&fail);
        plan.update_seconds += Seconds(tu);
        if (!ok) return finish(Status::kUnreachable, ViaName(i, via[i]) + " is out of reach: " + fail);
      }
      const MatrixXd& A = J.J_surface_u;
      EquilibriumResult next;
      double internal = 0.0;
      // A re-solve that lands far from the first-order prediction has left the branch (a
      // fold, a snap), or one that takes the force out of the bounds it was within: retry
      // with shorter steps.
      bool followed = false;
      FrictionRows fr;  // [friction] the task rows of the stick/slip step (attempt k)
      VectorXd wedge_grad;  // [friction] dw/du where the contact wedges (computed once)
      for (int k = 0; k < 5 && !followed; ++k, dy *= 0.5) {
        const auto tu = Clock::now();
        // Under current limits a shorter step may still be possible.
        bool ok = false;
        Eigen::Vector2d dy_try = dy;
        for (int h = 0; h < 6; ++h) {
          if (frictional) fr = friction.Rows(dy_try, k);
          if (frictional && friction.ReshapeWanted(fr, dy_try, sigma) && (fr.wedged || reshape_run < kReshapeRun)) {  // [friction] reshape, the tip held
            const bool wedged = fr.wedged;
            sequence_at_eq = false;  // WedgeGradient steps the sequence
            ok = (wedge_grad.size() ||
                  friction.WedgeGradient(model, &sequence, u, eq, dy_try, &wedge_grad, &fail));
            if (ok) {
              fr = friction.ReshapeRows(dy_try, wedge_grad, sigma, k);
              ok = SolveUpdate(fr.task, J, fr.reshape_rhs, u, options, UpdateTerms{fr.dlambda_min, fr.dlambda_max},
                               uw, &du, &fail);
            }
            if (ok || wedged) {
              if (!ok) {
                fail = "the contact wedges: pushing the tip along the path presses it into the surface faster "
                       "than it loads the friction cone, and the shape cannot be changed to free it (" + fail + ")";
              }
              break;
            }
            fr = friction.Rows(dy_try, k);  // a long slip rather than none
          }
          const MatrixXd& task = frictional ? fr.task : A;
          const Eigen::Vector2d& dy_rows = frictional ? fr.rhs : dy_try;
          ok = SolveUpdate(task, J, dy_rows, u, options, UpdateTerms{}, uw, &du12, &fail);
          if (ok) {
            const UpdateTerms terms = force_terms(dy_try.norm(), du12);
            if (std::isfinite(terms.dlambda_min) || std::isfinite(terms.dlambda_max)) {
              ok = SolveUpdate(task, J, dy_rows, u, options, terms, uw, &du, &fail);
              if (!ok) {
                // The force's rows cannot be met beside the task (the force is tied to the
                // tip's motion here, or the limits leave too few coils): eq. (12) alone;
                // the re-solve is still checked against the force's bounds.
                ok = SolveUpdate(task, J, dy_rows, u, options, UpdateTerms{}, uw, &du, &fail);
                ++plan.force_rows_dropped;
              }
            } else {
              du = du12;
            }
          }
          if (ok || options.max_current <= 0.0) break;
          dy_try *= 0.5;
        }
        if (ok) {
          const int ref = revisit(eq.surface_coords);
          if (ref >= 0) {
            RelaxCurrents(frictional ? fr.task : A, J, u, plan.steps[ref].currents, options,
                          options.relaxation * dy_try.norm() / catheter_length, uw, &du);
          }
          internal = InternalMotion(uw, du);
        }
        ++plan.updates;
        plan.update_seconds += Seconds(tu);
        if (!ok) return finish(Status::kUnreachable, ViaName(i, via[i]) + " is out of reach: " + fail);
        next = simulate(eq, &J, du, u + du);
        if (!next.is_success()) continue;
        const double predicted_force = eq.contact_force + J.dlambda_du.dot(du);
        note_force_error(next.in_contact ? std::abs(next.contact_force - predicted_force)
                                         : std::max(predicted_force, std::abs(J.dlambda_du.dot(du))));
        if (!frictional) surface_motion.noalias() = A * du;
        const Eigen::Vector2d motion = frictional ? fr.motion : surface_motion;  // [friction]
        const Eigen::Vector2d predicted = eq.surface_coords + motion;
        const double dy_asked = motion.norm();
        const bool within_before = eq.contact_force >= keep_lo && eq.contact_force <= keep_hi;
        const bool within_after = next.contact_force >= keep_lo && next.contact_force <= keep_hi;
        followed = next.in_contact && (next.surface_coords - predicted).norm() <= 0.5 * dy_asked + 1e-6 &&
                   (!within_before || within_after);
        if (frictional) followed = friction.Follows(eq, next, fr) && (!within_before || within_after);  // [friction]
      }
      // A saddle next to the last equilibrium (what a warm-started Ipopt finds past a fold)
      // is the branch ending, as a snap to another branch is.
      const bool saddle = next.status == Status::kUnstable;
      if (saddle) followed = false;
      if (!next.is_success() && !saddle) {
        return finish(Status::kNotConverged, ViaName(i, via[i]) + ": the equilibrium solve failed: " +
                                                 std::string(StatusName(next.status)) + " (" + next.message + ")");
      }
      if (!followed) {
        return finish(Status::kUnreachable,
                      ViaName(i, via[i]) + " is out of reach: the equilibrium branch ends near " +
                          FormatPoint(eq.surface_coords) + " (the tip snaps or leaves the surface" +
                          (keep_lo > 0.0 || std::isfinite(keep_hi) ? ", or the force leaves its bounds" : "") +
                          (saddle ? "; the nearest equilibrium is a saddle)" : ")"));
      }
      const Eigen::Vector2d desired = eq.surface_coords + (frictional ? fr.motion : surface_motion);
      // [friction] Reshaping steps in a row; a slip step that stuck loaded the contact: the
      // next slips from there rather than reshaping (which would unload it).
      reshape_run = !frictional ? 0 : fr.reshape ? reshape_run + 1 : next.contacts[0].sticking ? kReshapeRun : 0;
      u += du;
      eq = next;
      sequence_at_eq = true;  // next was the last Step's (successful) result
        if (!record(i, internal, desired)) return finish(Status::kNotConverged, "the plan was cancelled");
      note_step();
      dy = via[i] - eq.surface_coords;
      if (dy.norm() < best * (1 - 1e-3)) {
        best = dy.norm();
        stall = 0;
      } else if (++stall > options.stall_steps) {
        return finish(Status::kUnreachable,
                      ViaName(i, via[i]) + " is out of reach: no progress in " +
                          std::to_string(options.stall_steps) + " steps, closest " +
                          std::to_string(best) + " m (the workspace edge" +
                          (options.max_current > 0.0 ? " or the current limit)" : ")"));
      }
    }
    if (plan.first_path_step < 0) plan.first_path_step = static_cast<int>(plan.steps.size()) - 1;
  }
  return finish(Status::kOk, "");
}

}  // namespace cathplan
