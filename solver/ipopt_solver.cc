#include <algorithm>
#include <chrono>
#include <cmath>
#include <mutex>
#include <utility>

#include <IpIpoptApplication.hpp>
#include <IpIpoptData.hpp>
#include <IpTNLP.hpp>

#include "kkt/newton.h"
#include "solver/backends.h"
#include "solver/lifted_nlp.h"

namespace cathplan {
namespace {

using Ipopt::Index;
using Ipopt::Number;

// Debian's Ipopt 3.11 / MUMPS keeps unsynchronised statics (dependencies.md).
std::mutex& IpoptMutex() {
  static std::mutex mutex;
  return mutex;
}

// How a contact point's row enters an Ipopt run: h_k <= 0 (the interior point), or, in the
// polish of its active set, h_k = 0 (active) or no bound at all (inactive).
enum class ContactRow { kInequality, kActive, kInactive };

// What both formulations share: the contact rows' bounds, the cancellation every iteration
// polls, and what a run reports back: Ipopt's status, theta, the contact multipliers, the
// iterations.
class EquilibriumTnlp : public Ipopt::TNLP {
 public:
  EquilibriumTnlp(const std::atomic<bool>* cancel, std::vector<ContactRow> rows)
      : rows_(std::move(rows)), cancel_(cancel) {}

  void ContactBounds(Index k, Number* g_l, Number* g_u) const {
    const ContactRow row = k < static_cast<Index>(rows_.size()) ? rows_[k] : ContactRow::kInequality;
    *g_l = row == ContactRow::kActive ? 0.0 : -2e19;
    *g_u = row == ContactRow::kInactive ? 2e19 : 0.0;
  }

  bool intermediate_callback(Ipopt::AlgorithmMode, Index, Number, Number, Number, Number, Number,
                             Number, Number, Number, Index, const Ipopt::IpoptData*,
                             Ipopt::IpoptCalculatedQuantities*) override {
    return !(cancel_ && cancel_->load(std::memory_order_relaxed));
  }

  Ipopt::SolverReturn status_ = Ipopt::UNASSIGNED;
  VectorXd theta_;
  VectorXd lambda_;  // one per contact point
  int iterations_ = 0;

 protected:
  std::vector<ContactRow> rows_;  // empty: every row an inequality

 private:
  const std::atomic<bool>* cancel_;
};

// Eq. (3) as an Ipopt TNLP in the joint angles (the "reduced" formulation, "ipopt-reduced"):
// variables theta (3n), one constraint h_k(theta) <= 0 per contact point (the tip, or the tip
// and the body), whose row holds the 3 link_k entries it depends on, and the exact Hessian
// of the Lagrangian obj_factor U + sum_k lambda_k h_k, dense lower triangle.
class ReducedNlp : public EquilibriumTnlp {
 public:
  ReducedNlp(const Model& model, const VectorXd& u, const VectorXd& start, const WarmStart& warm,
             const std::atomic<bool>* cancel, std::vector<ContactRow> rows)
      : EquilibriumTnlp(cancel, std::move(rows)), model_(model), u_(u), start_(start), warm_(warm),
        data_(model), N_(model.num_dofs()), m_(model.num_contacts()) {
    theta_ = start;
    for (int k = 0; k < m_; ++k) {
      cols_.push_back(3 * std::min(model.contacts[k].link, model.num_joints()));
      nnz_jac_ += cols_.back();
    }
  }

  bool get_nlp_info(Index& n, Index& m, Index& nnz_jac_g, Index& nnz_h_lag,
                    IndexStyleEnum& index_style) override {
    n = N_;
    m = m_;
    nnz_jac_g = nnz_jac_;
    nnz_h_lag = N_ * (N_ + 1) / 2;
    index_style = C_STYLE;
    return true;
  }

  bool get_bounds_info(Index n, Number* x_l, Number* x_u, Index m, Number* g_l,
                       Number* g_u) override {
    for (Index i = 0; i < n; ++i) {
      x_l[i] = -2e19;
      x_u[i] = 2e19;
    }
    for (Index k = 0; k < m; ++k) ContactBounds(k, &g_l[k], &g_u[k]);
    return true;
  }

