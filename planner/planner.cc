#include "planner/planner.h"

#include <chrono>
#include <cmath>

#include <Eigen/Cholesky>
#include <Eigen/LU>
#include <Eigen/SVD>

#include "kkt/sequence.h"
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

std::string ViaName(int i, const Eigen::Vector2d& y) {
  return "via point " + std::to_string(i) + " " + FormatPoint(y);
}

// J_q^T P J_q with P = I - J_k^T (J_k J_k^T)^-1 J_k, the projector onto the internal
// motions: |dv|^2 = du^T (J_q^T P J_q) du (eq. 12).
MatrixXd InternalMotionGram(const Jacobians& J) {
  const Eigen::Matrix3d G = J.J_tip_theta * J.J_tip_theta.transpose();
  const MatrixXd JkJq = J.J_tip_theta * J.dtheta_du;
  return J.dtheta_du.transpose() * J.dtheta_du - JkJq.transpose() * G.ldlt().solve(JkJq);
}

// min 1/2 du^T W du  s.t.  A du = b, du_k = fixed_k for k in `fixed`. False if singular.
bool SolveEquality(const MatrixXd& W, const MatrixXd& A, const VectorXd& b,
                   const std::vector<int>& free_idx, const VectorXd& du_fixed, VectorXd* du) {
  const int F = static_cast<int>(free_idx.size()), r = static_cast<int>(A.rows());
  if (F < r) return false;
  MatrixXd K = MatrixXd::Zero(F + r, F + r);
  VectorXd rhs = VectorXd::Zero(F + r);
  const VectorXd W_fixed = W * du_fixed;  // du_fixed is zero on the free set
  const VectorXd b_free = b - A * du_fixed;
  for (int i = 0; i < F; ++i) {
    for (int j = 0; j < F; ++j) K(i, j) = W(free_idx[i], free_idx[j]);
    for (int q = 0; q < r; ++q) K(F + q, i) = K(i, F + q) = A(q, free_idx[i]);
    rhs[i] = -W_fixed[free_idx[i]];
  }
  rhs.tail(r) = b_free;
  Eigen::FullPivLU<MatrixXd> lu(K);
  lu.setThreshold(1e-10);
  if (!lu.isInvertible()) return false;
  const VectorXd sol = lu.solve(rhs);
  *du = du_fixed;
  for (int i = 0; i < F; ++i) (*du)[free_idx[i]] = sol[i];
  return du->allFinite();
}

}  // namespace

bool PlanOptions::IsValid(std::string* why) const {
  auto bad = [&](const std::string& s) {
    *why = s;
    return false;
  };
  if (!(step > 0.0) || !std::isfinite(step)) return bad("step must be a finite number > 0 (m)");
  if (!(alpha > 0.0 && alpha < 1.0)) return bad("alpha must lie in (0, 1)");
  if (!(gamma >= 0.0) || !std::isfinite(gamma)) return bad("gamma must be a finite number >= 0");
  if (max_steps < 1) return bad("max_steps must be >= 1");
  if (!(contact_force >= 0.0) || !std::isfinite(contact_force)) {
    return bad("contact_force must be a finite number >= 0 (N)");
  }
  if (!(max_current >= 0.0) || !std::isfinite(max_current)) {
    return bad("max_current must be a finite number >= 0 (0: unbounded)");
  }
  return true;
}

