#include <chrono>
#include <cmath>
#include <algorithm>
#include <mutex>

#include <IpIpoptApplication.hpp>
#include <IpIpoptData.hpp>
#include <IpTNLP.hpp>

#include "solver/backends.h"

namespace cathplan {
namespace {

using Ipopt::Index;
using Ipopt::Number;

// Debian's Ipopt 3.11 / MUMPS keeps unsynchronised statics (dependencies.md).
std::mutex& IpoptMutex() {
  static std::mutex mutex;
  return mutex;
}

// Eq. (3) as an Ipopt TNLP in the joint angles (the "reduced" formulation): variables theta
// (3n), one constraint h_k(theta) <= 0 per contact point (the tip, or the tip and the body),
// whose row holds the 3 link_k entries it depends on, and the exact Hessian of the
// Lagrangian obj_factor U + sum_k lambda_k h_k, dense lower triangle.
class EquilibriumNlp : public Ipopt::TNLP {
 public:
  EquilibriumNlp(const Model& model, const VectorXd& u, const VectorXd& start,
                 const WarmStart& warm, const std::atomic<bool>* cancel)
      : x_(start), model_(model), u_(u), start_(start), warm_(warm), cancel_(cancel),
        data_(model), N_(model.num_dofs()), m_(model.num_contacts()) {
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
    for (Index k = 0; k < m; ++k) {
      g_l[k] = -2e19;
      g_u[k] = 0.0;
    }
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

  bool intermediate_callback(Ipopt::AlgorithmMode, Index, Number, Number, Number, Number, Number,
                             Number, Number, Number, Index, const Ipopt::IpoptData*,
                             Ipopt::IpoptCalculatedQuantities*) override {
    return !(cancel_ && cancel_->load(std::memory_order_relaxed));
  }

  void finalize_solution(Ipopt::SolverReturn status, Index n, const Number* x, const Number*,
                         const Number*, Index m, const Number*, const Number* lambda, Number,
                         const Ipopt::IpoptData* ip_data,
                         Ipopt::IpoptCalculatedQuantities*) override {
    status_ = status;
    x_ = Eigen::Map<const VectorXd>(x, n);
    lambda_ = m > 0 ? VectorXd(Eigen::Map<const VectorXd>(lambda, m)) : VectorXd();
    iterations_ = ip_data ? ip_data->iter_count() : 0;
  }

  Ipopt::SolverReturn status_ = Ipopt::UNASSIGNED;
  VectorXd x_;
  VectorXd lambda_;
  int iterations_ = 0;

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
  const std::atomic<bool>* cancel_;
  Data data_;
  Index N_, m_;
  std::vector<Index> cols_;  // the leading entries of theta that contact k depends on
  Index nnz_jac_ = 0;
  bool have_x_ = false;
  MatrixXd H_;
  VectorXd grad_h_;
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

}  // namespace

EquilibriumResult SolveWithIpopt(const Model& model, const VectorXd& u, const VectorXd& start,
                                 const EquilibriumOptions& options, const WarmStart& warm,
                                 const std::atomic<bool>* cancel) {
  const auto t0 = std::chrono::steady_clock::now();
  EquilibriumResult result;
  result.solver = options.solver == SolverKind::kIpoptLbfgs ? SolverKind::kIpoptLbfgs
                                                             : SolverKind::kIpopt;
  Ipopt::SmartPtr<EquilibriumNlp> nlp = new EquilibriumNlp(model, u, start, warm, cancel);
  Ipopt::ApplicationReturnStatus app_status;
  {
    std::lock_guard<std::mutex> lock(IpoptMutex());
    Ipopt::SmartPtr<Ipopt::IpoptApplication> app = IpoptApplicationFactory();
    Ipopt::OptionsList& o = *app->Options();
    o.SetIntegerValue("print_level", 0);
    o.SetStringValue("sb", "yes");
    o.SetNumericValue("tol", options.tolerance);
    o.SetIntegerValue("max_iter", options.max_iterations);
    o.SetNumericValue("max_cpu_time", options.max_seconds);
    o.SetNumericValue("bound_relax_factor", 0.0);
    o.SetIntegerValue("mumps_mem_percent", 5);
    if (result.solver == SolverKind::kIpoptLbfgs) {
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
    app_status = app->Initialize();
    if (app_status == Ipopt::Solve_Succeeded) app_status = app->OptimizeTNLP(nlp);
  }
  const bool converged = nlp->status_ == Ipopt::SUCCESS ||
                         nlp->status_ == Ipopt::STOP_AT_ACCEPTABLE_POINT;
  if (nlp->status_ == Ipopt::UNASSIGNED) {
    result.message = "Ipopt did not start (application status " +
                     std::to_string(static_cast<int>(app_status)) + ")";
    nlp->x_ = start;
  } else if (!converged) {
    result.message = DescribeIpoptStatus(nlp->status_);
  }
  result.iterations = nlp->iterations_;
  Data data(model);
  // The interior point leaves an active contact a distance ~ mu / lambda off the surface:
  // put every such contact on the surface, where eq. (8) is stated.
  VectorXd lambda = nlp->lambda_.size() == model.num_contacts()
                        ? VectorXd(nlp->lambda_.cwiseMax(0.0))
                        : VectorXd::Zero(model.num_contacts());
  if (model.has_surface() && converged) {
    ForwardKinematics(model, nlp->x_, data);
    std::vector<int> active;
    for (int k = 0; k < model.num_contacts(); ++k) {
      if (lambda[k] > 0.0 && ContactFunction(model, data, k) > -1e-6) active.push_back(k);
    }
    VectorXd projected = nlp->x_;
    if (!active.empty() && ProjectOntoContacts(model, active, projected, data)) nlp->x_ = projected;
  }
  FinishEquilibrium(model, u, nlp->x_, lambda, converged, options, data, &result);
  result.solve_seconds =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return result;
}

}  // namespace cathplan
