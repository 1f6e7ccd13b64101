#include "solver/proto_conversions.h"

namespace cathplan {

v1::Status ToProto(Status status) {
  switch (status) {
    case Status::kOk: return v1::STATUS_OK;
    case Status::kNotConverged: return v1::STATUS_NOT_CONVERGED;
    case Status::kUnstable: return v1::STATUS_UNSTABLE;
    case Status::kUnreachable: return v1::STATUS_UNREACHABLE;
    case Status::kInvalidModel: return v1::STATUS_INVALID_MODEL;
    case Status::kInvalidRequest: return v1::STATUS_INVALID_REQUEST;
  }
  return v1::STATUS_UNSPECIFIED;
}

v1::Solver ToProto(SolverKind solver) {
  switch (solver) {
    case SolverKind::kDefault: return v1::SOLVER_UNSPECIFIED;
    case SolverKind::kIpopt: return v1::SOLVER_IPOPT;
    case SolverKind::kIpoptReduced: return v1::SOLVER_IPOPT_REDUCED;
    case SolverKind::kIpoptLbfgs: return v1::SOLVER_IPOPT_LBFGS;
    case SolverKind::kNlopt: return v1::SOLVER_NLOPT;
    case SolverKind::kNewton: return v1::SOLVER_NEWTON;
  }
  return v1::SOLVER_UNSPECIFIED;
}

SolverKind FromProto(v1::Solver solver) {
  switch (solver) {
    case v1::SOLVER_IPOPT: return SolverKind::kIpopt;
    case v1::SOLVER_IPOPT_REDUCED: return SolverKind::kIpoptReduced;
    case v1::SOLVER_IPOPT_LBFGS: return SolverKind::kIpoptLbfgs;
    case v1::SOLVER_NLOPT: return SolverKind::kNlopt;
    case v1::SOLVER_NEWTON: return SolverKind::kNewton;
    default: return SolverKind::kDefault;
  }
}

Status FromProto(v1::Status status) {
  switch (status) {
    case v1::STATUS_OK: return Status::kOk;
    case v1::STATUS_UNSTABLE: return Status::kUnstable;
    case v1::STATUS_UNREACHABLE: return Status::kUnreachable;
    case v1::STATUS_INVALID_MODEL: return Status::kInvalidModel;
    case v1::STATUS_INVALID_REQUEST: return Status::kInvalidRequest;
    default: return Status::kNotConverged;
  }
}

void ToProto(const Model& model, const EquilibriumResult& r, v1::Equilibrium* out) {
  out->Clear();
  out->set_status(ToProto(r.status));
  out->set_message(r.message);
  for (int i = 0; i < r.theta.size(); ++i) out->add_theta(r.theta[i]);
  for (int i = 0; i < 3; ++i) out->add_tip(r.tip[i]);
  if (model.chart) {
    out->add_surface_coords(r.surface_coords[0]);
    out->add_surface_coords(r.surface_coords[1]);
  }
  out->set_in_contact(r.in_contact);
  out->set_contact_force(r.contact_force);
  out->set_energy(r.energy);
  out->set_stable(r.stable);
  out->set_kkt_residual(r.kkt_residual);
  out->set_iterations(static_cast<uint32_t>(r.iterations));
  out->set_solve_seconds(r.solve_seconds);
  out->set_solver(ToProto(r.solver));
  out->set_frictional(r.frictional);
  for (int k = 0; k < static_cast<int>(r.contacts.size()); ++k) {
    if (r.contacts[k].in_contact) ToProto(model, k, r.contacts[k], out->add_contacts());
  }
}

void ToProto(const Model& model, int k, const ContactState& c, v1::Contact* out) {
  out->set_point(model.contacts[k].name);
  out->set_in_contact(c.in_contact);
  out->set_force(c.force);
  for (int i = 0; i < 3; ++i) out->add_tangential(c.tangential[i]);
  if (model.chart) {
    const Eigen::Vector2d y = model.chart->Coordinates(c.position);
    out->mutable_surface_coords()->set_y1(y[0]);
    out->mutable_surface_coords()->set_y2(y[1]);
  }
  out->set_sticking(c.sticking);
  const double ft = c.tangential.norm();
  out->set_ratio(c.force > 0.0 ? ft / c.force : 0.0);
  out->set_slip_margin(model.friction.mu_s * c.force - ft);
  for (int i = 0; i < 3; ++i) out->add_position(c.position[i]);
  out->set_gap(c.gap);
  out->set_degenerate(c.degenerate);
}

v1::Matrix ToProtoMatrix(const MatrixXd& m) {
  v1::Matrix out;
  out.set_rows(static_cast<uint32_t>(m.rows()));
  out.set_cols(static_cast<uint32_t>(m.cols()));
  for (int r = 0; r < m.rows(); ++r)
    for (int c = 0; c < m.cols(); ++c) out.add_data(m(r, c));
  return out;
}

VectorXd ToVector(const google::protobuf::RepeatedField<double>& values) {
  VectorXd v(values.size());
  for (int i = 0; i < values.size(); ++i) v[i] = values[i];
  return v;
}

}  // namespace cathplan