bool ActuationUpdate(const MatrixXd& task, const Jacobians& J, const VectorXd& dy,
                     const VectorXd& u, const PlanOptions& options, VectorXd* du,
                     double* internal_motion, std::string* why) {
  const int M = static_cast<int>(u.size());
  // W = I + gamma J_q^T P J_q, P = I - J_k^T (J_k J_k^T)^-1 J_k: the internal motions.
  const MatrixXd JqPJq = InternalMotionGram(J);
  const MatrixXd W = MatrixXd::Identity(M, M) + options.gamma * JqPJq;

  // The unbounded closed form, through the same solve with no bound active.
  std::vector<int> free_idx(M);
  for (int k = 0; k < M; ++k) free_idx[k] = k;
  VectorXd fixed = VectorXd::Zero(M);
  const double scale = task.cwiseAbs().maxCoeff();
  if (!(scale > 0.0)) {
    *why = "the task Jacobian is zero";
    return false;
  }
  if (!SolveEquality(W, task, dy, free_idx, fixed, du)) {
    *why = "the task Jacobian is singular: the currents cannot move the tip that way";
    return false;
  }
  if (options.max_current > 0.0) {
    // Active set: clamp the worst violator at its bound and re-solve, until none is left.
    for (int iter = 0; iter < M; ++iter) {
      int worst = -1;
      double worst_excess = 1e-15;
      for (int k : free_idx) {
        const double excess = std::abs(u[k] + (*du)[k]) - options.max_current;
        if (excess > worst_excess) {
          worst_excess = excess;
          worst = k;
        }
      }
      if (worst < 0) break;
      const double bound = u[worst] + (*du)[worst] > 0.0 ? options.max_current : -options.max_current;
      fixed[worst] = bound - u[worst];
      free_idx.erase(std::find(free_idx.begin(), free_idx.end(), worst));
      if (!SolveEquality(W, task, dy, free_idx, fixed, du)) {
        *why = "the current limit of " + std::to_string(options.max_current) +
               " A leaves too few coils free to move the tip that way";
        return false;
      }
    }
    for (int k = 0; k < M; ++k) {
      if (std::abs(u[k] + (*du)[k]) > options.max_current * (1.0 + 1e-12)) {
        *why = "the current limit cannot be met";
        return false;
      }
    }
  }
  *internal_motion = std::sqrt(std::max(0.0, du->dot(JqPJq * *du)));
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
  const double a = size, b = 0.7 * size;
  if (kind == "rectangle") {
    corners = {c + Eigen::Vector2d(-a, -b), c + Eigen::Vector2d(a, -b), c + Eigen::Vector2d(a, b),
               c + Eigen::Vector2d(-a, b)};
  } else if (kind == "rhomboid") {
    corners = {c + Eigen::Vector2d(a, 0), c + Eigen::Vector2d(0, b), c + Eigen::Vector2d(-a, 0),
               c + Eigen::Vector2d(0, -b)};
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
    return plan;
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
  KktSystem kkt(model, options.backend);
  Data data(model);

  // simulate: a step of the sequence solver (kkt/sequence.h) from the previous
  // equilibrium's contact state, warm-started from the first-order prediction, then from
  // the previous equilibrium, then Ipopt from it (frictionless: exactly those solves).
  SequenceOptions sequence_options;
  sequence_options.equilibrium = eq_options;
  sequence_options.kkt = options.backend;
  SequenceSolver sequence(model, sequence_options);
  auto simulate = [&](const EquilibriumResult& prev, const Jacobians* J, const VectorXd& du,
                      const VectorXd& u) {
    const auto ts = Clock::now();
    EquilibriumResult r;
    if (prev.contacts.empty()) {
      r = sequence.Start(u, prev.theta);
    } else {
      sequence.set_state(SequenceSolver::StateFromResult(prev));
      StepGuess guess;
      if (J) {
        guess.theta = prev.theta + J->dtheta_du * du;
        guess.lambda = prev.lambda();
        for (size_t c = 0; c < J->active.size(); ++c) {
          guess.lambda[J->active[c]] =
              std::max(0.0, guess.lambda[J->active[c]] + J->dlambdas_du.row(c).dot(du));
        }
      }
      r = sequence.Step(u, J ? &guess : nullptr);
    }
    plan.simulate_seconds += Seconds(ts);
    return r;
  };

  VectorXd u = start_currents;
  EquilibriumResult eq;
  {
    EquilibriumResult none;
    none.theta = VectorXd::Zero(model.num_dofs());
    eq = simulate(none, nullptr, VectorXd(), u);
  }
  if (!eq.is_success()) {
    return finish(Status::kNotConverged, "the start equilibrium: " + std::string(StatusName(eq.status)) +
                                             " (" + eq.message + ")");
  }
  auto record = [&](int via_index, double internal) {
    PlanStep s;
    s.currents = u;
    s.theta = eq.theta;
    s.tip = eq.tip;
    s.surface = eq.surface_coords;
    s.via_index = via_index;
    s.in_contact = eq.in_contact;
    s.contact_force = eq.contact_force;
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
  record(-1, 0.0);

  Jacobians J;
  VectorXd du;
  // The actuation update: `approach` aims the tip in space (free-space tip Jacobian), else
  // on the surface (eq. 12).
  auto update = [&](bool approach, VectorXd target, double* internal,
                    std::string* fail) -> bool {
    const auto tu = Clock::now();
    bool ok = false;
    if (!ComputeJacobians(model, u, eq, data, kkt, &J, fail)) {
      plan.update_seconds += Seconds(tu);
      return false;
    }
    if (approach) {
      // The approach: the straight tip cannot move along itself (J_tip has a tiny singular
      // value there), so aim for dx in the least-squares sense, damped in the metric W of
      // eq. (12) (Levenberg-Marquardt), rather than as a hard constraint.
      const MatrixXd& T = J.J_tip_u;
      const MatrixXd JqPJq = InternalMotionGram(J);
      const MatrixXd W = MatrixXd::Identity(u.size(), u.size()) + options.gamma * JqPJq;
      const Eigen::JacobiSVD<MatrixXd> svd(T);
      const double mu = 1e-4 * svd.singularValues()[0] * svd.singularValues()[0];
      du = (T.transpose() * T + mu * W).ldlt().solve(T.transpose() * target);
      if (options.max_current > 0.0) {
        // Keep within the limits by shortening the step.
        double s = 1.0;
        for (int k = 0; k < du.size(); ++k) {
          const double room = options.max_current - std::copysign(u[k], du[k]);
          if (std::abs(du[k]) > room) s = std::min(s, std::max(0.0, room) / std::abs(du[k]));
        }
        du *= s;
      }
      *internal = std::sqrt(std::max(0.0, du.dot(JqPJq * du)));
      ++plan.updates;
      plan.update_seconds += Seconds(tu);
      if (!(du.norm() > 0.0) || !du.allFinite()) {
        *fail = "the currents cannot move the tip towards the surface";
        return false;
      }
      return true;
    }
    MatrixXd A = J.J_surface_u;
    if (options.contact_force > 0.0) {
      // Hold the contact force near its target while sliding.
      A.conservativeResize(3, Eigen::NoChange);
      A.row(2) = J.dlambda_du.transpose() * (options.step / options.contact_force);
      const double dlambda = std::clamp(options.contact_force - eq.contact_force,
                                        -0.5 * options.contact_force, 0.5 * options.contact_force);
      target.conservativeResize(3);
      target[2] = dlambda * (options.step / options.contact_force);  // scaled like dy
    }
    // Under current limits a shorter step may still be possible.
    for (int k = 0; k < 6 && !ok; ++k, target.head<2>() *= 0.5) {
      ok = ActuationUpdate(A, J, target, u, options, &du, internal, fail);
      if (options.max_current <= 0.0) break;
    }
    ++plan.updates;
    plan.update_seconds += Seconds(tu);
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
      // Aim at the first via point itself, a quarter step below the plane: the tip lands
      // near it, where the path starts (landing far from it can leave a fold between).
      Vec3 on_surface;
      if (!ChartPoint(*model.surface, chart, via[0], reach, &on_surface)) {
        return finish(Status::kUnreachable, ViaName(0, via[0]) + " is not on the surface: the chart point has no surface point along the normal");
      }
      const Vec3 target = on_surface - model.surface->FreeNormal(on_surface) * (0.25 * sigma);
      Vec3 dx3 = target - eq.tip;
      if (dx3.norm() > sigma) dx3 *= sigma / dx3.norm();
      const VectorXd dx = dx3;
      double internal = 0.0;
      std::string fail;
      if (!update(/*approach=*/true, dx, &internal, &fail)) {
        return finish(Status::kUnreachable, "approaching the surface towards " + ViaName(0, via[0]) + ": " + fail);
      }
      const EquilibriumResult next = simulate(eq, &J, du, u + du);
      if (!next.is_success()) {
        return finish(Status::kNotConverged, "approaching the surface towards " + ViaName(0, via[0]) + ": the equilibrium solve failed: " +
                                                 next.message);
      }
      u += du;
      eq = next;
      if (!record(-1, internal)) return finish(Status::kNotConverged, "the plan was cancelled");
      if (-eq.contact_gap < best_gap * (1 - 1e-3)) {
        best_gap = -eq.contact_gap;
        stall = 0;
      } else if (++stall > options.stall_steps) {
        return finish(Status::kUnreachable, ViaName(0, via[0]) + " is out of reach: the surface cannot be reached, the gap stopped closing at " +
                                                std::to_string(best_gap) + " m");
      }
    }
  }

  // Algorithm 1.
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
      double internal = 0.0;
      std::string fail;
      EquilibriumResult next;
      // A re-solve that lands far from the first-order prediction has left the branch (a
      // fold, a snap): retry with shorter steps.
      bool followed = false;
      for (int k = 0; k < 5 && !followed; ++k, dy *= 0.5) {
        if (!update(/*approach=*/false, dy, &internal, &fail)) {
          return finish(Status::kUnreachable, ViaName(i, via[i]) + " is out of reach: " + fail);
        }
        next = simulate(eq, &J, du, u + du);
        if (!next.is_success()) continue;
        const Eigen::Vector2d predicted = eq.surface_coords + J.J_surface_u * du;
        followed = next.in_contact && (next.surface_coords - predicted).norm() <= 0.5 * dy.norm() + 1e-6;
      }
      if (!next.is_success()) {
        return finish(Status::kNotConverged, ViaName(i, via[i]) + ": the equilibrium solve failed: " +
                                                 std::string(StatusName(next.status)) + " (" + next.message + ")");
      }
      if (!followed) {
        return finish(Status::kUnreachable,
                      ViaName(i, via[i]) + " is out of reach: the equilibrium branch ends near " +
                          FormatPoint(eq.surface_coords) + " (the tip snaps or leaves the surface)");
      }
      u += du;
      eq = next;
      if (!record(i, internal)) return finish(Status::kNotConverged, "the plan was cancelled");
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