  bool get_starting_point(Index n, bool init_x, Number* x, bool init_z, Number* z_L,
                          Number* z_U, Index m, bool init_lambda, Number* lambda) override {
    if (init_x) Eigen::Map<VectorXd>(x, n) = start_;
    if (init_z) {  // theta has no bounds: their multipliers are zero
      std::fill(z_L, z_L + n, 0.0);
      std::fill(z_U, z_U + n, 0.0);
    }
    if (init_lambda) {
      for (Index k = 0; k < m; ++k) {
        lambda[k] = k < warm_.lambda.size() ? warm_.lambda[k] : 0.0;
      }
    }
    return true;
  }

  bool eval_f(Index n, const Number* x, bool new_x, Number& obj) override {
    Update(n, x, new_x);
    obj = Energy(model_, u_, data_);
    return std::isfinite(obj);
  }

  bool eval_grad_f(Index n, const Number* x, bool new_x, Number* grad) override {
    Update(n, x, new_x);
    ComputeLoads(model_, u_, Vec3::Zero(), data_);
    Eigen::Map<VectorXd> g(grad, n);
    Gradient(model_, data_, g);
    return g.allFinite();
  }

  bool eval_g(Index n, const Number* x, bool new_x, Index m, Number* g) override {
    Update(n, x, new_x);
    for (Index k = 0; k < m; ++k) g[k] = ContactFunction(model_, data_, k);
    return true;
  }

  bool eval_jac_g(Index n, const Number* x, bool new_x, Index m, Index, Index* iRow,
                  Index* jCol, Number* values) override {
    if (m == 0) return true;
    if (values == nullptr) {
      Index e = 0;
      for (Index k = 0; k < m; ++k) {
        for (Index j = 0; j < cols_[k]; ++j, ++e) {
          iRow[e] = k;
          jCol[e] = j;
        }
      }
      return true;
    }
    Update(n, x, new_x);
    if (grad_h_.size() != n) grad_h_.resize(n);
    Index e = 0;
    for (Index k = 0; k < m; ++k) {
      ContactGradient(model_, data_, k, grad_h_);
      for (Index j = 0; j < cols_[k]; ++j) values[e++] = grad_h_[j];
    }
    return true;
  }

  bool eval_h(Index n, const Number* x, bool new_x, Number obj_factor, Index m,
              const Number* lambda, bool, Index, Index* iRow, Index* jCol,
              Number* values) override {
    if (values == nullptr) {
      Index k = 0;
      for (Index r = 0; r < n; ++r)
        for (Index c = 0; c <= r; ++c) {
          iRow[k] = r;
          jCol[k] = c;
          ++k;
        }
      return true;
    }
    Update(n, x, new_x);
    const VectorXd lam = m > 0 ? VectorXd(Eigen::Map<const VectorXd>(lambda, m)) : VectorXd();
    if (H_.rows() != n) H_.resize(n, n);
    if (obj_factor != 0.0) {
      // obj_factor (U + sum_k (lambda_k / obj_factor) h_k): the contact loads of the multipliers.
      ComputeLagrangianLoads(model_, u_, m > 0 ? VectorXd(lam / obj_factor) : lam, data_);
      Hessian(model_, data_, H_);
      H_ *= obj_factor;
    } else {
      // sum_k lambda_k Hess h_k, as the difference of two Hessians that differ by the
      // contact loads.
      ComputeLagrangianLoads(model_, u_, lam, data_);
      Hessian(model_, data_, H_);
      MatrixXd H0(n, n);
      ComputeLoads(model_, u_, Vec3::Zero(), data_);
      Hessian(model_, data_, H0);
      H_ -= H0;
    }
    Index k = 0;
    for (Index r = 0; r < n; ++r)
      for (Index c = 0; c <= r; ++c) values[k++] = H_(r, c);
    return H_.allFinite();
  }

  void finalize_solution(Ipopt::SolverReturn status, Index n, const Number* x, const Number*,
                         const Number*, Index m, const Number*, const Number* lambda, Number,
                         const Ipopt::IpoptData* ip_data,
                         Ipopt::IpoptCalculatedQuantities*) override {
    status_ = status;
    theta_ = Eigen::Map<const VectorXd>(x, n);
    lambda_ = m > 0 ? VectorXd(Eigen::Map<const VectorXd>(lambda, m)) : VectorXd();
    iterations_ = ip_data ? ip_data->iter_count() : 0;
  }

