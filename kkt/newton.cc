#include "kkt/newton.h"

#include <chrono>
#include <cmath>
#include <iostream>

#include <Eigen/Cholesky>

namespace cathplan {
namespace {

// |h| below this (m) after a contact step counts as on the plane for the active set; the
// final point is projected far tighter than kContactTolerance.
constexpr double kOnPlane = 1e-7;
// A warm start with a contact force this close to the plane (m) starts in contact.
constexpr double kWarmContactGap = 1e-4;

struct Point {
  VectorXd theta;
  double lambda = 0.0;
  bool active = false;
};

double Merit(const Model& model, const VectorXd& u, const VectorXd& theta, double rho, Data& data) {
  ForwardKinematics(model, theta, data);
  double phi = Energy(model, u, data);
  if (rho > 0.0) phi += rho * std::abs(ContactFunction(model, data));
  return phi;
}

}  // namespace

EquilibriumResult SolveWithNewton(const Model& model, const VectorXd& u, const VectorXd& start,
                                  double lambda_start, const EquilibriumOptions& options,
                                  NewtonWorkspace& ws, const NewtonOptions& newton) {
  const auto t0 = std::chrono::steady_clock::now();
  const int N = model.num_dofs();
  Data& data = ws.data;
  KktSystem& kkt = ws.kkt;
  ws.residuals.clear();
  ws.solution_factorized = false;
  EquilibriumResult result;
  result.solver = SolverKind::kNewton;

  Point x{start, 0.0, false};
  // Every vector of the iteration, allocated once.
  VectorXd grad(N), grad_L(N), a = VectorXd::Zero(N), rhs(N + 1), step(N + 1), a_trial_(N);
  VectorXd d(N), trial(N), g_trial(N), a_trial(N);
  const Vec3 normal = model.plane ? model.plane->normal : Vec3::Zero();

  // The start is in contact when it lies on (or past) the plane.
  if (model.plane) {
    ForwardKinematics(model, x.theta, data);
    const double h0 = ContactFunction(model, data);
    // A start from an equilibrium in contact (lambda_start > 0), e.g. a first-order
    // prediction, is off the plane only to second order: begin on the plane.
    if (h0 > -kOnPlane || (lambda_start > 0.0 && h0 > -kWarmContactGap)) {
      x.active = ProjectOntoPlane(model, x.theta, data, a);
      if (!x.active) {
        result.message = "the start penetrates the plane and cannot be moved onto it";
        FinishEquilibrium(model, u, start, 0.0, false, options, data, &result);
        return result;
      }
      x.lambda = std::max(0.0, lambda_start);
    }
  }

  bool converged = false;
  int iter = 0;
  const int max_iter = std::min(options.max_iterations, newton.max_iterations);
  for (; iter <= max_iter; ++iter) {
    // The line search leaves the accepted point's kinematics in data.
    if (data.theta.size() != x.theta.size() || data.theta != x.theta) {
      ForwardKinematics(model, x.theta, data);
    }
    const double U0 = Energy(model, u, data);
    ComputeLoads(model, u, Vec3::Zero(), data);
    Gradient(model, data, grad);
    if (x.active) ContactGradient(model, data, a);
    grad_L = grad + (x.active ? x.lambda : 0.0) * a;
    const double h = model.plane ? ContactFunction(model, data) : 0.0;
    const double residual = grad_L.norm() / std::max(1.0, grad.norm());
    ws.residuals.push_back(residual);
    if (newton.verbose) {
      std::cerr << "newton " << iter << (x.active ? " contact" : " free") << " residual "
                << residual << " h " << h << " lambda " << x.lambda << "\n";
    }
    const bool feasible = x.active ? std::abs(h) <= 1e-12 : h <= 0.0;
    if (residual <= options.tolerance && feasible && x.lambda >= 0.0) {
      converged = true;
      break;
    }
    if (iter == max_iter) break;
    const auto elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (elapsed > options.max_seconds) {
      result.message = "Newton stopped at its time limit";
      break;
    }

    // Factorise the KKT matrix of the Lagrangian at the current multiplier.
    ComputeLoads(model, u, x.active ? Vec3(x.lambda * normal) : Vec3::Zero(), data);
    if (!kkt.Factorize(model, data, x.active)) {
      result.message = "singular KKT matrix at Newton iteration " + std::to_string(iter);
      break;
    }
    rhs.resize(N + (x.active ? 1 : 0));
    rhs.head(N) = -grad;
    if (x.active) rhs[N] = -h;
    kkt.Solve(rhs, &step);
    d = step.head(N);
    double lambda_new = x.active ? step[N] : 0.0;

    // A step that does not descend (an indefinite Hessian): shift the Hessian instead.
    const double rho_d = x.active ? 2.0 * std::abs(lambda_new) + 1e-8 : 0.0;
    const bool descent = grad.dot(d) - rho_d * std::abs(h) < 0.0 ||
                         (x.active && kkt.known_positive_definite());
    if (newton.verbose) {
      std::cerr << "  step |d| " << d.norm() << " lambda_new " << lambda_new << " descent " << descent
                << " pd " << kkt.known_positive_definite() << "\n";
    }
    if (!descent || !d.allFinite()) {
      MatrixXd H(N, N);
      Hessian(model, data, H);
      double mu = std::max(1e-12, 1e-3 * H.diagonal().cwiseAbs().maxCoeff());
      Eigen::LLT<MatrixXd> llt;
      for (int k = 0; k < 60; ++k, mu *= 4.0) {
        llt.compute(H + mu * MatrixXd::Identity(N, N));
        if (llt.info() == Eigen::Success) break;
      }
      if (llt.info() != Eigen::Success) {
        result.message = "no descent direction at Newton iteration " + std::to_string(iter);
        break;
      }
      if (x.active) {
        const VectorXd Hg = llt.solve(grad), Ha = llt.solve(a);
        lambda_new = (h - a.dot(Hg)) / a.dot(Ha);
        d = -(Hg + Ha * lambda_new);
      } else {
        d = -llt.solve(grad);
      }
    }

    if (x.active && lambda_new < 0.0) {
      // The plane pulls: the contact is released; take the free step next iteration.
      x.active = false;
      x.lambda = 0.0;
      continue;
    }

    // Backtracking on the energy (free) or the l1 merit (contact).
    const double rho = x.active ? 2.0 * std::abs(lambda_new) + 1e-8 : 0.0;
    const double phi0 = U0 + rho * std::abs(h);
    const double dphi = grad.dot(d) - rho * std::abs(h);
    double alpha = 1.0;
    bool accepted = false;
    for (int k = 0; k < 40; ++k, alpha *= 0.5) {
      trial = x.theta + alpha * d;
      // In contact, a second-order correction: the step is tangent to the plane only to
      // first order, so move the trial back onto it before judging it; otherwise the
      // curvature of h makes the merit reject good steps (the Maratos effect).
      if (x.active) ProjectOntoPlane(model, trial, data, a_trial_);
      const double phi = Merit(model, u, trial, rho, data);
      // Near the solution the merit is flat to round-off: accept a step that does not
      // raise it beyond that.
      const double slack = 1e-14 * std::max(1.0, std::abs(phi0));
      if (std::isfinite(phi) && phi <= phi0 + 1e-4 * alpha * std::min(dphi, 0.0) + slack) {
        accepted = true;
        break;
      }
      if (k == 0 && std::isfinite(phi)) {
        // In Newton's basin the merit's change drowns in round-off; a full step that
        // halves the KKT residual is taken all the same.
        ComputeLoads(model, u, Vec3::Zero(), data);
        a_trial.setZero();
        Gradient(model, data, g_trial);
        if (x.active) ContactGradient(model, data, a_trial);
        const double r_trial = (g_trial + lambda_new * a_trial).norm() / std::max(1.0, g_trial.norm());
        if (r_trial < 0.5 * residual && (!x.active || std::abs(ContactFunction(model, data)) < kOnPlane)) {
          accepted = true;
          break;
        }
      }
    }
    if (newton.verbose) std::cerr << "  alpha " << alpha << (accepted ? "" : " rejected") << "\n";
    if (!accepted) {
      result.message = "line search failed at Newton iteration " + std::to_string(iter);
      break;
    }

    if (!x.active && model.plane) {
      if (ContactFunction(model, data) > 0.0) {  // data holds the trial's kinematics
        // The step crosses the plane: cut it where it meets the plane (bisection on h),
        // project onto the plane and make the contact active.
        // Regula falsi (Illinois) on h(s), s in [0, alpha]: h is smooth, so a few steps do.
        double lo = 0.0, hi = alpha, h_lo = h, h_hi = ContactFunction(model, data);
        int side = 0;
        for (int k = 0; k < 60 && hi - lo > 1e-15; ++k) {
          const double mid = std::clamp(lo - h_lo * (hi - lo) / (h_hi - h_lo), lo, hi);
          trial = x.theta + mid * d;
          ForwardKinematics(model, trial, data);
          const double h_mid = ContactFunction(model, data);
          if (std::abs(h_mid) < 1e-13) {
            lo = hi = mid;
            break;
          }
          if (h_mid > 0.0) {
            hi = mid;
            h_hi = h_mid;
            if (side == 1) h_lo *= 0.5;
            side = 1;
          } else {
            lo = mid;
            h_lo = h_mid;
            if (side == -1) h_hi *= 0.5;
            side = -1;
          }
        }
        trial = x.theta + hi * d;
        if (!ProjectOntoPlane(model, trial, data, a)) {
          result.message = "could not put the tip on the plane at Newton iteration " +
                           std::to_string(iter);
          break;
        }
        x.active = true;
        x.lambda = 0.0;
        x.theta = trial;
        continue;
      }
    }
    x.theta = trial;
    if (x.active) {
      x.lambda = lambda_new;
      // Keep the tip on the plane against the drift of curvature (data holds x.theta).
      if (std::abs(ContactFunction(model, data)) > kOnPlane) ProjectOntoPlane(model, x.theta, data, a);
    }
  }
  if (!converged && result.message.empty()) {
    result.message = "Newton did not converge in " + std::to_string(max_iter) + " iterations";
  }
  result.iterations = iter;
  // Stability: the factorisation at the solution proves it (dense: Cholesky; structured:
  // inertia); otherwise FinishEquilibrium measures it.
  bool proven_stable = false;
  if (converged && kkt.backend() != KktBackend::kSparse) {
    ForwardKinematics(model, x.theta, data);
    ComputeLoads(model, u, x.active ? Vec3(x.lambda * normal) : Vec3::Zero(), data);
    proven_stable = kkt.ProveStable(model, data, x.active);
  }
  FinishEquilibrium(model, u, x.theta, x.active ? x.lambda : 0.0, converged, options, data,
                    &result, &proven_stable);
  ws.solution_factorized = proven_stable && kkt.factorized() && result.is_success() &&
                           kkt.active() == result.in_contact;
  result.solve_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return result;
}

}  // namespace cathplan
