#include "kkt/friction_jacobian.h"

#include <algorithm>
#include <cmath>

#include <Eigen/LU>

namespace cathplan {

bool ComputeFrictionJacobians(const Model& model, const VectorXd& u, const EquilibriumResult& eq,
                              const SequenceState& previous, FrictionJacobians* out,
                              std::string* why) {
  const int N = model.num_dofs(), M = model.num_currents(), m = model.num_contacts();
  out->frictional.clear();
  out->sticking.clear();
  if (eq.theta.size() != N || static_cast<int>(eq.contacts.size()) != m) {
    *why = "the equilibrium does not fit the model";
    return false;
  }
  if (eq.frictional && model.friction.enabled() && model.has_surface() &&
      static_cast<int>(previous.contacts.size()) == m) {
    for (int k = 0; k < m; ++k) {
      if (previous.contacts[k].in_contact && eq.contacts[k].in_contact && model.contacts[k].link > 0) {
        out->frictional.push_back(k);
        out->sticking.push_back(eq.contacts[k].sticking);
      }
    }
  }
  const int f = static_cast<int>(out->frictional.size());
  // The friction forces as dead point loads at the contact points: the model whose
  // Lagrangian Hessian is H_W.
  Model work = model;
  for (int c = 0; c < f; ++c) {
    PointForce pf;
    pf.link = model.contacts[out->frictional[c]].link;
    pf.distance = model.contacts[out->frictional[c]].distance;
    pf.force = eq.contacts[out->frictional[c]].tangential;
    work.forces.push_back(pf);
  }
  Data data(work);
  if (f == 0) {
    KktSystem kkt(model);
    Data plain(model);
    out->dtangential_du.resize(0, M);
    out->dpoint_du.resize(0, M);
    return ComputeJacobians(model, u, eq, plain, kkt, out, why);
  }
  ForwardKinematics(work, eq.theta, data);
  out->J_tip_theta.resize(3, N);
  TipJacobian(work, data, out->J_tip_theta);
  out->active = IndependentContacts(work, data, eq.active_contacts());
  const int a = static_cast<int>(out->active.size());
  out->contact_active = a > 0 && out->active.front() == 0;
  ComputeLagrangianLoads(work, u, eq.lambda(), data);

  const int S = N + a + 2 * f;
  MatrixXd K = MatrixXd::Zero(S, S), rhs = MatrixXd::Zero(S, M);
  MatrixXd H(N, N), A, df_du(N, M);
  Hessian(work, data, H);
  ContactGradients(work, data, out->active, &A);
  ActuationMatrix(work, data, df_du);
  K.topLeftCorner(N, N) = H;
  K.block(0, N, N, a) = A;
  K.block(N, 0, a, N) = A.transpose();
  rhs.topRows(N) = -df_du;

  const double L = model.length(), eps = 1e-12 * L, mu_k = model.friction.mu_k;
  std::vector<MatrixXd> Jq(f, MatrixXd(3, N));
  std::vector<Tangent> T0(f), T(f);
  std::vector<Mat3> G(f, Mat3::Zero());
  for (int c = 0; c < f; ++c) {
    const int k = out->frictional[c];
    const Vec3& x_prev = previous.contacts[k].point;
    const Vec3& q = eq.contacts[k].position;
    ContactPointJacobian(work, data, k, Jq[c]);
    T0[c] = SurfaceTangentBasis(model, x_prev);
    T[c] = TransportTangents(model, T0[c], q);
    const Eigen::Vector2d z = T[c].transpose() * eq.contacts[k].tangential;
    const int col = N + a + 2 * c;
    K.block(0, col, N, 2) = -Jq[c].transpose() * T[c];
    if (out->sticking[c]) {
      K.block(col, 0, 2, N) = T0[c].transpose() * Jq[c];
      continue;
    }
    // G = d(T(q) z)/dq by central differences of the transport (module comment).
    const double h = 1e-6 * L;
    for (int e = 0; e < 3; ++e) {
      const Vec3 dq = h * Vec3::Unit(e);
      G[c].col(e) = (TransportTangents(model, T0[c], q + dq) - TransportTangents(model, T0[c], q - dq)) * z /
                    (2.0 * h);
    }
    K.topLeftCorner(N, N) -= Jq[c].transpose() * G[c] * Jq[c];
    const Eigen::Vector2d d = T0[c].transpose() * (q - x_prev);
    const double s2 = d.squaredNorm() + eps * eps, sn = std::sqrt(s2);
    const Eigen::Matrix2d D = (Eigen::Matrix2d::Identity() * s2 - d * d.transpose()) / (s2 * sn);
    const double fn = eq.contacts[k].force;
    K.block(col, 0, 2, N) = mu_k * fn * D * T0[c].transpose() * Jq[c];
    const auto it = std::find(out->active.begin(), out->active.end(), k);
    if (it == out->active.end()) {
      *why = "a sliding contact (" + model.contacts[k].name +
             ") whose constraint is dependent on the others: its normal force has no derivative";
      return false;
    }
    K.block(col, N + (it - out->active.begin()), 2, 1) = mu_k * d / sn;
    K.block(col, col, 2, 2).setIdentity();
  }
  const Eigen::PartialPivLU<MatrixXd> lu(K);
  const MatrixXd sol = lu.solve(rhs);
  if (!sol.allFinite() || (K * sol - rhs).norm() > 1e-8 * (rhs.norm() + K.norm() * sol.norm())) {
    *why = "singular friction KKT matrix at the equilibrium: the step's Jacobian does not exist";
    return false;
  }
  out->dtheta_du = sol.topRows(N);
  out->dlambdas_du = sol.middleRows(N, a);
  out->dlambda_du = out->contact_active ? VectorXd(sol.row(N).transpose()) : VectorXd::Zero(M);
  out->J_tip_u = out->J_tip_theta * out->dtheta_du;
  out->J_surface_u = model.chart ? MatrixXd(model.chart->Tangents() * out->J_tip_u) : MatrixXd(0, M);
  out->dtangential_du.resize(3 * f, M);
  out->dpoint_du.resize(3 * f, M);
  for (int c = 0; c < f; ++c) {
    const MatrixXd dq = Jq[c] * out->dtheta_du;
    out->dpoint_du.middleRows(3 * c, 3) = dq;
    out->dtangential_du.middleRows(3 * c, 3) = T[c] * sol.middleRows(N + a + 2 * c, 2) + G[c] * dq;
  }
  return true;
}

}  // namespace cathplan