 private:
  void Update(Index n, const Number* x, bool new_x) {
    if (new_x || !have_x_) {
      ForwardKinematics(model_, Eigen::Map<const VectorXd>(x, n), data_);
      have_x_ = true;
    }
  }

  const Model& model_;
  const VectorXd& u_;
  const VectorXd& start_;
  WarmStart warm_;
  Data data_;
  Index N_, m_;
  std::vector<Index> cols_;  // the leading entries of theta that contact k depends on
  Index nnz_jac_ = 0;
  bool have_x_ = false;
  MatrixXd H_;
  VectorXd grad_h_;
};

// The lifted formulation of solver/lifted_nlp.h ("ipopt"): sparse Jacobian and Hessian. The
// start is theta's forward kinematics; with a warm start, every multiplier is given: the
// contact forces of the nearby solution and the equality multipliers that one backward
// pass makes consistent with them (the links' internal forces and moments).
class LiftedTnlp : public EquilibriumTnlp {
 public:
  LiftedTnlp(const Model& model, const VectorXd& u, const VectorXd& start, const WarmStart& warm,
             const std::atomic<bool>* cancel, std::vector<ContactRow> rows)
      : EquilibriumTnlp(cancel, std::move(rows)), nlp_(model, u), start_(start), warm_(warm),
        m_(model.num_contacts()) {
    theta_ = start;
  }

  bool get_nlp_info(Index& n, Index& m, Index& nnz_jac_g, Index& nnz_h_lag,
                    IndexStyleEnum& index_style) override {
    n = nlp_.num_variables();
    m = nlp_.num_constraints();
    nnz_jac_g = static_cast<Index>(nlp_.jacobian_rows().size());
    nnz_h_lag = static_cast<Index>(nlp_.hessian_rows().size());
    index_style = C_STYLE;
    return true;
  }

  bool get_bounds_info(Index n, Number* x_l, Number* x_u, Index m, Number* g_l,
                       Number* g_u) override {
    std::fill(x_l, x_l + n, -2e19);
    std::fill(x_u, x_u + n, 2e19);
    const Index equalities = nlp_.num_equalities();
    std::fill(g_l, g_l + equalities, 0.0);
    std::fill(g_u, g_u + equalities, 0.0);
    for (Index r = equalities; r < m; ++r) ContactBounds(r - equalities, &g_l[r], &g_u[r]);
    return true;
  }

  bool get_starting_point(Index n, bool init_x, Number* x, bool init_z, Number* z_L,
                          Number* z_U, Index m, bool init_lambda, Number* lambda) override {
    const VectorXd x0 = nlp_.Lift(start_);
    if (init_x) Eigen::Map<VectorXd>(x, n) = x0;
    if (init_z) {  // no bounds: their multipliers are zero
      std::fill(z_L, z_L + n, 0.0);
      std::fill(z_U, z_U + n, 0.0);
    }
    if (init_lambda) {
      VectorXd contact = VectorXd::Zero(m_);
      for (Index k = 0; k < m_ && k < warm_.lambda.size(); ++k) contact[k] = warm_.lambda[k];
      if (!nlp_.SetPoint(x0)) return false;
      have_x_ = false;
      Eigen::Map<VectorXd>(lambda, m) = nlp_.EqualityMultipliers(contact);
    }
    return true;
  }

  bool eval_f(Index n, const Number* x, bool new_x, Number& obj) override {
    if (!Update(n, x, new_x)) return false;
    obj = nlp_.Objective();
    return std::isfinite(obj);
  }

  bool eval_grad_f(Index n, const Number* x, bool new_x, Number* grad) override {
    if (!Update(n, x, new_x)) return false;
    Eigen::Map<VectorXd> g(grad, n);
    nlp_.ObjectiveGradient(g);
    return g.allFinite();
  }

  bool eval_g(Index n, const Number* x, bool new_x, Index m, Number* g) override {
    if (!Update(n, x, new_x)) return false;
    Eigen::Map<VectorXd> c(g, m);
    nlp_.Constraints(c);
    return c.allFinite();
  }

