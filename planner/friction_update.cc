#include "planner/friction_update.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

#include <Eigen/Eigenvalues>
#include <Eigen/LU>

#include "kkt/kkt_system.h"

namespace cathplan {

bool FrictionUpdate::Applies(const Model& model, const EquilibriumResult& eq) {
  return model.friction.enabled() && model.has_surface() && model.chart && !eq.contacts.empty() &&
         eq.contacts[0].in_contact && model.contacts[0].link > 0;
}

bool FrictionUpdate::Prepare(const Model& model, const VectorXd& u, const EquilibriumResult& eq,
                             Jacobians* J, std::string* why) {
  const int m = model.num_contacts();
  // The next step from eq at du = 0 holds every touching contact where it is: eq itself,
  // every such contact stuck, from eq's own state.
  EquilibriumResult stuck = eq;
  stuck.frictional = true;
  for (int k = 0; k < m; ++k) stuck.contacts[k].sticking = stuck.contacts[k].in_contact;
  const SequenceState previous = SequenceSolver::StateFromResult(eq);
  FrictionJacobians Js;
  if (!ComputeFrictionJacobians(model, u, stuck, previous, &Js, why)) return false;
  const auto it = std::find(Js.frictional.begin(), Js.frictional.end(), 0);
  if (it == Js.frictional.end()) {
    *why = "the tip's contact has no friction state to plan with";
    return false;
  }
  const int c0 = static_cast<int>(it - Js.frictional.begin());
  const Vec3 x_prev = eq.contacts[0].position;
  T_ = SurfaceTangentBasis(model, x_prev);
  S_ = T_.transpose() * Js.dtangential_du.middleRows(3 * c0, 3);

  // The dead-load Jacobians: every friction force of eq as a constant point load (the
  // Hessian with their second derivative, as the stuck system has it).
  Model work = model;
  for (int k = 0; k < m; ++k) {
    const ContactState& c = eq.contacts[k];
    if (!c.in_contact || model.contacts[k].link <= 0 || c.tangential.squaredNorm() == 0.0) continue;
    PointForce pf;
    pf.link = model.contacts[k].link;
    pf.distance = model.contacts[k].distance;
    pf.force = c.tangential;
    work.forces.push_back(pf);
  }
  Data data(work);
  KktSystem kkt(work);
  if (!ComputeJacobians(work, u, eq, data, kkt, J, why)) return false;
  // J_surface_u stays the chart's (the tip's free motion); the planner takes its rows from
  // here.
  Q_ = T_.transpose() * J->J_tip_u;

  // S = -K Q_u: K by least squares over the currents (exact where both systems agree).
  const Eigen::Matrix2d QQt = Q_ * Q_.transpose();
  Eigen::FullPivLU<Eigen::Matrix2d> lu(QQt);
  // Eigen's default threshold (epsilon times the size), set explicitly: GCC 12 otherwise
  // warns that the fixed-size LU's unset prescribed threshold may be read.
  lu.setThreshold(2.0 * Eigen::NumTraits<double>::epsilon());
  if (!lu.isInvertible()) {
    *why = "the currents cannot move the tip along the surface here (the tangential Jacobian is rank-deficient)";
    return false;
  }
  const Eigen::Matrix2d K = -(S_ * Q_.transpose()) * lu.inverse();
  fit_residual_ = (S_ + K * Q_).norm() / std::max(1e-300, S_.norm());
  K_ = 0.5 * (K + K.transpose());
  const Eigen::SelfAdjointEigenSolver<Eigen::Matrix2d> eig(K_);
  if (!(eig.eigenvalues()[0] > 0.0) || !K_.allFinite()) {
    *why = "the tip's tangential stiffness against its stuck point is not positive: the stuck "
           "equilibrium does not load the contact";
    return false;
  }
  // The normal force: g_s (stuck) = g_d (dead load) + n_F^T S, n_F = dlambda/dF by least
  // squares as K.
  g_s_ = Js.dlambda_du;
  g_d_ = J->dlambda_du;
  const Eigen::Matrix2d SSt = S_ * S_.transpose();
  const Eigen::FullPivLU<Eigen::Matrix2d> slu(SSt);
  n_F_ = slu.isInvertible() ? Eigen::Vector2d(slu.solve(S_ * (g_s_ - g_d_))) : Eigen::Vector2d::Zero();
  B_ = model.chart->Tangents() * T_;
  F0_ = T_.transpose() * eq.contacts[0].tangential;
  fn_ = eq.contacts[0].force;
  mu_s_ = model.friction.mu_s;
  mu_k_ = model.friction.mu_k;
  return true;
}

void FrictionUpdate::Direction(const Eigen::Vector2d& dy, Eigen::Vector2d* t, double* length) const {
  const Eigen::Vector2d d = B_.fullPivLu().solve(dy);
  *length = d.norm();
  *t = *length > 0.0 ? Eigen::Vector2d(d / *length) : Eigen::Vector2d::UnitX();
}

double FrictionUpdate::SlipLength(const Eigen::Vector2d& t) const {
  // |a + s b| = c - s e: a = mu_k f_slide t, b = K t, c = (1 + margin) mu_s f_slide, e = (1 +
  // margin) mu_s n_F^T K t (the pinned normal force f_slide - s n_F^T K t), f_slide lagged at
  // f_n: the least s > 0 with c - s e > 0.
  const double f_slide = SlideForce(t, 0.0);
  const Eigen::Vector2d a = mu_k_ * f_slide * t, b = K_ * t;
  const double c = (1.0 + kConeMargin) * mu_s_ * f_slide, e = (1.0 + kConeMargin) * mu_s_ * n_F_.dot(b);
  const double qa = b.squaredNorm() - e * e, qb = 2.0 * (a.dot(b) + c * e), qc = a.squaredNorm() - c * c;
  double root = std::numeric_limits<double>::infinity();
  const double disc = qb * qb - 4.0 * qa * qc;
  if (disc >= 0.0) {
    for (double sgn : {-1.0, 1.0}) {
      const double r = std::abs(qa) > 1e-300 ? (-qb + sgn * std::sqrt(disc)) / (2.0 * qa) : -qc / qb;
      if (r >= 0.0 && c - r * e > 0.0) root = std::min(root, r);
    }
  }
  return root;
}

double FrictionUpdate::SlideForce(const Eigen::Vector2d& t, double dfn) const {
  // f_slide = f_n + g_d du + n_F^T (F_slide - F0), F_slide = -mu_k f_slide t.
  return (fn_ + dfn - n_F_.dot(F0_)) / (1.0 + mu_k_ * n_F_.dot(t));
}

double FrictionUpdate::Breakaway(const Eigen::Vector2d& dy) const {
  Eigen::Vector2d t;
  double length;
  Direction(dy, &t, &length);
  return (B_ * (SlipLength(t) * t)).norm();
}

FrictionRows FrictionUpdate::Rows(const Eigen::Vector2d& dy, int attempt) const {
  // The loading attempts' shares of the cone.
  static constexpr std::array<double, 4> kLoad = {0.9, 0.7, 0.5, 0.3};
  FrictionRows rows;
  Eigen::Vector2d t;
  double length;
  Direction(dy, &t, &length);
  const double s_min = SlipLength(t);
  const double along = length;
  rows.breakaway = s_min;
  if (!std::isfinite(s_min)) {
    rows.wedged = true;
    return rows;
  }
  const double s = std::max(along, s_min);
  const double den = 1.0 + mu_k_ * n_F_.dot(t);
  if (attempt < kLoadAfter) {
    // S du = F_slide - s K t - F0, F_slide = -mu_k f_slide t, f_slide linear in g_d du.
    rows.slip = true;
    rows.task = S_ + (mu_k_ / den) * t * g_d_.transpose();
    rows.rhs = -mu_k_ * SlideForce(t, 0.0) * t - s * (K_ * t) - F0_;
    rows.motion = B_ * (s * t);
    return rows;
  }
  // S du = share mu_s (f_n + g_s du) w, w the direction of the pinned reaction that slides.
  const double share = kLoad[std::min<int>(attempt - kLoadAfter, kLoad.size() - 1)];
  const Eigen::Vector2d w = (-mu_k_ * SlideForce(t, 0.0) * t - s * (K_ * t)).normalized();
  rows.task = S_ - share * mu_s_ * w * g_s_.transpose();
  rows.rhs = share * mu_s_ * fn_ * w - F0_;
  rows.motion = B_ * (s_min * t);  // what a slip would be, should the cone come early
  return rows;
}

bool FrictionUpdate::Follows(const EquilibriumResult& eq, const EquilibriumResult& next,
                             const FrictionRows& rows) const {
  if (!next.in_contact || next.contacts.empty()) return false;
  if (next.contacts[0].sticking) return true;  // loaded: the tip stays, the force moved
  const Eigen::Vector2d moved = next.surface_coords - eq.surface_coords;
  return (moved - rows.motion).norm() <= 0.5 * rows.motion.norm() + 1e-9;
}

double FrictionUpdate::WedgeIndex(const Eigen::Vector2d& dy) const {
  Eigen::Vector2d t;
  double length;
  Direction(dy, &t, &length);
  const Eigen::Vector2d b = K_ * t;
  return -(1.0 + kConeMargin) * mu_s_ * n_F_.dot(b) / std::max(1e-300, b.norm());
}

bool FrictionUpdate::ReshapeWanted(const FrictionRows& rows, const Eigen::Vector2d& dy, double sigma) const {
  return rows.wedged || rows.breakaway > kReshapeLength * sigma || WedgeIndex(dy) > kWedgeMax;
}

bool FrictionUpdate::WedgeGradient(const Model& model, SequenceSolver* sequence, const VectorXd& u,
                                   const EquilibriumResult& eq, const Eigen::Vector2d& dy, VectorXd* grad,
                                   std::string* why) const {
  const double w0 = WedgeIndex(dy);
  const SequenceState state = SequenceSolver::StateFromResult(eq);
  const double h = 1e-4 * std::max(1.0, u.cwiseAbs().maxCoeff());
  grad->resize(u.size());
  for (int k = 0; k < u.size(); ++k) {
    VectorXd uk = u;
    uk[k] += h;
    sequence->set_state(state);
    const EquilibriumResult r = sequence->Step(uk);
    if (!r.is_success() || r.contacts.empty() || !r.contacts[0].sticking) {
      *why = "a small change of current " + std::to_string(k) +
             " does not keep the tip stuck, so the shape cannot be changed with the tip held";
      return false;
    }
    FrictionUpdate perturbed;
    Jacobians Jk;
    if (!perturbed.Prepare(model, uk, r, &Jk, why)) return false;
    (*grad)[k] = (perturbed.WedgeIndex(dy) - w0) / h;
  }
  return true;
}

FrictionRows FrictionUpdate::ReshapeRows(const Eigen::Vector2d& dy, const VectorXd& grad, double sigma,
                                         int attempt) const {
  FrictionRows rows;
  rows.reshape = true;
  Eigen::Vector2d t;
  double length;
  Direction(dy, &t, &length);
  const double scale = std::pow(0.5, attempt);
  const double w0 = WedgeIndex(dy), s_min = SlipLength(t);
  const double w1 = w0 > kWedgeTarget ? std::max(kWedgeTarget, w0 - kReshapeRate * scale) : w0;
  // The break-away after the change of w (s_min ~ f_n / (1 - w)): where it is still longer
  // than kReshapeLength sigma, the normal force is lowered to shorten it (to half at most).
  const double s1 = std::isfinite(s_min) && w0 < 1.0 ? s_min * (1.0 - w0) / (1.0 - w1) : 0.0;
  const double goal = kReshapeLength * sigma;
  const double q = s1 > goal ? 1.0 - scale * (1.0 - std::max(kReshapeForce, 0.9 * goal / s1)) : 1.0;
  const double cone = kReshapeShare * mu_s_ * q * fn_;
  // The pinned reaction turned to the direction the slip along t needs it in (loaded to a
  // share of the cone, so that the slip that follows asks less of the first order).
  const double s = std::isfinite(s_min) ? std::max(length, s_min) : length;
  const Eigen::Vector2d F_safe = cone * (-mu_k_ * SlideForce(t, 0.0) * t - s * (K_ * t)).normalized();
  rows.task.resize(3, S_.cols());
  rows.task.topRows(2) = S_;
  rows.task.row(2) = grad.transpose();
  rows.reshape_rhs.resize(3);
  rows.reshape_rhs.head(2) = F_safe - F0_;
  rows.reshape_rhs[2] = w1 - w0;
  // g_s du = g_d du + n_F^T S du: the stuck normal force's rows on the dead-load row.
  const double shift = n_F_.dot(F_safe - F0_);
  rows.dlambda_min = rows.dlambda_max = (q - 1.0) * fn_ - shift;
  return rows;
}

}  // namespace cathplan
