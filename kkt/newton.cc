#include "kkt/newton.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <iostream>

#include <Eigen/Cholesky>

namespace cathplan {
namespace {

// |h| below this (m) after a contact step counts as on the surface for the active set; the
// final point is projected far tighter than kContactTolerance.
constexpr double kOnSurface = 1e-7;
// A warm start with a contact force this close to the surface (m) starts in contact.
constexpr double kWarmContactGap = 1e-4;
// An inactive contact with h above this (m) is violated: the point is not feasible.
constexpr double kFeasible = 1e-12;

// The scale of the forces that balance in eq. (8): the larger of the springs' torques
// K (phi - rest) and the loads' (grad U minus those). Newton's residual is also held to the
// tolerance relative to it, so that a small catheter (|grad U| << 1, where the contract's
// residual is absolute) still converges to full precision: the multipliers are then exact
// to about tolerance, not tolerance / |grad h|.
double BalanceScale(const Model& model, const VectorXd& theta, const VectorXd& grad) {
  const int n = model.num_joints();
  double spring2 = 0.0, load2 = 0.0;
  for (int i = 0; i < n; ++i) {
    const Vec3 k = model.stiffness[i].cwiseProduct(theta.segment<3>(3 * i) - model.rest[i]);
    spring2 += k.squaredNorm();
    load2 += (grad.segment<3>(3 * i) - k).squaredNorm();
  }
  return std::sqrt(std::max(spring2, load2));
}

// min 1/2 mu^T M mu + q^T mu over mu >= 0 (M symmetric positive semidefinite), by a
// Lawson-Hanson active set: the dual of the step's inequality QP (StepQp). M's columns are
// formed lazily: column(i) is called once, when multiplier i first becomes free, and must
// fill M.col(i); the others are never read (mu is zero there). M is regularised by 1e-12 of
// its largest diagonal entry formed, which picks a least-norm multiplier for dependent
// constraints.
template <typename Column>
VectorXd NonNegativeQp(MatrixXd& M, const VectorXd& q, Column&& column) {
  const int m = static_cast<int>(q.size());
  VectorXd mu = VectorXd::Zero(m);
  if (m == 0) return mu;
  const double tol = 1e-13 * std::max(1e-300, q.cwiseAbs().maxCoeff());
  std::vector<char> is_free(m, 0), formed(m, 0);
  std::vector<int> F;
  double diag_max = 1e-300;
  VectorXd z(m), w(m);
  for (int outer = 0; outer < 3 * m + 10; ++outer) {
    // w = M mu + q over the free columns (mu vanishes elsewhere).
    w = q;
    for (int i = 0; i < m; ++i)
      if (mu[i] != 0.0) w.noalias() += mu[i] * M.col(i);
    int add = -1;
    double most = -tol;
    for (int i = 0; i < m; ++i) {
      if (!is_free[i] && w[i] < most) {
        most = w[i];
        add = i;
      }
    }
    if (add < 0) break;
    is_free[add] = 1;
    if (!formed[add]) {
      column(add);
      formed[add] = 1;
      diag_max = std::max(diag_max, std::abs(M(add, add)));
    }
    const double reg = 1e-12 * diag_max;
    for (int inner = 0; inner < 3 * m + 10; ++inner) {
      F.clear();
      for (int i = 0; i < m; ++i)
        if (is_free[i]) F.push_back(i);
      const int f = static_cast<int>(F.size());
      MatrixXd MF(f, f);
      VectorXd qF(f);
      for (int a = 0; a < f; ++a) {
        qF[a] = q[F[a]];
        for (int b = 0; b < f; ++b) MF(a, b) = M(F[a], F[b]);
      }
      MF.diagonal().array() += reg;
      const VectorXd zF = MF.ldlt().solve(-qF);
      z.setZero();
      for (int a = 0; a < f; ++a) z[F[a]] = zF[a];
      if (zF.minCoeff() > 0.0) {
        mu = z;
        break;
      }
      // Step from mu towards z until the first free multiplier reaches zero.
      double alpha = 1.0;
      for (int i : F) {
        if (z[i] <= 0.0) alpha = std::min(alpha, mu[i] / std::max(1e-300, mu[i] - z[i]));
      }
      mu += alpha * (z - mu);
      for (int i : F) {
        if (mu[i] <= 1e-300 || (z[i] <= 0.0 && mu[i] <= 1e-15 * std::max(1e-300, mu.maxCoeff()))) {
          mu[i] = 0.0;
          is_free[i] = 0;
        }
      }
    }
  }
  return mu;
}

bool Contains(const std::vector<int>& set, int k) {
  return std::find(set.begin(), set.end(), k) != set.end();
}

// The kinematics of x in data, computed only when data holds another configuration (the
// projection and the line search leave the point they ended at in data).
void Kinematics(const Model& model, const VectorXd& x, Data& data) {
  if (data.theta.size() != x.size() || data.theta != x) ForwardKinematics(model, x, data);
}

// A Levenberg shift of the Hessian at data: the Cholesky factor of H + mu I for the
// smallest mu = 1e-3 max|H_ii| 4^k that makes it positive definite. False when none does.
bool ShiftedCholesky(const Model& model, const Data& data, Eigen::LLT<MatrixXd>* llt) {
  const int N = model.num_dofs();
  MatrixXd H(N, N);
  Hessian(model, data, H);
  double mu = std::max(1e-12, 1e-3 * H.diagonal().cwiseAbs().maxCoeff());
  for (int k = 0; k < 60; ++k, mu *= 4.0) {
    llt->compute(H + mu * MatrixXd::Identity(N, N));
    if (llt->info() == Eigen::Success) return true;
  }
  return false;
}

}  // namespace

EquilibriumResult SolveWithNewton(const Model& model, const VectorXd& u, const VectorXd& start,
                                  double lambda_tip, const EquilibriumOptions& options,
                                  NewtonWorkspace& ws, const NewtonOptions& newton) {
  VectorXd lambda = VectorXd::Zero(model.num_contacts());
  if (lambda.size() > 0) lambda[0] = lambda_tip;
  return SolveWithNewton(model, u, start, lambda, options, ws, newton);
}

EquilibriumResult SolveWithNewton(const Model& model, const VectorXd& u, const VectorXd& start,
                                  const VectorXd& lambda_start, const EquilibriumOptions& options,
                                  NewtonWorkspace& ws, const NewtonOptions& newton) {
  const auto t0 = std::chrono::steady_clock::now();
  const int N = model.num_dofs();
  const int m = model.num_contacts();
  Data& data = ws.data;
  KktSystem& kkt = ws.kkt;
  ws.residuals.clear();
  EquilibriumResult result;
  result.solver = SolverKind::kNewton;

  VectorXd theta = start;
  VectorXd lambda = VectorXd::Zero(m);  // non-zero on W only
  std::vector<int> W;
  // Every vector of the iteration, allocated once.
  VectorXd grad(N), grad_L(N), rhs(N), step(N), d(N), trial(N), g_trial(N), gl_trial(N), h_W,
      lambda_new;
  MatrixXd A, A_trial;

  auto finish = [&](bool converged) {
    result.iterations = std::max(0, static_cast<int>(ws.residuals.size()) - 1);
    // Stability: the factorisation at the solution proves it (dense: Cholesky; structured:
    // inertia); otherwise FinishEquilibrium measures it.
    // (Not asked for, FinishEquilibrium reports it stable without a proof: none is made.)
    bool proven_stable = false;
    if (converged && options.check_stability && kkt.backend() != KktBackend::kSparse) {
      Kinematics(model, theta, data);
      ComputeLagrangianLoads(model, u, lambda, data);
      proven_stable = kkt.ProveStable(model, data, W);
    }
    FinishEquilibrium(model, u, theta, lambda, converged, options, data, &result, &proven_stable);
    result.solve_seconds =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return result;
  };

  // The start is in contact where it lies on (or past) the surface, or, for an equilibrium
  // in contact (lambda_start > 0, e.g. a first-order prediction), off it to second order.
  if (m > 0) {
    ForwardKinematics(model, theta, data);
    std::vector<int> candidates;
    for (int k = 0; k < m; ++k) {
      const double h0 = ContactFunction(model, data, k);
      const double l0 = k < lambda_start.size() ? lambda_start[k] : 0.0;
      if (h0 > -kOnSurface || (l0 > 0.0 && h0 > -kWarmContactGap)) candidates.push_back(k);
    }
    W = IndependentContacts(model, data, candidates);
    if (!W.empty() && !ProjectOntoContacts(model, W, theta, data)) {
      result.message = "the start penetrates the surface and cannot be moved onto it";
      theta = start;
      W.clear();
      return finish(false);
    }
    for (int k : W) lambda[k] = std::max(0.0, k < lambda_start.size() ? lambda_start[k] : 0.0);
  }

  bool converged = false;
  NewtonPolish polish;  // the last point that met the contract, while polishing
  const int max_iter = std::min(options.max_iterations, newton.max_iterations);
  for (int iter = 0; iter <= max_iter; ++iter) {
    // The line search leaves the accepted point's kinematics in data.
    if (data.theta.size() != theta.size() || data.theta != theta) {
      ForwardKinematics(model, theta, data);
    }
    const double U0 = Energy(model, u, data);
    ComputeLoads(model, u, Vec3::Zero(), data);
    Gradient(model, data, grad);
    int a = static_cast<int>(W.size());
    ContactGradients(model, data, W, &A);
    h_W.resize(a);
    for (int c = 0; c < a; ++c) h_W[c] = ContactFunction(model, data, W[c]);
    grad_L = grad;
    for (int c = 0; c < a; ++c) grad_L += lambda[W[c]] * A.col(c);
    const double residual = grad_L.norm() / std::max(1.0, grad.norm());
    ws.residuals.push_back(residual);
    double worst_gap = a > 0 ? h_W.cwiseAbs().maxCoeff() : 0.0;
    bool feasible = worst_gap <= 1e-12;
    for (int k = 0; k < m && feasible; ++k) {
      if (!Contains(W, k) && ContactFunction(model, data, k) > kFeasible) feasible = false;
    }
    if (newton.verbose) {
      std::cerr << "newton " << iter << " |W| " << a << " residual " << residual << " max|h_W| "
                << worst_gap << " feasible " << feasible << "\n";
    }
    bool lambda_ok = true;
    for (int k : W) lambda_ok = lambda_ok && lambda[k] >= 0.0;
    const double balanced = grad_L.norm() / std::max(1e-300, BalanceScale(model, theta, grad));
    const bool meets_contract = residual <= options.tolerance && feasible && lambda_ok;
    // (Relative to the balance, round-off sets a floor of ~1e-14: a tolerance below it is
    // held absolutely only.)
    const bool meets_relative = balanced <= std::max(options.tolerance, 1e-13) || grad_L.norm() == 0.0;
    if (polish.Stop(residual, meets_contract, meets_relative, &theta, &lambda, &W)) {
      converged = true;
      break;
    }
    if (iter == max_iter) break;
    const auto elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    if (elapsed > options.max_seconds) {
      result.message = "Newton stopped at its time limit";
      break;
    }

    // Factorise the KKT matrix of the Lagrangian at the current multipliers.
    ComputeLagrangianLoads(model, u, lambda, data);
    const bool factorized_free = W.empty();
    if (!kkt.Factorize(model, data, W)) {
      result.message = "singular KKT matrix at Newton iteration " + std::to_string(iter);
      break;
    }
    rhs.resize(N + a);
    rhs.head(N) = -grad;
    rhs.tail(a) = -h_W;
    kkt.Solve(rhs, &step);
    d = step.head(N);
    lambda_new = step.tail(a);

    // A step that does not descend (an indefinite Hessian): shift the Hessian instead.
    const double rho_d = a > 0 ? 2.0 * lambda_new.cwiseAbs().maxCoeff() + 1e-8 : 0.0;
    const double h_l1_0 = a > 0 ? h_W.cwiseAbs().sum() : 0.0;
    const bool descent = grad.dot(d) - rho_d * h_l1_0 < 0.0 || (a > 0 && kkt.known_positive_definite());
    if (newton.verbose) {
      std::cerr << "  step |d| " << d.norm() << " descent " << descent << " pd "
                << kkt.known_positive_definite() << "\n";
    }
    if (!descent || !d.allFinite()) {
      Eigen::LLT<MatrixXd> llt;
      if (!ShiftedCholesky(model, data, &llt)) {
        result.message = "no descent direction at Newton iteration " + std::to_string(iter);
        break;
      }
      const VectorXd Hg = llt.solve(grad);
      if (a > 0) {
        const MatrixXd HA = llt.solve(A);
        lambda_new = (A.transpose() * HA).ldlt().solve(h_W - A.transpose() * Hg);
        d = -(Hg + HA * lambda_new);
      } else {
        d = -Hg;
      }
    }

    // The step's inequality QP over every nearby contact,
    //   min g^T d + 1/2 d^T H_L d  s.t.  h_k + grad h_k^T d <= 0,
    // chooses the new W, several contacts entering and leaving at once, where W is wrong:
    // the surface pulls at a contact of W (a negative multiplier), or the step pushes
    // several contacts outside W through the surface to first order (a rod falling onto a
    // wall: without the QP they would all enter W, most to leave it again at the next
    // iteration, each iteration then costing a border of all of them). One contact pushed
    // through enters by the projection below, as the QP would make it.
    std::vector<int> C;
    MatrixXd& A_C = ws.scratch_A;
    bool step_qp = a > 0 && lambda_new.minCoeff() < 0.0;
    if (step_qp || (m > 1 && d.allFinite())) {
      const double near = 0.05 * model.length();
      for (int k = 0; k < m; ++k) {
        if (Contains(W, k) || ContactFunction(model, data, k) > -near) C.push_back(k);
      }
      ContactGradients(model, data, C, &A_C);
      if (!step_qp) {
        int pushed = 0;
        for (size_t c = 0; c < C.size(); ++c) {
          if (!Contains(W, C[c]) && ContactFunction(model, data, C[c]) + A_C.col(c).dot(d) > 0.0) {
            ++pushed;
          }
        }
        step_qp = pushed >= 2;
      }
    }
    if (step_qp) {
      // Dual: a non-negative QP in the multipliers, with H_L^-1 from one factorisation and
      // H_L^-1 grad h_k formed only for the contacts the QP frees (a few of the many
      // nearby), so that it costs O(n) per contact that matters and O(n) per nearby one.
      const int c_size = static_cast<int>(C.size());
      VectorXd h_C(c_size), y_g, col;
      for (int c = 0; c < c_size; ++c) h_C[c] = ContactFunction(model, data, C[c]);
      MatrixXd& Y = ws.scratch_Y;
      Y.resize(N, c_size);
      Eigen::LLT<MatrixXd> llt;
      // A factorisation of H_L alone and positive definite: the one of this iteration when
      // W was empty, else a new one, else (indefinite) a Levenberg shift's.
      const bool use_kkt =
          (factorized_free && kkt.known_positive_definite()) ||
          (kkt.Factorize(model, data, std::vector<int>{}) && kkt.known_positive_definite());
      if (!use_kkt && !ShiftedCholesky(model, data, &llt)) {
        result.message = "no convex step QP at Newton iteration " + std::to_string(iter);
        break;
      }
      auto solve_h = [&](const VectorXd& b, VectorXd* x) {
        if (use_kkt) {
          kkt.Solve(b, x);
        } else {
          *x = llt.solve(b);
        }
      };
      solve_h(grad, &y_g);
      MatrixXd& M = ws.scratch_M;
      M.resize(c_size, c_size);
      const VectorXd q = A_C.transpose() * y_g - h_C;
      const VectorXd mu = NonNegativeQp(M, q, [&](int i) {
        solve_h(VectorXd(A_C.col(i)), &col);
        Y.col(i) = col;
        M.col(i).noalias() = A_C.transpose() * col;
      });
      d = -y_g;
      for (int c = 0; c < c_size; ++c)
        if (mu[c] != 0.0) d -= mu[c] * Y.col(c);
      std::vector<int> enter;
      for (size_t c = 0; c < C.size(); ++c)
        if (mu[c] > 0.0) enter.push_back(C[c]);
      W = IndependentContacts(model, data, enter);
      lambda.setZero();
      a = static_cast<int>(W.size());
      lambda_new.resize(a);
      for (int c = 0; c < a; ++c) {
        lambda_new[c] = mu[std::find(C.begin(), C.end(), W[c]) - C.begin()];
      }
      ContactGradients(model, data, W, &A);
      h_W.resize(a);
      for (int c = 0; c < a; ++c) h_W[c] = ContactFunction(model, data, W[c]);
      if (newton.verbose) std::cerr << "  step QP: |W| " << a << " |d| " << d.norm() << "\n";
    }

    // Backtracking on the energy (free) or the l1 merit (contact).
    const double h_l1 = a > 0 ? h_W.cwiseAbs().sum() : 0.0;
    const double rho = a > 0 ? 2.0 * lambda_new.cwiseAbs().maxCoeff() + 1e-8 : 0.0;
    const double phi0 = U0 + rho * h_l1;
    const double dphi = grad.dot(d) - rho * h_l1;
    auto merit = [&](const VectorXd& x) {
      Kinematics(model, x, data);
      double phi = Energy(model, u, data);
      for (int k : W) phi += rho * std::abs(ContactFunction(model, data, k));
      return phi;
    };
    double alpha = 1.0;
    bool accepted = false;
    for (int k = 0; k < 40; ++k, alpha *= 0.5) {
      trial = theta + alpha * d;
      // In contact, a second-order correction: the step is tangent to the surface only to
      // first order, so move the trial back onto it before judging it; otherwise the
      // curvature of h makes the merit reject good steps (the Maratos effect).
      if (a > 0) ProjectOntoContacts(model, W, trial, data);
      const double phi = merit(trial);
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
        Gradient(model, data, g_trial);
        ContactGradients(model, data, W, &A_trial);
        gl_trial = g_trial;
        bool on = true;
        for (int c = 0; c < a; ++c) {
          gl_trial += lambda_new[c] * A_trial.col(c);
          on = on && std::abs(ContactFunction(model, data, W[c])) < kOnSurface;
        }
        const double r_trial = gl_trial.norm() / std::max(1.0, g_trial.norm());
        if (r_trial < 0.5 * residual && on) {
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
    for (int c = 0; c < a; ++c) lambda[W[c]] = lambda_new[c];

    // Contacts the step pushed through the surface enter W, several at once: the trial is
    // projected onto all of them. Where that projection fails, the step is shortened.
    std::vector<int> entering;
    for (int halvings = 0; halvings < 30; ++halvings) {
      // data holds the trial's kinematics (merit()).
      std::vector<int> violated;
      for (int k = 0; k < m; ++k) {
        if (!Contains(W, k) && ContactFunction(model, data, k) > 0.0) violated.push_back(k);
      }
      if (violated.empty()) break;
      std::vector<int> candidate = W;
      candidate.insert(candidate.end(), violated.begin(), violated.end());
      const std::vector<int> kept = IndependentContacts(model, data, candidate);
      VectorXd projected = trial;
      if (ProjectOntoContacts(model, kept, projected, data)) {
        bool none_left = true;
        for (int k = 0; k < m && none_left; ++k) {
          if (!Contains(kept, k) && ContactFunction(model, data, k) > kFeasible) none_left = false;
        }
        if (none_left) {
          for (int k : kept) {
            if (!Contains(W, k)) entering.push_back(k);
          }
          W = kept;
          trial = projected;
          break;
        }
      }
      alpha *= 0.5;
      trial = theta + alpha * d;
      if (a > 0) ProjectOntoContacts(model, W, trial, data);
      Kinematics(model, trial, data);
    }
    if (newton.verbose && !entering.empty()) {
      std::cerr << "  " << entering.size() << " contacts enter\n";
    }
    std::sort(W.begin(), W.end());
    theta = trial;
    // Keep the contacts on the surface against the drift of curvature.
    if (!W.empty()) {
      Kinematics(model, theta, data);
      double drift = 0.0;
      for (int k : W) drift = std::max(drift, std::abs(ContactFunction(model, data, k)));
      if (drift > 1e-12) ProjectOntoContacts(model, W, theta, data);
    }
  }
  if (!converged && result.message.empty()) {
    result.message = "Newton did not converge in " + std::to_string(max_iter) + " iterations";
  }
  return finish(converged);
}

}  // namespace cathplan

namespace cathplan {

double NewtonBalanceScale(const Model& model, const VectorXd& theta, const VectorXd& grad) {
  return BalanceScale(model, theta, grad);
}

}  // namespace cathplan
