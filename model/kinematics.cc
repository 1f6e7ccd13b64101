#include "model/kinematics.h"

#include <cassert>

namespace cathplan {

using so3::Hat;

double Model::length() const {
  double total = 0.0;
  for (double l : link_length) total += l;
  return total;
}

Data::Data(const Model& model) {
  const int n = model.num_joints();
  // theta stays empty until ForwardKinematics: code may test it to skip a recomputation.
  R.assign(n + 1, Mat3::Identity());
  p.assign(n + 1, Vec3::Zero());
  S.assign(n + 1, Mat3::Identity());
  coeff.assign(n + 1, so3::ComputeCoefficients(0.0));
  force.assign(n + 1, Vec3::Zero());
  tau.assign(n + 1, Vec3::Zero());
  T.assign(n + 1, Mat3::Zero());
  link_magnetic.assign(n + 1, Vec3::Zero());
  contact_point.assign(model.num_contacts(), Vec3::Zero());
  contact.assign(model.num_contacts(), SurfaceValue());
  contact_lambda = VectorXd::Zero(model.num_contacts());
}

void ForwardKinematics(const Model& model, const VectorXd& theta, Data& data) {
  const int n = model.num_joints();
  assert(theta.size() == 3 * n);
  data.theta = theta;
  data.R[0] = model.R_base;
  data.p[0] = model.p_base;
  for (int i = 1; i <= n; ++i) {
    const Vec3 phi = theta.segment<3>(3 * (i - 1));
    const so3::Coefficients c = so3::ComputeCoefficients(phi.squaredNorm());
    data.coeff[i] = c;
    data.p[i] = data.p[i - 1] + data.R[i - 1].col(2) * model.link_length[i - 1];
    data.R[i] = data.R[i - 1] * so3::Exp(phi, c);
    data.S[i] = data.R[i - 1] * so3::RightJacobian(phi, c).transpose();
  }
  data.tip = data.p[n] + data.R[n].col(2) * model.link_length[n];
  if (model.surface) {
    for (int k = 0; k < model.num_contacts(); ++k) {
      const ContactPoint& c = model.contacts[k];
      data.contact_point[k] = data.p[c.link] + data.R[c.link].col(2) * c.distance;
      data.contact[k] = model.surface->Evaluate(data.contact_point[k]);
    }
  }
}

namespace {

// Calls visit(link, distance s, force F) for every force (gravity at each link's centre,
// the point forces, the flow's drag at each link's centre) and visit_moment(link, mu) for every body-frame magnetic moment
// mu = C_k S_k u_k: the loads in their links' frames, independent of theta.
template <typename ForceVisitor, typename MomentVisitor>
void ForEachBodyLoad(const Model& model, const VectorXd& u, ForceVisitor&& visit,
                     MomentVisitor&& visit_moment) {
  const int n = model.num_joints();
  for (int j = 0; j <= n; ++j) {
    if (model.link_mass[j] != 0.0) {
      visit(j, 0.5 * model.link_length[j], Vec3(model.link_mass[j] * model.gravity));
    }
  }
  for (const PointForce& f : model.forces) visit(f.link, f.distance, f.force);
  if (model.flow.active()) {  // the flow's drag: a dead load at every link's midpoint
    const Vec3 drag = model.flow.DragPerLength();
    for (int j = 0; j <= n; ++j) {
      if (model.link_length[j] > 0.0) visit(j, 0.5 * model.link_length[j], Vec3(drag * model.link_length[j]));
    }
  }
  for (size_t k = 0; k < model.actuators.size(); ++k) {
    const Actuator& a = model.actuators[k];
    visit_moment(a.link, Vec3(a.moment_map * u.segment<3>(3 * k)));
  }
}

// Calls visit(link, point q, force F) for every point force and visit_moment(link, m)
// for every spatial magnetic moment m = R_j C_k S_k u_k.
template <typename ForceVisitor, typename MomentVisitor>
void ForEachLoad(const Model& model, const VectorXd& u, const Data& data,
                 ForceVisitor&& visit, MomentVisitor&& visit_moment) {
  ForEachBodyLoad(
      model, u,
      [&](int j, double s, const Vec3& F) { visit(j, Vec3(data.p[j] + data.R[j].col(2) * s), F); },
      [&](int j, const Vec3& mu) { visit_moment(j, Vec3(data.R[j] * mu)); });
}

}  // namespace

void AffineLoadCoefficients(const Model& model, const VectorXd& u, std::vector<Vec3>* force,
                            std::vector<Mat3>* pose) {
  assert(u.size() == model.num_currents());
  const int n = model.num_joints();
  force->assign(n + 1, Vec3::Zero());
  pose->assign(n + 1, Mat3::Zero());
  ForEachBodyLoad(
      model, u,
      [&](int j, double s, const Vec3& F) {
        (*force)[j] += F;
        (*pose)[j].col(2) += s * F;  // F^T R_j [0, 0, s] = <F [0, 0, s]^T, R_j>
      },
      [&](int j, const Vec3& mu) { (*pose)[j] += model.field * mu.transpose(); });
}

namespace {

void ComputeLoadsImpl(const Model& model, const VectorXd& u, const Vec3& f_tip,
                      const VectorXd* lambda, Data& data) {
  const int n = model.num_joints();
  assert(u.size() == model.num_currents());
  // Per link j: total force, moment about the origin, sum hat(F) hat(q), magnetic moment.
  // Accumulated from the tip inwards, they give every joint's loads in O(n + loads).
  // Slots of data.force / tau / T hold the per-link sums until the backward pass.
  for (int j = 0; j <= n; ++j) {
    data.force[j].setZero();
    data.tau[j].setZero();
    data.T[j].setZero();
  }
  std::vector<Vec3>& link_moment = data.tau;
  std::vector<Mat3>& link_A = data.T;
  std::vector<Vec3>& link_mag = data.link_magnetic;
  for (Vec3& m : link_mag) m.setZero();
  Vec3 mag_cum = Vec3::Zero();
  auto add_force = [&](int j, const Vec3& q, const Vec3& F) {
    data.force[j] += F;
    link_moment[j] += q.cross(F);
    link_A[j] += Hat(F) * Hat(q);
  };
  ForEachLoad(model, u, data, add_force, [&](int j, const Vec3& m) {
    link_mag[j] += m;
    link_moment[j] += m.cross(model.field);
  });
  if (f_tip.squaredNorm() > 0.0) add_force(n, data.tip, f_tip);
  data.tip_force = f_tip;
  data.contact_lambda.setZero(model.num_contacts());
  if (lambda && lambda->size() > 0) {
    assert(lambda->size() == model.num_contacts());
    data.contact_lambda = *lambda;
    for (int k = 0; k < model.num_contacts(); ++k) {
      const double l = (*lambda)[k];
      if (l != 0.0) {
        add_force(model.contacts[k].link, data.contact_point[k], Vec3(-l * data.contact[k].grad));
      }
    }
  }

  const Mat3 hat_B = Hat(model.field);
  Vec3 F_cum = Vec3::Zero(), M_cum = Vec3::Zero();
  Mat3 A_cum = Mat3::Zero();
  for (int i = n; i >= 1; --i) {
    F_cum += data.force[i];
    M_cum += link_moment[i];
    A_cum += link_A[i];
    mag_cum += link_mag[i];
    data.force[i] = F_cum;
    data.tau[i] = M_cum - data.p[i].cross(F_cum);
    data.T[i] = A_cum - Hat(F_cum) * Hat(data.p[i]) + hat_B * Hat(mag_cum);
  }
  data.force[0].setZero();
  data.tau[0].setZero();
  data.T[0].setZero();
}

}  // namespace

void ComputeLoads(const Model& model, const VectorXd& u, const Vec3& f_tip, Data& data) {
  ComputeLoadsImpl(model, u, f_tip, nullptr, data);
}

void ComputeLagrangianLoads(const Model& model, const VectorXd& u, const VectorXd& lambda,
                            Data& data) {
  ComputeLoadsImpl(model, u, Vec3::Zero(), &lambda, data);
}

double Energy(const Model& model, const VectorXd& u, const Data& data) {
  const int n = model.num_joints();
  double U = 0.0;
  for (int i = 1; i <= n; ++i) {
    const Vec3 d = data.theta.segment<3>(3 * (i - 1)) - model.rest[i - 1];
    U += 0.5 * d.dot(model.stiffness[i - 1].cwiseProduct(d));
  }
  ForEachLoad(
      model, u, data, [&](int, const Vec3& q, const Vec3& F) { U -= F.dot(q); },
      [&](int, const Vec3& m) { U -= model.field.dot(m); });
  return U;
}

void Gradient(const Model& model, const Data& data, Eigen::Ref<VectorXd> grad) {
  const int n = model.num_joints();
  for (int i = 1; i <= n; ++i) {
    const Vec3 d = data.theta.segment<3>(3 * (i - 1)) - model.rest[i - 1];
    grad.segment<3>(3 * (i - 1)) =
        model.stiffness[i - 1].cwiseProduct(d) - data.S[i].transpose() * data.tau[i];
  }
}

Mat3 HessianDiagonalBlock(const Model& model, const Data& data, int j) {
  // The curvature of Exp at phi_j, the spring, and the rigid rotation of the distal loads
  // about p_j.
  const Vec3 phi = data.theta.segment<3>(3 * (j - 1));
  const Vec3 v = data.R[j - 1].transpose() * data.tau[j];
  Mat3 H_jj = -so3::RightJacobianTimesVectorDerivative(phi, v, data.coeff[j]) -
              data.S[j].transpose() * data.T[j] * data.S[j];
  H_jj.diagonal() += model.stiffness[j - 1];
  return H_jj;
}

void Hessian(const Model& model, const Data& data, Eigen::Ref<MatrixXd> hess) {
  const int n = model.num_joints();
  for (int j = 1; j <= n; ++j) {
    const Mat3 TS_j = data.T[j] * data.S[j];
    hess.block<3, 3>(3 * (j - 1), 3 * (j - 1)) = HessianDiagonalBlock(model, data, j);
    for (int i = 1; i < j; ++i) {
      const Mat3 H_ij = -data.S[i].transpose() * TS_j;
      hess.block<3, 3>(3 * (i - 1), 3 * (j - 1)) = H_ij;
      hess.block<3, 3>(3 * (j - 1), 3 * (i - 1)) = H_ij.transpose();
    }
  }
  AddContactCurvature(model, data, hess);
}

bool HasContactCurvature(const Model& model, const Data& data) {
  if (!model.surface || model.surface->is_flat()) return false;
  for (int k = 0; k < data.contact_lambda.size(); ++k) {
    if (data.contact_lambda[k] != 0.0) return true;
  }
  return false;
}

void AddContactCurvature(const Model& model, const Data& data, Eigen::Ref<MatrixXd> hess) {
  if (!HasContactCurvature(model, data)) return;
  const int N = model.num_dofs();
  MatrixXd J(3, N);
  for (int k = 0; k < model.num_contacts(); ++k) {
    const double l = data.contact_lambda[k];
    if (l == 0.0) continue;
    const int cols = 3 * std::min(model.contacts[k].link, model.num_joints());
    if (cols == 0) continue;
    ContactPointJacobian(model, data, k, J);
    const MatrixXd CJ = (l * data.contact[k].hess) * J.leftCols(cols);
    hess.topLeftCorner(cols, cols).noalias() += J.leftCols(cols).transpose() * CJ;
  }
}

void ActuationMatrix(const Model& model, const Data& data, Eigen::Ref<MatrixXd> dgrad_du) {
  const int n = model.num_joints();
  dgrad_du.setZero();
  const Mat3 hat_B = Hat(model.field);
  for (size_t k = 0; k < model.actuators.size(); ++k) {
    const Actuator& a = model.actuators[k];
    const Mat3 torque_map = hat_B * data.R[a.link] * a.moment_map;  // -(d(m x B)/du_k)
    for (int i = 1; i <= std::min(a.link, n); ++i) {
      dgrad_du.block<3, 3>(3 * (i - 1), 3 * k) = data.S[i].transpose() * torque_map;
    }
  }
}

void TipJacobian(const Model& model, const Data& data, Eigen::Ref<MatrixXd> J_tip_theta) {
  const int n = model.num_joints();
  for (int i = 1; i <= n; ++i) {
    J_tip_theta.block<3, 3>(0, 3 * (i - 1)) = -Hat(data.tip - data.p[i]) * data.S[i];
  }
}

void ContactPointJacobian(const Model& model, const Data& data, int k,
                          Eigen::Ref<MatrixXd> J_point_theta) {
  const int n = model.num_joints();
  const int link = model.contacts[k].link;
  const Vec3& q = data.contact_point[k];
  for (int i = 1; i <= n; ++i) {
    if (i <= link) {
      J_point_theta.block<3, 3>(0, 3 * (i - 1)) = -Hat(q - data.p[i]) * data.S[i];
    } else {
      J_point_theta.block<3, 3>(0, 3 * (i - 1)).setZero();
    }
  }
}

double ContactFunction(const Model& model, const Data& data, int k) {
  if (!model.surface) return 0.0;
  return data.contact[k].h;
}

void ContactGradient(const Model& model, const Data& data, int k, Eigen::Ref<VectorXd> grad_h) {
  const int n = model.num_joints();
  if (!model.surface) {
    grad_h.setZero();
    return;
  }
  const int link = model.contacts[k].link;
  const Vec3& q = data.contact_point[k];
  const Vec3& g = data.contact[k].grad;
  for (int i = 1; i <= n; ++i) {
    // J_i^T g with J_i = -hat(q - p_i) S_i.
    if (i <= link) {
      grad_h.segment<3>(3 * (i - 1)) = data.S[i].transpose() * (q - data.p[i]).cross(g);
    } else {
      grad_h.segment<3>(3 * (i - 1)).setZero();
    }
  }
}

void ContactGradients(const Model& model, const Data& data, const std::vector<int>& points,
                      MatrixXd* A) {
  A->resize(model.num_dofs(), static_cast<int>(points.size()));
  for (size_t c = 0; c < points.size(); ++c) ContactGradient(model, data, points[c], A->col(c));
}

std::vector<int> IndependentContacts(const Model& model, const Data& data,
                                     const std::vector<int>& candidates, double tolerance) {
  std::vector<int> kept;
  if (candidates.size() == 1) {  // one gradient: independent unless it vanishes
    thread_local VectorXd g;
    g.resize(model.num_dofs());
    ContactGradient(model, data, candidates[0], g);
    if (g.squaredNorm() > 0.0) kept.push_back(candidates[0]);
    return kept;
  }
  // The orthonormal basis of the kept gradients, one column each, with the number of
  // leading rows it can be non-zero in (a contact's gradient vanishes beyond its link):
  // the dot products and updates stop there. Scratch per thread: no allocation once sized.
  thread_local MatrixXd basis;
  thread_local VectorXd g;
  thread_local std::vector<int> support;
  const int N = model.num_dofs(), n = model.num_joints();
  if (basis.rows() != N || basis.cols() < static_cast<int>(candidates.size())) {
    basis.resize(N, static_cast<int>(candidates.size()));
  }
  g.resize(N);
  support.clear();
  for (int k : candidates) {
    ContactGradient(model, data, k, g);
    int rows = model.surface ? 3 * std::min(model.contacts[k].link, n) : 0;
    const double norm = g.head(rows).norm();
    if (!(norm > 0.0)) continue;
    for (size_t j = 0; j < support.size(); ++j) rows = std::max(rows, support[j]);
    for (int pass = 0; pass < 2; ++pass) {  // Gram-Schmidt, twice for orthogonality
      for (size_t j = 0; j < support.size(); ++j) {
        const auto q = basis.col(static_cast<int>(j)).head(support[j]);
        g.head(support[j]) -= q * q.dot(g.head(support[j]));
      }
    }
    const double rn = g.head(rows).norm();
    if (rn < tolerance * norm) continue;
    const int c = static_cast<int>(kept.size());
    basis.col(c).head(rows) = g.head(rows) / rn;
    basis.col(c).tail(N - rows).setZero();
    support.push_back(rows);
    kept.push_back(k);
  }
  return kept;
}

Eigen::Vector2d SurfaceCoordinates(const Model& model, const Data& data) {
  assert(model.chart);
  return model.chart->Coordinates(data.tip);
}

}  // namespace cathplan
