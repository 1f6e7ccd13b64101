#include "kkt/sequence.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <sstream>

#include <Eigen/Cholesky>
#include <Eigen/Eigenvalues>
#include <Eigen/LU>
#include <Eigen/QR>
#include <limits>

#include "kkt/small_cholesky.h"
#include "solver/backends.h"

namespace cathplan {

// An orthonormal tangent basis [t1 t2] of the surface at x (t1 x t2 = free normal): t1 from
// the chart's first axis when there is one, else the coordinate axis most nearly tangent.
Tangent SurfaceTangentBasis(const Model& model, const Vec3& x) {
  const Vec3 n = model.surface->FreeNormal(x);
  Vec3 e;
  if (model.chart) {
    e = model.chart->e1;
  } else {
    int i = 0;
    n.cwiseAbs().minCoeff(&i);
    e = Vec3::Unit(i);
  }
  Vec3 t1 = e - n * n.dot(e);
  if (t1.norm() < 1e-6) {  // the chart axis is along the normal here
    int i = 0;
    n.cwiseAbs().minCoeff(&i);
    t1 = Vec3::Unit(i) - n * n(i);
  }
  t1.normalize();
  Tangent T;
  T.col(0) = t1;
  T.col(1) = n.cross(t1);
  return T;
}

// The tangent basis at x transported from T at x_prev by the least rotation taking one
// normal to the other: the direction of slip measured in T_prev is applied along T.
Tangent TransportTangents(const Model& model, const Tangent& T_prev, const Vec3& x) {
  const Vec3 n0 = T_prev.col(0).cross(T_prev.col(1));
  const Vec3 n1 = model.surface->FreeNormal(x);
  const Eigen::Quaterniond q = Eigen::Quaterniond::FromTwoVectors(n0, n1);
  return q.toRotationMatrix() * T_prev;
}

namespace {

using Clock = std::chrono::steady_clock;
enum class Mode { kFree, kStick, kSlip };

// The stick test by Newton on the pinned problem (dense KKT): every contact of `pinned`
// held at its point x (three equalities; its multiplier nu is the whole contact force, the
// force on the catheter -nu), every contact of `held` on the surface (h = 0, multiplier
// lambda). From theta, where the pinned points are at x. The Hessian of nu^T q is that of
// a point force -nu at q (kinematics.h), so the Lagrangian's is Hessian() of the model with
// those forces. Returns the number of iterations, or -1 when it does not converge.
// The pinned solves' workspace, reused by every solve of a step: the model (copied once a
// step, its forces re-set per solve) and its Data.
struct PinnedWork {
  explicit PinnedWork(const Model& model) : m(model), data(model) {}
  void Reset(const Model& model) {
    m = model;
    base = static_cast<int>(model.forces.size());
    last_f = 0.0;  // (a step's result depends on its state alone, not on earlier steps)
  }
  Model m;
  Data data;
  int base = 0;
  SmallCholesky H_llt;  // of the Hessian (or H + rho C C^T), every iteration
  double last_f = 0.0;  // the factor of rho that made the last shifted one positive definite (this step)
};

int PinnedSolve(const Model& model, const VectorXd& u, const std::vector<int>& pinned,
                const std::vector<Vec3>& x, const std::vector<int>& held, VectorXd& theta,
                std::vector<Vec3>* force, VectorXd* lambda_held, PinnedWork& work,
                MatrixXd* stiffness = nullptr, double* energy = nullptr) {
  const int N = model.num_dofs(), p = static_cast<int>(pinned.size());
  const int h = static_cast<int>(held.size()), c = 3 * p + h;
  Model& m = work.m;
  const int base = work.base;
  m.forces.resize(base);
  for (int k : pinned) {
    PointForce pf;
    pf.link = model.contacts[k].link;
    pf.distance = model.contacts[k].distance;
    m.forces.push_back(pf);
  }
  Data& data = work.data;
  VectorXd nu = VectorXd::Zero(3 * p), lam = VectorXd::Zero(h), g(N), r(N + c);
  VectorXd lambda_full = VectorXd::Zero(m.num_contacts());
  MatrixXd H(N, N), Jq(3, N), C(N, c), K(N + c, N + c), A, HiC;
  Eigen::PartialPivLU<MatrixXd> lu;
  Eigen::LLT<MatrixXd> S_llt;  // of the Schur complement C^T H^-1 C (positive definite)
  bool schur = false;
  double shift = 0.0;  // rho of the last factorisation (0: of H itself)
  double first = -1.0;
  for (int it = 0; it < 30; ++it) {
    for (int i = 0; i < p; ++i) m.forces[base + i].force = -nu.segment<3>(3 * i);
    for (int j = 0; j < h; ++j) lambda_full[held[j]] = lam[j];
    ForwardKinematics(m, theta, data);
    ComputeLagrangianLoads(m, u, lambda_full, data);
    Gradient(m, data, g);
    Hessian(m, data, H);
    ContactGradients(m, data, held, &A);
    for (int i = 0; i < p; ++i) {
      ContactPointJacobian(m, data, pinned[i], Jq);
      C.middleCols(3 * i, 3) = Jq.transpose();
      r.segment<3>(N + 3 * i) = data.contact_point[pinned[i]] - x[i];
    }
    if (h > 0) C.rightCols(h) = A;
    for (int j = 0; j < h; ++j) r[N + 3 * p + j] = ContactFunction(m, data, held[j]);
    r.head(N) = g;
    const double size = r.norm();
    if (first < 0.0) first = size;
    // By the Schur complement on H (Cholesky, when H is positive definite: the usual case,
    // the joints' stiffness dominating), else a full LU of the KKT matrix.
    // (The dense backend's Cholesky, kkt/small_cholesky.h: several times cheaper than
    // Eigen's at these sizes.)
    // Where H is indefinite (the pins' reactions bend it), H + rho C C^T for a rho that
    // makes it positive definite (Finsler, as kkt_system.cc's dense backend), the same
    // step: (H + rho C C^T) d + C mu = -g - rho C r_c where C^T d = -r_c.
    VectorXd d(N + c);
    // (The factor that worked last is tried first: the iterates of a solve, and the solves
    // of a step, need the same one.)
    const double C2 = C.squaredNorm();
    const double H_scale = std::max(1e-300, H.diagonal().cwiseAbs().maxCoeff());
    auto shifted = [&](double f) {
      shift = f * H_scale / C2;
      work.H_llt.L = H;
      work.H_llt.L.noalias() += shift * C.lazyProduct(C.transpose());
      return work.H_llt.FactorInPlace();
    };
    shift = 0.0;
    schur = work.last_f > 0.0 && c > 0 && C2 > 0.0 && shifted(work.last_f);
    if (!schur) {
      shift = 0.0;
      schur = work.H_llt.Compute(H);
      if (schur) work.last_f = 0.0;
    }
    for (double f = 1e2; !schur && c > 0 && C2 > 0.0 && f <= 1e8; f *= 1e2) {
      schur = shifted(f);
      if (schur) work.last_f = f;
    }
    if (!schur) shift = 0.0;
    if (schur) {
      HiC = C;
      work.H_llt.SolveInPlace(&HiC);
      VectorXd Hig = g;
      if (shift != 0.0) Hig.noalias() += shift * (C * r.tail(c));
      work.H_llt.SolveInPlace(Hig.data());
      S_llt.compute(C.transpose().lazyProduct(HiC));
      schur = S_llt.info() == Eigen::Success;
      if (schur) {
        const VectorXd dmu = S_llt.solve(r.tail(c) - C.transpose() * Hig);
        d.head(N) = -(Hig + HiC * dmu);
        d.tail(c) = dmu;
      }
    }
    if (!schur) {
      K.setZero();
      K.topLeftCorner(N, N) = H;
      K.topRightCorner(N, c) = C;
      K.bottomLeftCorner(c, N) = C.transpose();
      lu.compute(K);
      d = lu.solve(-r);
    }
    if (!d.allFinite()) return -1;
    const double dn = d.head(N).norm();
    if (dn > 0.3) d *= 0.3 / dn;  // a trust region on the angles (rad)
    theta += d.head(N);
    nu += d.segment(N, 3 * p);
    lam += d.tail(h);
    if (dn <= 1e-13 * (1.0 + theta.norm())) {
      force->resize(p);
      for (int i = 0; i < p; ++i) (*force)[i] = -nu.segment<3>(3 * i);
      *lambda_held = lam;
      if (stiffness) {
        // -d(force)/dx = dnu/dx: the pins' rows of the KKT inverse (at the last iterate).
        // (With the Schur complement S = C^T H^-1 C the multipliers' block of the inverse
        // is -S^-1.)
        MatrixXd rhs = MatrixXd::Zero(N + c, 3 * p);
        rhs.block(N, 0, 3 * p, 3 * p).setIdentity();
        if (schur) {
          // (Shifted, the multipliers' block is rho I - S^-1.)
          *stiffness = -S_llt.solve(MatrixXd(rhs.bottomRows(c))).topRows(3 * p);
          stiffness->diagonal().array() += shift;
        } else {
          *stiffness = lu.solve(rhs).middleRows(N, 3 * p);
        }
      }
      if (energy) {
        m.forces.resize(base);
        ForwardKinematics(m, theta, data);
        *energy = Energy(m, u, data);
      }
      return it + 1;
    }
  }
  return -1;
}

}  // namespace

// The warm re-solve's workspace: its KKT system keeps the factorisation that proved the
// last result stable, at (theta, lambda, u), for the Jacobians there.
struct WarmWork {
  WarmWork(const Model& model, KktBackend backend) : data(model), kkt(model, backend) {}
  Data data;
  KktSystem kkt;
  bool holds = false;  // kkt is factorised at the last result below
  VectorXd theta, lambda, u;
  VectorXd grad, grad_L, rhs, step, h_W;
  MatrixXd A;
  // The Jacobians' solve (ComputeJacobians with this kkt).
};

struct SequenceSolver::Impl {
  Impl(const Model& model, KktBackend backend)
      : work(model), ws(model, backend), kkt(model, backend), data(model), pinned(model),
        warm(model, backend) {}
  Model work;  // the model with one point force per frictional contact appended
  NewtonWorkspace ws;
  KktSystem kkt;
  Data data;
  PinnedWork pinned;
  WarmWork warm;
};

SequenceSolver::SequenceSolver(const Model& model, const SequenceOptions& options)
    : model_(model), options_(options), impl_(std::make_unique<Impl>(model, options.kkt)) {}

SequenceSolver::~SequenceSolver() = default;

SequenceState SequenceSolver::StateFromResult(const EquilibriumResult& r) {
  SequenceState s;
  s.theta = r.theta;
  s.lambda = r.lambda();
  s.contacts.resize(r.contacts.size());
  for (size_t k = 0; k < r.contacts.size(); ++k) {
    const ContactState& c = r.contacts[k];
    ContactHistory& h = s.contacts[k];
    h.in_contact = c.in_contact;
    h.point = c.position;
    h.force = c.force;
    h.tangential = c.tangential;
    h.sticking = c.sticking;
  }
  return s;
}

namespace {

// The warm re-solve from a first-order guess (the planner's step): Newton on the KKT
// conditions of eq. (8) with the guess's active set W held (the contacts it presses,
// lambda_k > 0) and full steps, the KKT matrix factorised at the guess and reused by the
// following iterations while they contract at least tenfold (a chord iteration, whose
// contraction is of the size of the step), factorised again where they do not. It stops
// where SolveWithNewton does (the contract's residual, feasibility, lambda >= 0, and the
// residual relative to the balance), and one factorisation at the solution proves stability
// and is kept for the Jacobians there (SequenceSolver::ComputeJacobians). False, claiming
// nothing, where W does not hold (a multiplier turns negative, another contact touches),
// an iteration fails to halve the residual, or the KKT matrix is singular or not positive
// definite on W's tangent space: the caller then runs SolveWithNewton from the guess.
bool WarmResolve(const Model& model, const VectorXd& u, const StepGuess& guess,
                 const EquilibriumOptions& options, WarmWork& w, EquilibriumResult* result) {
  constexpr double kFeasible = 1e-12;  // m, as kkt/newton.cc's
  constexpr int kMaxIterations = 12;
  const auto t0 = Clock::now();
  w.holds = false;
  const int N = model.num_dofs(), m = model.num_contacts();
  Data& data = w.data;
  KktSystem& kkt = w.kkt;
  VectorXd theta = guess.theta;
  ForwardKinematics(model, theta, data);
  std::vector<int> candidates;
  for (int k = 0; k < m && k < guess.lambda.size(); ++k) {
    if (guess.lambda[k] > 0.0) candidates.push_back(k);
  }
  const std::vector<int> W = IndependentContacts(model, data, candidates);
  const int a = static_cast<int>(W.size());
  VectorXd lambda = VectorXd::Zero(m);
  for (int k : W) lambda[k] = guess.lambda[k];
  double previous = std::numeric_limits<double>::infinity();
  double factorized_at = previous;  // the residual where kkt was factorised
  // (The factorisation at the previous equilibrium is no good first chord: O(step) away,
  // it contracts about fivefold, the guess's some hundredfold.)
  bool factorized = false, converged = false;
  int iterations = 0;
  NewtonPolish polish;  // SolveWithNewton's stopping rule
  for (int iter = 0; iter <= kMaxIterations; ++iter) {
    if (data.theta.size() != theta.size() || data.theta != theta) ForwardKinematics(model, theta, data);
    // The loads of the Lagrangian at (theta, lambda): their gradient is the residual, and
    // the KKT matrix here (the chord's factorisation, the stability proof at the answer)
    // is of them. grad U = grad_L - A lambda.
    ComputeLagrangianLoads(model, u, lambda, data);
    w.grad_L.resize(N);
    Gradient(model, data, w.grad_L);
    ContactGradients(model, data, W, &w.A);
    w.h_W.resize(a);
    for (int c = 0; c < a; ++c) w.h_W[c] = ContactFunction(model, data, W[c]);
    w.grad = w.grad_L;
    for (int c = 0; c < a; ++c) w.grad -= lambda[W[c]] * w.A.col(c);
    const double residual = w.grad_L.norm() / std::max(1.0, w.grad.norm());
    bool feasible = a == 0 || w.h_W.cwiseAbs().maxCoeff() <= kFeasible;
    for (int k = 0; k < m; ++k) {
      if (std::find(W.begin(), W.end(), k) != W.end()) continue;
      if (ContactFunction(model, data, k) > kFeasible) return false;  // another contact touches
    }
    for (int k : W) {
      if (!(lambda[k] >= 0.0)) return false;  // the surface pulls: W is wrong
    }
    if (!std::isfinite(residual)) return false;
    const double balanced =
        w.grad_L.norm() / std::max(1e-300, NewtonBalanceScale(model, theta, w.grad));
    const bool meets_contract = residual <= options.tolerance && feasible;
    const bool meets_relative = balanced <= std::max(options.tolerance, 1e-13) || w.grad_L.norm() == 0.0;
    if (polish.Stop(residual, meets_contract, meets_relative, &theta, &lambda, nullptr)) {
      converged = true;
      break;
    }
    if (iter == kMaxIterations) return false;
    if (!polish.active && !(residual < 0.5 * previous)) {
      // Not contracting: a fresh factorisation here, unless this one is fresh.
      if (factorized_at == previous) return false;
      factorized = false;
    }
    // A chord that contracts less than tenfold is refactorised.
    if (factorized && !(residual < 0.1 * previous) && !polish.active) factorized = false;
    if (!factorized) {
      if (!kkt.Factorize(model, data, W) || !kkt.known_positive_definite()) return false;
      factorized = true;
      factorized_at = residual;
    }
    w.rhs.resize(N + a);
    w.rhs.head(N) = -w.grad_L;
    w.rhs.tail(a) = -w.h_W;
    kkt.Solve(w.rhs, &w.step);
    if (!w.step.allFinite()) return false;
    theta += w.step.head(N);
    for (int c = 0; c < a; ++c) lambda[W[c]] += w.step[N + c];
    previous = residual;
    ++iterations;
  }
  if (!converged) return false;
  // Stability, proven by the factorisation at the solution (as SolveWithNewton's finish).
  // (The answer is the last iterate, whose Lagrangian loads data holds, unless the polish
  // went back to an earlier one.)
  const bool current = data.theta == theta && data.contact_lambda == lambda;
  if (data.theta != theta) ForwardKinematics(model, theta, data);
  bool proven_stable = false;
  if (options.check_stability && kkt.backend() != KktBackend::kSparse) {
    if (!current) ComputeLagrangianLoads(model, u, lambda, data);
    proven_stable = kkt.ProveStable(model, data, W);
  }
  *result = EquilibriumResult();
  result->solver = SolverKind::kNewton;
  FinishEquilibrium(model, u, theta, lambda, true, options, data, result, &proven_stable);
  result->iterations = iterations;
  result->solve_seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  // The factorisation is at the result's point exactly when stability was proven by it.
  w.holds = proven_stable && kkt.factorized() && kkt.factorized_theta() == result->theta;
  if (w.holds) {
    w.theta = result->theta;
    w.lambda = lambda;
    w.u = u;
  }
  return true;
}

// The inner solve of every step: the planner's order of warm starts (the first-order guess
// by the warm re-solve when `warm_work` is given, else or where it fails by Newton; Newton from
// the previous point; Ipopt from it), or Ipopt alone.
EquilibriumResult InnerSolve(const Model& model, const VectorXd& u, const VectorXd& theta0,
                             const VectorXd& lambda0, const StepGuess* guess,
                             const SequenceOptions& options, NewtonWorkspace& ws, int* solves,
                             int* newton_iterations, WarmWork* warm_work = nullptr) {
  EquilibriumOptions eq = options.equilibrium;
  const WarmStart warm{lambda0.size() > 0 && lambda0.maxCoeff() > 0.0, lambda0};
  if (options.backend == SequenceBackend::kIpopt) {
    ++*solves;
    eq.solver = SolverKind::kIpopt;
    return SolveWithIpopt(model, u, theta0, eq, warm);
  }
  EquilibriumResult r;
  if (warm_work) warm_work->holds = false;
  if (guess && warm_work && guess->lambda.size() == model.num_contacts() &&
      WarmResolve(model, u, *guess, eq, *warm_work, &r)) {
    ++*solves;
    *newton_iterations += r.iterations;
    if (r.is_success()) return r;
    warm_work->holds = false;
    r = EquilibriumResult();
  }
  if (guess) {
    ++*solves;
    r = SolveWithNewton(model, u, guess->theta, guess->lambda, eq, ws);
    *newton_iterations += r.iterations;
  }
  if (!r.is_success()) {
    ++*solves;
    r = SolveWithNewton(model, u, theta0, lambda0, eq, ws);
    *newton_iterations += r.iterations;
  }
  if (!r.is_success()) {
    ++*solves;
    r = SolveWithIpopt(model, u, theta0, eq, warm);
  }
  return r;
}

}  // namespace

EquilibriumResult SequenceSolver::Start(const VectorXd& u, const VectorXd& start) {
  const auto t0 = Clock::now();
  stats_ = StepStats();
  const VectorXd theta0 = start.size() > 0 ? start : VectorXd::Zero(model_.num_dofs());
  EquilibriumResult r;
  std::string why;
  if (!options_.equilibrium.IsValid(&why) || !CheckEquilibriumInput(model_, u, theta0, &why)) {
    r.status = Status::kInvalidRequest;
    r.message = why;
    return r;
  }
  r = InnerSolve(model_, u, theta0, VectorXd::Zero(model_.num_contacts()), nullptr, options_,
                 impl_->ws, &stats_.inner_solves, &stats_.newton_iterations);
  stats_.inner_iterations = r.iterations;
  if (r.is_success()) state_ = StateFromResult(r);
  stats_.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  return r;
}

bool SequenceSolver::ComputeJacobians(const VectorXd& u, const EquilibriumResult& eq,
                                      Jacobians* out, std::string* why) {
  WarmWork& w = impl_->warm;
  const bool reuse = w.holds && w.theta.size() == eq.theta.size() && w.theta == eq.theta &&
                     w.u.size() == u.size() && w.u == u && eq.contacts.size() == static_cast<size_t>(model_.num_contacts()) &&
                     w.lambda == eq.lambda();
  if (!reuse) w.holds = false;  // the factorisation is replaced below
  return cathplan::ComputeJacobians(model_, u, eq, w.data, w.kkt, reuse, out, why);
}

EquilibriumResult SequenceSolver::Step(const VectorXd& u, const StepGuess* guess) {
  impl_->warm.holds = false;
  if (state_.empty()) return Start(u);
  const auto t0 = Clock::now();
  stats_ = StepStats();
  const Model& model = model_;
  const int m = model.num_contacts();
  const int N = model.num_dofs();
  EquilibriumResult r;
  std::string why;
  if (!options_.equilibrium.IsValid(&why) || !CheckEquilibriumInput(model, u, state_.theta, &why)) {
    r.status = Status::kInvalidRequest;
    r.message = why;
    return r;
  }
  if (guess && (guess->theta.size() != N || !guess->theta.allFinite())) guess = nullptr;
  const VectorXd lambda_prev =
      state_.lambda.size() == m ? state_.lambda : VectorXd::Zero(m);

  // The contacts with history.
  std::vector<int> F;
  if (model.friction.enabled() && model.has_surface() &&
      static_cast<int>(state_.contacts.size()) == m) {
    for (int k = 0; k < m; ++k) {
      if (state_.contacts[k].in_contact && model.contacts[k].link > 0) F.push_back(k);
    }
  }
  auto finish = [&](EquilibriumResult res) {
    stats_.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    if (res.is_success()) state_ = StateFromResult(res);
    return res;
  };
  if (F.empty()) {
    // Frictionless: exactly today's solve.
    r = InnerSolve(model, u, state_.theta, lambda_prev, guess, options_, impl_->ws,
                   &stats_.inner_solves, &stats_.newton_iterations, &impl_->warm);
    stats_.inner_iterations = r.iterations;
    return finish(r);
  }
  stats_.frictional = true;

  const int f = static_cast<int>(F.size());
  const double mu_s = model.friction.mu_s, mu_k = model.friction.mu_k;
  const double L = model.length();
  const double eps = 1e-12 * L;
  std::vector<Mode> mode(f, Mode::kStick);
  std::vector<Tangent> T_prev(f);
  std::vector<Vec3> x_prev(f);
  VectorXd z = VectorXd::Zero(2 * f);  // tangential forces in T_prev's coordinates
  for (int c = 0; c < f; ++c) {
    x_prev[c] = state_.contacts[F[c]].point;
    T_prev[c] = SurfaceTangentBasis(model, x_prev[c]);
    z.segment<2>(2 * c) = T_prev[c].transpose() * state_.contacts[F[c]].tangential;
  }
  // The model may change between steps (a tracking run's loads): copied at every step.
  Model& work = impl_->work;
  work = model;
  impl_->pinned.Reset(model);
  const int base_forces = static_cast<int>(model.forces.size());
  for (int c = 0; c < f; ++c) {
    PointForce pf;
    pf.link = model.contacts[F[c]].link;
    pf.distance = model.contacts[F[c]].distance;
    work.forces.push_back(pf);
  }
  std::vector<Tangent> T_now = T_prev;
  VectorXd theta_warm = state_.theta, lambda_warm = lambda_prev;

  // The friction forces are dead loads to the inner solve, so its stability (on the
  // surface's tangent space) is not the frictional equilibrium's: the inner solves skip it,
  // and the result is checked below with the stuck points held.
  SequenceOptions inner_options = options_;
  inner_options.equilibrium.check_stability = false;
  // One inner solve at friction coordinates zz; the residual of the friction conditions.
  EquilibriumResult inner;
  auto solve_at = [&](const VectorXd& zz, const StepGuess* g) {
    for (int c = 0; c < f; ++c) {
      work.forces[base_forces + c].force =
          mode[c] == Mode::kFree ? Vec3::Zero() : Vec3(T_now[c] * zz.segment<2>(2 * c));
    }
    inner = InnerSolve(work, u, theta_warm, lambda_warm, g, inner_options, impl_->ws,
                       &stats_.inner_solves, &stats_.newton_iterations);
    stats_.inner_iterations += inner.iterations;
    return inner.is_success();
  };
  auto residual = [&](const EquilibriumResult& res, const VectorXd& zz, VectorXd* out) {
    out->setZero(2 * f);
    for (int c = 0; c < f; ++c) {
      const ContactState& st = res.contacts[F[c]];
      const Eigen::Vector2d d = T_prev[c].transpose() * (st.position - x_prev[c]);
      if (mode[c] == Mode::kStick) {
        out->segment<2>(2 * c) = d;
      } else if (mode[c] == Mode::kSlip) {
        out->segment<2>(2 * c) =
            zz.segment<2>(2 * c) + mu_k * st.force * d / std::sqrt(d.squaredNorm() + eps * eps);
      } else {
        out->segment<2>(2 * c) = zz.segment<2>(2 * c);
      }
    }
  };
  // (A loose test, 1e3 times the tolerance, accepts a point where the inner solver's
  // accuracy stops the iteration: Ipopt's.)
  auto converged = [&](const EquilibriumResult& res, const VectorXd& res_vec, double loose = 1.0) {
    for (int c = 0; c < f; ++c) {
      const double rn = res_vec.segment<2>(2 * c).norm();
      if (mode[c] == Mode::kStick && rn > loose * options_.friction_tolerance * L) return false;
      if (mode[c] == Mode::kSlip &&
          rn > loose * options_.friction_tolerance * std::max(1e-300, mu_k * res.contacts[F[c]].force) * 1e2)
        return false;
    }
    return true;
  };
  // d residual / dz from the KKT system at the inner solution.
  auto jacobian = [&](const EquilibriumResult& res, MatrixXd* Jz) {
    Data& data = impl_->data;
    ForwardKinematics(work, res.theta, data);
    const std::vector<int> act = IndependentContacts(work, data, res.active_contacts());
    const int a = static_cast<int>(act.size());
    ComputeLagrangianLoads(work, u, res.lambda(), data);
    if (!impl_->kkt.Factorize(work, data, act)) return false;
    MatrixXd rhs = MatrixXd::Zero(N + a, 2 * f);
    std::vector<MatrixXd> Jq(f, MatrixXd(3, N));
    for (int c = 0; c < f; ++c) {
      ContactPointJacobian(work, data, F[c], Jq[c]);
      rhs.block(0, 2 * c, N, 2) = Jq[c].transpose() * T_now[c];
    }
    MatrixXd sol;
    impl_->kkt.Solve(rhs, &sol);
    Jz->setZero(2 * f, 2 * f);
    for (int c = 0; c < f; ++c) {
      const ContactState& st = res.contacts[F[c]];
      const MatrixXd dd = T_prev[c].transpose() * Jq[c] * sol.topRows(N);  // 2 x 2f
      if (mode[c] == Mode::kStick) {
        Jz->middleRows(2 * c, 2) = dd;
      } else if (mode[c] == Mode::kSlip) {
        const Eigen::Vector2d d = T_prev[c].transpose() * (st.position - x_prev[c]);
        const double s2 = d.squaredNorm() + eps * eps, s = std::sqrt(s2);
        const Eigen::Matrix2d Ds = (Eigen::Matrix2d::Identity() * s2 - d * d.transpose()) / (s2 * s);
        Eigen::RowVectorXd dlam = Eigen::RowVectorXd::Zero(2 * f);
        const auto it = std::find(act.begin(), act.end(), F[c]);
        if (it != act.end()) dlam = sol.row(N + (it - act.begin()));
        Jz->middleRows(2 * c, 2) = mu_k * (d / s) * dlam + mu_k * st.force * Ds * dd;
        Jz->block(2 * c, 2 * c, 2, 2) += Eigen::Matrix2d::Identity();
      } else {
        Jz->block(2 * c, 2 * c, 2, 2) = Eigen::Matrix2d::Identity();
      }
    }
    return true;
  };

  // The outer Newton iteration for the current modes.
  auto solve_modes = [&](std::string* fail) {
    VectorXd res_vec, step, res_trial;
    MatrixXd Jz;
    if (!solve_at(z, guess)) {
      *fail = "the equilibrium with the friction forces failed: " + inner.message;
      return false;
    }
    for (int iter = 0;; ++iter) {
      // The friction forces act along the tangent plane at the point reached: where it
      // has turned, the same z is re-solved along it (so that the residual is of one map).
      double turned = 0.0;
      for (int c = 0; c < f; ++c) {
        const Tangent Tn = TransportTangents(model, T_prev[c], inner.contacts[F[c]].position);
        turned = std::max(turned, (Tn - T_now[c]).norm());
        T_now[c] = Tn;
      }
      if (turned > 1e-9) {
        theta_warm = inner.theta;
        lambda_warm = inner.lambda();
        if (!solve_at(z, nullptr)) {
          *fail = "the equilibrium with the friction forces failed: " + inner.message;
          return false;
        }
      }
      residual(inner, z, &res_vec);
      if (converged(inner, res_vec)) return true;
      if (iter >= options_.max_friction_iterations) {
        *fail = "the friction iteration did not converge in " +
                std::to_string(options_.max_friction_iterations) + " iterations";
        return false;
      }
      ++stats_.friction_iterations;
      if (!jacobian(inner, &Jz)) {
        *fail = "singular KKT matrix in the friction iteration";
        return false;
      }
      const Eigen::PartialPivLU<MatrixXd> lu(Jz);
      step = -lu.solve(res_vec);
      if (!step.allFinite()) {
        *fail = "singular friction Jacobian";
        return false;
      }
      // Natural monotonicity (Deuflhard): accept the first step along which the Newton
      // correction of the old Jacobian shrinks.
      const double size0 = step.norm();
      theta_warm = inner.theta;
      lambda_warm = inner.lambda();
      const EquilibriumResult before = inner;
      double alpha = 1.0;
      bool accepted = false;
      for (int h = 0; h < 12; ++h, alpha *= 0.5) {
        const VectorXd zt = z + alpha * step;
        if (solve_at(zt, nullptr)) {
          residual(inner, zt, &res_trial);
          const double size1 = lu.solve(res_trial).norm();
          if (size1 <= (1.0 - 0.25 * alpha) * size0 || size0 <= 1e-14 * (z.norm() + 1e-300) ||
              converged(inner, res_trial)) {
            z = zt;
            accepted = true;
            break;
          }
        }
      }
      if (!accepted) {
        inner = before;
        // Round-off floor: the step is below what the residual can resolve.
        residual(inner, z, &res_vec);
        if (converged(inner, res_vec, 1e3)) return true;
        *fail = "the friction iteration stalled (no step reduces the residual)";
        return false;
      }
      theta_warm = inner.theta;
      lambda_warm = inner.lambda();
    }
  };

  // Stick test, then slip steps for the contacts outside the cone; contacts that lift off
  // drop out.
  std::string fail;
  bool ok = false;
  // The stick test first by Newton on the pinned problem, the contacts without friction
  // held on the surface; when it converges to a point that the contacts admit (forces
  // pressing, nothing penetrating), its reactions decide stick or slip and start the
  // outer iteration where the stuck contacts already balance. Otherwise the outer
  // iteration does the stick test itself.
  bool pinned_start = false;
  {
    std::vector<int> held;
    for (int k = 0; k < m; ++k) {
      if (state_.contacts.size() == static_cast<size_t>(m) && state_.contacts[k].in_contact &&
          model.contacts[k].link > 0 && std::find(F.begin(), F.end(), k) == F.end()) {
        held.push_back(k);
      }
    }
    VectorXd theta_pin = state_.theta, lambda_held;
    std::vector<Vec3> reaction;
    const int its = PinnedSolve(model, u, F, x_prev, held, theta_pin, &reaction, &lambda_held, impl_->pinned);
    if (its >= 0 && (lambda_held.size() == 0 || lambda_held.minCoeff() >= 0.0)) {
      stats_.pinned_iterations = its;
      Data& data = impl_->data;
      ForwardKinematics(model, theta_pin, data);
      bool admissible = true;
      for (int k = 0; k < m && admissible; ++k) {
        if (std::find(F.begin(), F.end(), k) == F.end() &&
            std::find(held.begin(), held.end(), k) == held.end() &&
            ContactFunction(model, data, k) > kContactTolerance) {
          admissible = false;
        }
      }
      if (admissible) {
        pinned_start = true;
        theta_warm = theta_pin;
        lambda_warm = VectorXd::Zero(m);
        for (size_t j = 0; j < held.size(); ++j) lambda_warm[held[j]] = lambda_held[j];
        for (int c = 0; c < f; ++c) {
          const Vec3 n = model.surface->FreeNormal(x_prev[c]);
          const double fn = n.dot(reaction[c]);
          const Vec3 ft = reaction[c] - n * fn;
          z.segment<2>(2 * c) = T_prev[c].transpose() * ft;
          lambda_warm[F[c]] = std::max(0.0, fn);
          // A pin that pulls (fn <= 0) cannot stick: the point slides (or lifts off).
          if (fn <= 0.0) {
            mode[c] = Mode::kSlip;
            z.segment<2>(2 * c).setZero();
          } else if (ft.norm() > mu_s * fn) {
            mode[c] = Mode::kSlip;
            z.segment<2>(2 * c) *= mu_k * fn / ft.norm();
          }
        }
      }
    }
  }
  // The slip step as a minimisation in the slipping points' displacements delta_c (2 a
  // point, in T_prev): each delta pins the point at the surface point reached from
  // x_prev + T_prev delta (the stuck ones at x_prev), the pinned solve gives the reduced
  // energy E(delta) = U and its gradient T_prev^T f_t, and Newton minimises the
  // incremental potential Phi = E + sum_c mu_k f_n,c |delta_c|_eps with f_n lagged from
  // the previous iterate and iterated to agreement. Phi is convex near a stable state
  // (its Hessian is the pinned stiffness plus mu_k f_n (I - s s^T) / |delta|). Its
  // solution starts the outer iteration below, which then only polishes.
  std::vector<int> slipping;
  for (int c = 0; c < f; ++c)
    if (mode[c] == Mode::kSlip) slipping.push_back(c);
  if (pinned_start && !slipping.empty()) {
    std::vector<int> held;
    for (int k = 0; k < m; ++k) {
      if (state_.contacts[k].in_contact && model.contacts[k].link > 0 &&
          std::find(F.begin(), F.end(), k) == F.end()) {
        held.push_back(k);
      }
    }
    std::vector<int> pins;  // contacts of F pinned (stuck or slipping), in F's order
    std::vector<int> pin_of(f, -1);
    for (int c = 0; c < f; ++c) {
      if (mode[c] == Mode::kFree) continue;
      pin_of[c] = static_cast<int>(pins.size());
      pins.push_back(F[c]);
    }
    const int sN = static_cast<int>(slipping.size());
    VectorXd delta = VectorXd::Zero(2 * sN), fn_lag(sN);
    VectorXd theta_s = theta_warm, lh;
    std::vector<Vec3> R, targets(pins.size());
    MatrixXd S;
    double U = 0.0;
    auto targets_at = [&](const VectorXd& dl) {
      for (int c = 0; c < f; ++c)
        if (pin_of[c] >= 0) targets[pin_of[c]] = x_prev[c];
      for (int i = 0; i < sN; ++i) {
        const int c = slipping[i];
        Vec3 y = x_prev[c] + T_prev[c] * dl.segment<2>(2 * i);
        Vec3 on;
        if (model.surface->Project(y, &on)) y = on;
        targets[pin_of[c]] = y;
      }
    };
    auto pinned_at = [&](const VectorXd& dl, VectorXd& th) {
      targets_at(dl);
      const int its = PinnedSolve(model, u, pins, targets, held, th, &R, &lh, impl_->pinned, &S, &U);
      if (its > 0) stats_.pinned_iterations += its;
      return its > 0;
    };
    bool ok_slip = pinned_at(delta, theta_s);
    // Newton on the stationarity of Phi, g(delta) = T^T f_t + mu_k f_n s(delta) = 0 (dE/dy
    // is the pin's force on the catheter; S = dnu/dx = -d(force)/dx), with the normal
    // force's own derivative df_n/ddelta = -n^T S T included: the agreement of
    // the lagged normal force is then reached at Newton's rate, not a fixed point's.
    auto gradient = [&](const VectorXd& dl, VectorXd* g, MatrixXd* Jg) {
      g->resize(2 * sN);
      if (Jg) Jg->setZero(2 * sN, 2 * sN);
      for (int i = 0; i < sN; ++i) {
        const int c = slipping[i], pc = pin_of[c];
        const Vec3 n = model.surface->FreeNormal(targets[pc]);
        fn_lag[i] = n.dot(R[pc]);
        const Vec3 ft = R[pc] - n * fn_lag[i];
        const Eigen::Vector2d d = dl.segment<2>(2 * i);
        const double s2 = d.squaredNorm() + eps * eps, sn = std::sqrt(s2);
        g->segment<2>(2 * i) = T_prev[c].transpose() * ft + mu_k * fn_lag[i] * d / sn;
        if (!Jg) continue;
        const Mat3 P = Mat3::Identity() - n * n.transpose();
        for (int j = 0; j < sN; ++j) {
          const int cj = slipping[j], pj = pin_of[cj];
          const Mat3 Sij = S.block(3 * pc, 3 * pj, 3, 3);
          Jg->block(2 * i, 2 * j, 2, 2) = -T_prev[c].transpose() * P * Sij * T_prev[cj] -
                                          mu_k * (d / sn) * (n.transpose() * Sij * T_prev[cj]);
        }
        // (At delta ~ 0, a cone's tip, the norm's curvature ~1/eps is left out: the first
        // step is the stiffness's, scaled below.)
        if (dl.norm() > 1e3 * eps) Jg->block(2 * i, 2 * i, 2, 2) +=
            mu_k * std::max(0.0, fn_lag[i]) * (Eigen::Matrix2d::Identity() * s2 - d * d.transpose()) / (s2 * sn);
      }
    };
    for (int iter = 0; ok_slip && iter < options_.max_friction_iterations; ++iter) {
      VectorXd g;
      MatrixXd Jg;
      gradient(delta, &g, &Jg);
      bool done = true;
      for (int i = 0; i < sN; ++i) {
        done = done && g.segment<2>(2 * i).norm() <=
                           options_.friction_tolerance * 1e2 * std::max(1e-300, mu_k * std::abs(fn_lag[i]));
      }
      if (done) break;
      ++stats_.friction_iterations;
      VectorXd step = -Jg.partialPivLu().solve(g);
      if (!step.allFinite()) {
        ok_slip = false;
        break;
      }
      if (delta.norm() <= 1e3 * eps) {
        // From delta = 0 (a cone's tip) the stiffness alone relaxes all of f_t: keep the
        // part beyond the kinetic cone.
        for (int i = 0; i < sN; ++i) {
          const double ft = (g.segment<2>(2 * i)).norm();
          if (ft > 0.0) step.segment<2>(2 * i) *= std::max(0.05, 1.0 - mu_k * std::max(0.0, fn_lag[i]) / ft);
        }
      }
      const double g0 = g.norm();
      const VectorXd theta0 = theta_s, delta0 = delta;
      bool accepted = false;
      for (double alpha = 1.0; alpha > 1e-3; alpha *= 0.5) {
        delta = delta0 + alpha * step;
        theta_s = theta0;
        if (!pinned_at(delta, theta_s)) continue;
        VectorXd gt;
        gradient(delta, &gt, nullptr);
        if (gt.norm() <= (1.0 - 1e-4 * alpha) * g0) {
          accepted = true;
          break;
        }
      }
      if (!accepted) {
        delta = delta0;
        theta_s = theta0;
        ok_slip = false;
        break;
      }
    }
    // Slipping means moving: a solution with f_n <= 0 has lifted off (the outer
    // iteration then decides), as has one where the minimisation did not converge.
    for (int i = 0; ok_slip && i < sN; ++i) ok_slip = fn_lag[i] > 0.0;
    if (ok_slip) {
      theta_warm = theta_s;
      lambda_warm = VectorXd::Zero(m);
      for (size_t j = 0; j < held.size(); ++j) lambda_warm[held[j]] = lh[j];
      for (int c = 0; c < f; ++c) {
        if (pin_of[c] < 0) continue;
        const Vec3& y = targets[pin_of[c]];
        const Vec3 n = model.surface->FreeNormal(y);
        const Vec3 ft = R[pin_of[c]] - n * n.dot(R[pin_of[c]]);
        lambda_warm[F[c]] = std::max(0.0, n.dot(R[pin_of[c]]));
        T_now[c] = TransportTangents(model, T_prev[c], y);
        z.segment<2>(2 * c) = T_now[c].transpose() * ft;
      }
    }
  }

  for (int round = 0; round < 2 * f + 2; ++round) {
    ++stats_.mode_rounds;
    if (!(pinned_start && round == 0)) {
      theta_warm = state_.theta;
      lambda_warm = lambda_prev;
    }
    ok = solve_modes(&fail);
    if (!ok) break;
    bool changed = false;
    for (int c = 0; c < f; ++c) {
      const ContactState& st = inner.contacts[F[c]];
      const double ft = z.segment<2>(2 * c).norm();
      if (mode[c] != Mode::kFree && (!st.in_contact || st.force <= 0.0)) {
        mode[c] = Mode::kFree;
        z.segment<2>(2 * c).setZero();
        changed = true;
      } else if (mode[c] == Mode::kStick && ft > mu_s * st.force) {
        mode[c] = Mode::kSlip;
        // Start the slip step at the kinetic cone along the stuck force.
        z.segment<2>(2 * c) *= mu_k * st.force / ft;
        changed = true;
      }
    }
    if (!changed) break;
  }
  if (!ok) {
    r = inner;
    if (r.is_success()) r.status = Status::kNotConverged;
    r.message = "friction: " + fail;
    stats_.seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    return r;
  }
  r = inner;
  r.frictional = true;
  // What the result reports is of the catheter: the energy without the friction forces'
  // potential; every contact's tangential force and whether it sticks.
  ForwardKinematics(model, r.theta, impl_->data);
  r.energy = Energy(model, u, impl_->data);
  if (options_.equilibrium.check_stability) {
    // Stability with the stuck points held: the Hessian of the Lagrangian (friction forces
    // included) on the tangent space of every active contact and of the stuck points'
    // tangential constraints.
    Data& data = impl_->data;
    ForwardKinematics(work, r.theta, data);
    ComputeLagrangianLoads(work, u, r.lambda(), data);
    MatrixXd H(N, N), A, Jq(3, N);
    Hessian(work, data, H);
    // A sliding point's friction force turns with its motion: the incremental potential's
    // mu_k f_n |delta| has curvature mu_k f_n (I - s s^T) / |delta| across the slip
    // (f_n lagged), which the dead load of the inner solve does not see.
    for (int c = 0; c < f; ++c) {
      if (mode[c] != Mode::kSlip) continue;
      const ContactState& st = r.contacts[F[c]];
      const Eigen::Vector2d d = T_prev[c].transpose() * (st.position - x_prev[c]);
      const double s2 = d.squaredNorm() + eps * eps, sn = std::sqrt(s2);
      const Eigen::Matrix2d Ds = (Eigen::Matrix2d::Identity() * s2 - d * d.transpose()) / (s2 * sn);
      ContactPointJacobian(work, data, F[c], Jq);
      const MatrixXd JT = T_prev[c].transpose() * Jq;  // 2 x N
      H += mu_k * std::max(0.0, st.force) * JT.transpose() * Ds * JT;
    }
    ContactGradients(work, data, r.active_contacts(), &A);
    std::vector<VectorXd> cols;
    for (int j = 0; j < A.cols(); ++j) cols.push_back(A.col(j));
    for (int c = 0; c < f; ++c) {
      if (mode[c] != Mode::kStick) continue;
      ContactPointJacobian(work, data, F[c], Jq);
      for (int e = 0; e < 2; ++e) cols.push_back(Jq.transpose() * T_now[c].col(e));
    }
    MatrixXd C(N, cols.size());
    for (size_t j = 0; j < cols.size(); ++j) C.col(j) = cols[j];
    double k_min = std::numeric_limits<double>::infinity();
    for (const Vec3& k : model.stiffness) k_min = std::min(k_min, k.minCoeff());
    // Stable when the reduced Hessian minus 1e-10 k_min is positive definite: proven by a
    // Cholesky factorisation (an eigen-decomposition costs as much as a warm re-solve).
    MatrixXd Hr;
    if (C.cols() == 0) {
      Hr = H;
    } else {
      Eigen::ColPivHouseholderQR<MatrixXd> qr(C);
      qr.setThreshold(1e-10);
      const int rank = static_cast<int>(qr.rank());
      if (rank < N) {
        const MatrixXd Q = qr.householderQ();
        const MatrixXd Z = Q.rightCols(N - rank);
        Hr = Z.transpose() * H * Z;
      }
    }
    if (Hr.size() > 0) Hr.diagonal().array() -= 1e-10 * k_min;
    r.stable = Hr.size() == 0 || Eigen::LLT<MatrixXd>(Hr).info() == Eigen::Success;
    if (!r.stable && r.status == Status::kOk) {
      r.status = Status::kUnstable;
      r.message = "friction: a stationary point that is not a minimum with the stuck points held (a saddle)";
    }
  }
  for (int c = 0; c < f; ++c) {
    ContactState& st = r.contacts[F[c]];
    if (mode[c] == Mode::kFree) continue;
    st.tangential = T_now[c] * z.segment<2>(2 * c);
    st.sticking = mode[c] == Mode::kStick;
    if (st.sticking) {
      ++stats_.stick_contacts;
    } else {
      ++stats_.slip_contacts;
    }
  }
  return finish(r);
}

std::string DescribeFriction(const Model& model, const EquilibriumResult& result) {
  std::ostringstream os;
  for (size_t k = 0; k < result.contacts.size(); ++k) {
    const ContactState& c = result.contacts[k];
    if (!c.in_contact) continue;
    const double ratio = c.force > 0.0 ? c.tangential.norm() / c.force : 0.0;
    if (os.tellp() > 0) os << ", ";
    os << model.contacts[k].name << (c.sticking ? " sticks" : " slides") << " (ratio " << ratio << ")";
  }
  return os.str();
}

}  // namespace cathplan
