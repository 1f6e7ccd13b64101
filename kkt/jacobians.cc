#include "kkt/jacobians.h"

#include <algorithm>

#include "solver/proto_conversions.h"

namespace cathplan {

bool ComputeJacobians(const Model& model, const VectorXd& u, const EquilibriumResult& eq,
                      Data& data, KktSystem& kkt, Jacobians* out, std::string* why) {
  return ComputeJacobians(model, u, eq, data, kkt, /*reuse_factorization=*/false, out, why);
}

bool ComputeJacobians(const Model& model, const VectorXd& u, const EquilibriumResult& eq,
                      Data& data, KktSystem& kkt, bool reuse_factorization, Jacobians* out,
                      std::string* why) {
  const int N = model.num_dofs(), M = model.num_currents();
  // (A caller that reuses the factorisation vouches for data too: a solver that ended at
  // eq.theta leaves its kinematics there.)
  if (!reuse_factorization || data.theta.size() != eq.theta.size() || data.theta != eq.theta) {
    ForwardKinematics(model, eq.theta, data);
  }
  out->J_tip_theta.resize(3, N);
  TipJacobian(model, data, out->J_tip_theta);
  VectorXd& lambda = out->scratch_lambda;
  lambda.setZero(model.num_contacts());
  if (eq.contacts.size() == static_cast<size_t>(model.num_contacts())) {
    for (size_t k = 0; k < eq.contacts.size(); ++k) lambda[k] = eq.contacts[k].force;
  }
  out->active = IndependentContacts(model, data, eq.active_contacts());
  const int a = static_cast<int>(out->active.size());
  out->contact_active = a > 0 && out->active.front() == 0;
  const bool factorized = reuse_factorization && kkt.factorized() &&
                          kkt.active_contacts() == out->active &&
                          kkt.factorized_theta().size() == eq.theta.size() &&
                          kkt.factorized_theta() == eq.theta;
  if (!factorized) ComputeLagrangianLoads(model, u, lambda, data);
  if (!factorized && !kkt.Factorize(model, data, out->active)) {
    *why = std::string("singular KKT matrix at the equilibrium") +
           (a > 0 ? " (in contact)" : " (free space)") + ": the quasistatic Jacobian does not exist";
    return false;
  }
  MatrixXd& rhs = out->scratch_rhs;
  rhs.setZero(N + a, M);
  MatrixXd& df_du = out->scratch_df_du;
  df_du.resize(N, M);
  ActuationMatrix(model, data, df_du);
  rhs.topRows(N) = -df_du;
  MatrixXd& sol = out->scratch_sol;
  kkt.Solve(rhs, &sol);
  out->dtheta_du = sol.topRows(N);
  out->dlambdas_du = sol.bottomRows(a);
  if (out->contact_active) {
    out->dlambda_du = sol.row(N).transpose();
  } else {
    out->dlambda_du.setZero(M);
  }
  out->J_tip_u.noalias() = out->J_tip_theta.lazyProduct(out->dtheta_du);  // 3 x N x M: no GEMM
  if (model.chart) {
    out->J_surface_u.noalias() = model.chart->Tangents() * out->J_tip_u;
  } else {
    out->J_surface_u.resize(0, M);
  }
  if (!out->dtheta_du.allFinite()) {
    *why = "the KKT solve produced non-finite numbers";
    return false;
  }
  return true;
}

void ToProto(const Model& model, const VectorXd& u, const EquilibriumResult& eq, v1::Jacobians* out) {
  out->Clear();
  ToProto(model, eq, out->mutable_equilibrium());
  if (!eq.is_success()) return;
  Data data(model);
  KktSystem kkt(model);
  Jacobians J;
  std::string why;
  if (!ComputeJacobians(model, u, eq, data, kkt, &J, &why)) {
    out->mutable_equilibrium()->set_status(ToProto(Status::kNotConverged));
    out->mutable_equilibrium()->set_message(why);
    return;
  }
  *out->mutable_kinematic() = ToProtoMatrix(J.J_tip_theta);
  *out->mutable_quasistatic() = ToProtoMatrix(J.dtheta_du);
  *out->mutable_tip() = ToProtoMatrix(J.J_tip_u);
  *out->mutable_surface() = ToProtoMatrix(J.J_surface_u);
  for (int i = 0; i < J.dlambda_du.size(); ++i) out->add_contact_force_gradient(J.dlambda_du[i]);
  // One row per listed contact (the equilibrium's in-contact points); a contact held by the
  // others (dependent gradient) has no force of its own to differentiate: zeros.
  const std::vector<int> listed = eq.active_contacts();
  MatrixXd rows = MatrixXd::Zero(static_cast<int>(listed.size()), u.size());
  for (size_t r = 0; r < listed.size(); ++r) {
    const auto it = std::find(J.active.begin(), J.active.end(), listed[r]);
    if (it != J.active.end()) rows.row(r) = J.dlambdas_du.row(it - J.active.begin());
  }
  *out->mutable_contact_force_gradients() = ToProtoMatrix(rows);
}

}  // namespace cathplan