  bool eval_jac_g(Index n, const Number* x, bool new_x, Index, Index nele_jac, Index* iRow,
                  Index* jCol, Number* values) override {
    if (values == nullptr) {
      std::copy(nlp_.jacobian_rows().begin(), nlp_.jacobian_rows().end(), iRow);
      std::copy(nlp_.jacobian_cols().begin(), nlp_.jacobian_cols().end(), jCol);
      return true;
    }
    if (!Update(n, x, new_x)) return false;
    Eigen::Map<VectorXd> v(values, nele_jac);
    nlp_.JacobianValues(v);
    return v.allFinite();
  }

  bool eval_h(Index n, const Number* x, bool new_x, Number obj_factor, Index m,
              const Number* lambda, bool, Index nele_hess, Index* iRow, Index* jCol,
              Number* values) override {
    if (values == nullptr) {
      std::copy(nlp_.hessian_rows().begin(), nlp_.hessian_rows().end(), iRow);
      std::copy(nlp_.hessian_cols().begin(), nlp_.hessian_cols().end(), jCol);
      return true;
    }
    if (!Update(n, x, new_x)) return false;
    Eigen::Map<VectorXd> v(values, nele_hess);
    nlp_.HessianValues(obj_factor, Eigen::Map<const VectorXd>(lambda, m), v);
    return v.allFinite();
  }

  void finalize_solution(Ipopt::SolverReturn status, Index n, const Number* x, const Number*,
                         const Number*, Index m, const Number*, const Number* lambda, Number,
                         const Ipopt::IpoptData* ip_data,
                         Ipopt::IpoptCalculatedQuantities*) override {
    status_ = status;
    theta_ = nlp_.Theta(Eigen::Map<const VectorXd>(x, n));
    lambda_ = Eigen::Map<const VectorXd>(lambda, m).tail(m_);
    iterations_ = ip_data ? ip_data->iter_count() : 0;
  }

 private:
  // False where the point has no Log (Ipopt then cuts the step).
  bool Update(Index n, const Number* x, bool new_x) {
    if (new_x || !have_x_) {
      point_ok_ = nlp_.SetPoint(Eigen::Map<const VectorXd>(x, n));
      have_x_ = true;
    }
    return point_ok_;
  }

