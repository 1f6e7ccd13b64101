#include "kkt/jacobians.h"

#include "solver/proto_conversions.h"

namespace cathplan {

bool ComputeJacobians(const Model& model, const VectorXd& u, const EquilibriumResult& eq,
                      Data& data, KktSystem& kkt, Jacobians* out, std::string* why,
                      bool factorized) {
  const int N = model.num_dofs(), M = model.num_currents();
  const bool active = model.plane && eq.in_contact;
  out->contact_active = active;
  factorized = factorized && kkt.factorized() && kkt.active() == active;
  if (!factorized) ForwardKinematics(model, eq.theta, data);
  out->J_tip_theta.resize(3, N);
  TipJacobian(model, data, out->J_tip_theta);
  const double lambda = active ? eq.contact_force : 0.0;
  if (!factorized) {
    ComputeLoads(model, u, active ? Vec3(lambda * model.plane->normal) : Vec3::Zero(), data);
  }
  if (!factorized && !kkt.Factorize(model, data, active)) {
    *why = std::string("singular KKT matrix at the equilibrium") +
           (active ? " (in contact)" : " (free space)") + ": the quasistatic Jacobian does not exist";
    return false;
  }
  MatrixXd rhs = MatrixXd::Zero(N + (active ? 1 : 0), M);
  MatrixXd df_du(N, M);
  ActuationMatrix(model, data, df_du);
  rhs.topRows(N) = -df_du;
  MatrixXd sol;
  kkt.Solve(rhs, &sol);
  out->dtheta_du = sol.topRows(N);
  out->dlambda_du = active ? VectorXd(sol.row(N).transpose()) : VectorXd::Zero(M);
  out->J_tip_u = out->J_tip_theta * out->dtheta_du;
  if (model.plane) {
    Eigen::Matrix<double, 2, 3> E;
    E.row(0) = model.plane->e1.transpose();
    E.row(1) = model.plane->e2.transpose();
    out->J_surface_u = E * out->J_tip_u;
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
}

}  // namespace cathplan