  LiftedNlp nlp_;
  const VectorXd& start_;
  WarmStart warm_;
  Index m_;
  bool have_x_ = false;
  bool point_ok_ = false;
};

const char* DescribeIpoptStatus(Ipopt::SolverReturn s) {
  switch (s) {
    case Ipopt::SUCCESS: return "converged";
    case Ipopt::MAXITER_EXCEEDED: return "Ipopt stopped at its iteration limit";
    case Ipopt::CPUTIME_EXCEEDED: return "Ipopt stopped at its time limit";
    case Ipopt::STOP_AT_TINY_STEP: return "Ipopt stopped at a tiny step";
    case Ipopt::STOP_AT_ACCEPTABLE_POINT: return "Ipopt stopped at an acceptable point";
    case Ipopt::LOCAL_INFEASIBILITY: return "Ipopt converged to a point of local infeasibility";
    case Ipopt::USER_REQUESTED_STOP: return "the solve was cancelled";
    case Ipopt::DIVERGING_ITERATES: return "Ipopt's iterates diverged";
    case Ipopt::RESTORATION_FAILURE: return "Ipopt's restoration phase failed";
    case Ipopt::ERROR_IN_STEP_COMPUTATION: return "Ipopt failed to compute a step";
    case Ipopt::INVALID_NUMBER_DETECTED: return "Ipopt met a non-finite number";
    default: return "Ipopt failed";
  }
}


/// The scale of a contact force on this catheter (N): EI / L^2 with EI the mean bending
/// stiffness times segment length of its joints and L its length. Ipopt's first contact
/// multipliers (bound_mult_init_val, 1 by default: about 400 times this on the catheters of
/// the tests) start there.
double ContactForceScale(const Model& model) {
  double EI = 0.0;
  const int n = model.num_joints();
  for (int i = 1; i <= n; ++i) {
    const double segment = 0.5 * (model.link_length[i - 1] + model.link_length[i]);
    EI += std::min(model.stiffness[i - 1].x(), model.stiffness[i - 1].y()) * segment / n;
  }
  const double L = model.length();
  return L > 0.0 && EI > 0.0 ? EI / (L * L) : 1.0;
}

// A polish run is Newton's method from a converged point: a few iterations, or it failed.
constexpr int kPolishIterations = 20;

// The Newton finish (IpoptFinish::kNewton). The interior point stops at kFinishTolerance
// (Ipopt's scaled NLP error: dual and primal infeasibility and complementarity, against the
// caller's 1e-11 by default): three decades above the target, its iterates converge
// superlinearly and the active set is settled. Measured on the BM_Contact rods: Ipopt 4-5
// iterations and Newton 1 for a tip contact, 9 and 2 for ten body contacts (before: 5-6 and
// a polish round of 1; 11 and 7 polish rounds of 2, a new Ipopt application each). Loosened to 1e-3, a reduced-formulation run stopped early enough for
// Newton to reach another equilibrium (IpoptFinishTest catches it); 1e-7 ... 1e-11 all pass.
constexpr double kFinishTolerance = 1e-8;
// Newton polishes kFinishDepth below the caller's tolerance (else to it): with dependent
// contacts (links lying flat) a residual of 4e-12 left theta 1e-9 from Newton's own answer.
constexpr double kFinishDepth = 1e-2;

// One Ipopt run of a formulation, under the process-wide mutex.
struct IpoptRun {
  Ipopt::ApplicationReturnStatus app_status = Ipopt::Internal_Error;
  Ipopt::SolverReturn status = Ipopt::UNASSIGNED;
  VectorXd theta, lambda;
  int iterations = 0;
  bool converged() const {
    return status == Ipopt::SUCCESS || status == Ipopt::STOP_AT_ACCEPTABLE_POINT;
  }
};

IpoptRun RunIpopt(const Model& model, const VectorXd& u, const VectorXd& start,
                  const EquilibriumOptions& options, SolverKind kind, const WarmStart& warm,
                  std::vector<ContactRow> rows, const std::atomic<bool>* cancel) {
  const bool lifted = kind == SolverKind::kIpopt;
  const bool polish = !rows.empty();
  Ipopt::SmartPtr<EquilibriumTnlp> nlp;
  if (lifted) {
    nlp = new LiftedTnlp(model, u, start, warm, cancel, std::move(rows));
  } else {
    nlp = new ReducedNlp(model, u, start, warm, cancel, std::move(rows));
  }
  IpoptRun run;
  {
    std::lock_guard<std::mutex> lock(IpoptMutex());
    Ipopt::SmartPtr<Ipopt::IpoptApplication> app = IpoptApplicationFactory();
    Ipopt::OptionsList& o = *app->Options();
    o.SetIntegerValue("print_level", 0);
    o.SetStringValue("sb", "yes");
    o.SetNumericValue("tol", options.tolerance);
    o.SetIntegerValue("max_iter", polish ? std::min(options.max_iterations, kPolishIterations)
                                         : options.max_iterations);
    o.SetNumericValue("max_cpu_time", options.max_seconds);
    o.SetNumericValue("bound_relax_factor", 0.0);
    if (lifted) {
      // Measured on the lifted chains (README § Benchmarks): AMD orders them with the least
      // work of MUMPS's orderings; a factorisation needs more than 5 % above MUMPS's
      // estimate (at 5 % it reallocated and refactorised); the iterative refinement step
      // Ipopt takes by default is rarely needed; the adaptive barrier converges in the tube
      // where the monotone one does not.
      o.SetIntegerValue("mumps_mem_percent", 50);
      o.SetIntegerValue("mumps_pivot_order", 0);
      o.SetIntegerValue("min_refinement_steps", 0);
      o.SetStringValue("mu_strategy", "adaptive");
      if (model.has_surface()) o.SetNumericValue("bound_mult_init_val", ContactForceScale(model));
      // Cold, the consistent equality multipliers are zero (the backward pass with no
      // contact force: nu_i = 0 always, y^p_i = 0): no least-squares estimate, which costs a
      // factorisation.
      if (!warm.enabled) o.SetNumericValue("constr_mult_init_max", 0.0);
    } else {
      o.SetIntegerValue("mumps_mem_percent", 5);
    }
    if (kind == SolverKind::kIpoptLbfgs) {
      o.SetStringValue("hessian_approximation", "limited-memory");
    }
    if (warm.enabled) {
      o.SetStringValue("warm_start_init_point", "yes");
      o.SetNumericValue("mu_init", 1e-9);
      o.SetNumericValue("warm_start_bound_push", 1e-9);
      o.SetNumericValue("warm_start_bound_frac", 1e-9);
      o.SetNumericValue("warm_start_slack_bound_push", 1e-9);
      o.SetNumericValue("warm_start_slack_bound_frac", 1e-9);
      o.SetNumericValue("warm_start_mult_bound_push", 1e-9);
    }
    run.app_status = app->Initialize();
    if (run.app_status == Ipopt::Solve_Succeeded) run.app_status = app->OptimizeTNLP(nlp);
  }
  run.status = nlp->status_;
  run.theta = nlp->theta_;
  run.lambda = nlp->lambda_.size() == model.num_contacts() ? nlp->lambda_
                                                           : VectorXd::Zero(model.num_contacts());
  run.iterations = nlp->iterations_;
  return run;
}

// The interior point leaves every contact a gap s_k and a force lambda_k with
// s_k lambda_k ~ mu (about tol / 10): an active contact a nanometre off the surface, an
// inactive one near it pushed away by a force mu / s_k that the rod's compliance turns into
// an error in theta far above the tolerance. The polish re-solves from the interior point's
// solution with its active set as equalities and the other contacts unbounded (Newton's
// method on eq. 8 with that active set, which Ipopt converges in a few iterations), and
// drops any contact whose force comes out negative. Active: lambda_k > s_k, force in N
// against gap in m (at the crossover both are ~sqrt(mu), a micronewton against a micrometre).
// The IpoptFinish::kIpoptPolish finish, and the fallback of the Newton finish.
constexpr int kPolishRounds = 8;

bool PolishActiveSet(const Model& model, const VectorXd& u, const EquilibriumOptions& options,
                     SolverKind kind, const std::atomic<bool>* cancel, IpoptRun* run) {
  const int m = model.num_contacts();
  Data data(model);
  ForwardKinematics(model, run->theta, data);
  std::vector<ContactRow> rows(m, ContactRow::kInactive);
  int active = 0;
  for (int k = 0; k < m; ++k) {
    const double gap = -ContactFunction(model, data, k);
    if (model.contacts[k].link > 0 && run->lambda[k] > std::max(gap, 0.0)) {
      rows[k] = ContactRow::kActive;
      ++active;
    }
  }
  if (active == 0) return false;
  // A primal active set over the polish runs: a contact whose force comes out negative
  // leaves it, a contact left off it that the polished point pushes through the surface
  // joins it (from the polished point), until neither happens.
  VectorXd theta = run->theta, lambda = run->lambda;
  int iterations = 0;
  for (int round = 0; round < kPolishRounds; ++round) {
    for (int k = 0; k < m; ++k) {
      if (rows[k] == ContactRow::kInactive) lambda[k] = 0.0;
    }
    const IpoptRun polished = RunIpopt(model, u, theta, options, kind,
                                       WarmStart{true, lambda}, rows, cancel);
    if (!polished.converged()) return false;
    iterations += polished.iterations;
    bool dropped = false;
    for (int k = 0; k < m; ++k) {
      if (rows[k] == ContactRow::kActive && polished.lambda[k] < 0.0) {
        rows[k] = ContactRow::kInactive;
        dropped = true;
      }
    }
    if (dropped) continue;
    ForwardKinematics(model, polished.theta, data);
    bool added = false;
    for (int k = 0; k < m; ++k) {
      if (rows[k] == ContactRow::kInactive && model.contacts[k].link > 0 &&
          ContactFunction(model, data, k) > kContactTolerance) {
        rows[k] = ContactRow::kActive;  // the interior point held it off; now through
        added = true;
      }
    }
    if (added) {
      theta = polished.theta;
      lambda = polished.lambda;
      continue;
    }
    run->theta = polished.theta;
    run->lambda = polished.lambda;
    for (int k = 0; k < m; ++k) {
      if (rows[k] == ContactRow::kInactive) run->lambda[k] = 0.0;
    }
    run->iterations += iterations;
    return true;
  }
  return false;
}

}  // namespace

EquilibriumResult PolishInteriorPoint(const Model& model, const VectorXd& u, const VectorXd& theta,
                                      const VectorXd& lambda, const EquilibriumOptions& options,
                                      int max_iterations) {
  const int m = model.num_contacts();
  Data data(model);
  ForwardKinematics(model, theta, data);
  VectorXd lambda_start = VectorXd::Zero(m);
  for (int k = 0; k < m && k < lambda.size(); ++k) {
    const double gap = -ContactFunction(model, data, k);
    if (model.contacts[k].link > 0 && lambda[k] > std::max(gap, 0.0)) lambda_start[k] = lambda[k];
  }
  NewtonWorkspace ws(model);
  NewtonOptions newton;
  newton.max_iterations = max_iterations;
  EquilibriumOptions deeper = options;
  deeper.tolerance = options.tolerance * kFinishDepth;
  EquilibriumResult r = SolveWithNewton(model, u, theta, lambda_start, deeper, ws, newton);
  if (r.is_success()) return r;
  return SolveWithNewton(model, u, theta, lambda_start, options, ws, newton);
}

EquilibriumResult SolveWithIpopt(const Model& model, const VectorXd& u, const VectorXd& start,
                                 const EquilibriumOptions& options, const WarmStart& warm,
                                 const std::atomic<bool>* cancel, IpoptFinish finish) {
  const auto t0 = std::chrono::steady_clock::now();
  auto seconds = [&] {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  };
  EquilibriumResult result;
  result.solver = options.solver == SolverKind::kIpoptLbfgs || options.solver == SolverKind::kIpoptReduced
                      ? options.solver
                      : SolverKind::kIpopt;
  // With a surface and the Newton finish, the interior point only has to bring the finish
  // into Newton's basin with the active set named: it stops at kFinishTolerance.
  const bool newton_finish = finish == IpoptFinish::kNewton && model.has_surface();
  EquilibriumOptions interior = options;
  if (newton_finish) interior.tolerance = std::max(options.tolerance, kFinishTolerance);
  IpoptRun run = RunIpopt(model, u, start, interior, result.solver, warm, {}, cancel);
  if (run.status == Ipopt::UNASSIGNED) {
    result.message = "Ipopt did not start (application status " +
                     std::to_string(static_cast<int>(run.app_status)) + ")";
    run.theta = start;
  } else if (!run.converged()) {
    result.message = DescribeIpoptStatus(run.status);
  }
  run.lambda = run.lambda.cwiseMax(0.0);
  if (newton_finish && run.converged() &&
      !(cancel && cancel->load(std::memory_order_relaxed))) {
    EquilibriumOptions newton = options;
    newton.max_seconds = std::max(0.0, options.max_seconds - seconds());
    EquilibriumResult polished =
        PolishInteriorPoint(model, u, run.theta, run.lambda, newton, kPolishIterations);
    if (polished.is_success()) {
      polished.solver = result.solver;
      polished.iterations += run.iterations;
      polished.solve_seconds = seconds();
      return polished;
    }
    // Newton did not finish: the interior point to the full tolerance, as without it.
    const int iterations = run.iterations + polished.iterations;
    run = RunIpopt(model, u, start, options, result.solver, warm, {}, cancel);
    run.iterations += iterations;
    if (!run.converged()) result.message = DescribeIpoptStatus(run.status);
    run.lambda = run.lambda.cwiseMax(0.0);
  }
  Data data(model);
  if (model.has_surface() && run.converged() &&
      !PolishActiveSet(model, u, options, result.solver, cancel, &run)) {
    // Without a polish, at least put every contact the interior point holds onto the
    // surface, where eq. (8) is stated.
    ForwardKinematics(model, run.theta, data);
    std::vector<int> active;
    for (int k = 0; k < model.num_contacts(); ++k) {
      if (run.lambda[k] > 0.0 && ContactFunction(model, data, k) > -1e-6) active.push_back(k);
    }
    VectorXd projected = run.theta;
    if (!active.empty() && ProjectOntoContacts(model, active, projected, data)) run.theta = projected;
  }
  result.iterations = run.iterations;
  FinishEquilibrium(model, u, run.theta, run.lambda.cwiseMax(0.0), run.converged(), options, data,
                    &result);
  result.solve_seconds = seconds();
  return result;
}

}  // namespace cathplan
