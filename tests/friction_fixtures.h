// Independent checks of friction steps: the incremental potential of a slip step, and its
// curvature on the contacts' manifold by second differences.
#pragma once

#include <vector>

#include <Eigen/Eigenvalues>
#include <Eigen/QR>

#include "model/kinematics.h"
#include "model/model.h"
#include "tests/contact_fixtures.h"

namespace cathplan::testing {

// The incremental potential of a slip step on the manifold of its active contacts,
// Phi(theta) = U(theta) + sum_k mu_k f_n,k |P_k (q_k - x_prev,k)|, f_n lagged (fixed at the
// result's), P_k the tangential projector at x_prev,k; with `dead_load` the friction force
// is instead a constant load, U - sum_k f_t,k^T q_k (what the inner solve sees). theta is
// first brought back onto h_k = 0 (active k) by Gauss-Newton.
struct SlipPotential {
  const Model& model;
  VectorXd u;
  std::vector<int> active, sliding;
  std::vector<Vec3> x_prev, f_t;
  std::vector<double> f_n;
  bool dead_load = false;
  double operator()(VectorXd theta) const {
    Data data(model);
    MatrixXd A;
    for (int it = 0; it < 8 && !active.empty(); ++it) {
      ForwardKinematics(model, theta, data);
      VectorXd h(active.size());
      for (size_t j = 0; j < active.size(); ++j) h[j] = ContactFunction(model, data, active[j]);
      ContactGradients(model, data, active, &A);
      theta -= A * (A.transpose() * A).ldlt().solve(h);
    }
    ForwardKinematics(model, theta, data);
    double phi = Energy(model, u, data);
    for (size_t i = 0; i < sliding.size(); ++i) {
      const Vec3 q = data.contact_point[sliding[i]];
      const Vec3 n = model.surface->FreeNormal(x_prev[i]);
      const Vec3 d = q - x_prev[i] - n * n.dot(q - x_prev[i]);
      phi += dead_load ? -f_t[i].dot(q) : model.friction.mu_k * f_n[i] * d.norm();
    }
    return phi;
  }
};

// The smallest eigenvalue of Phi's Hessian on the tangent space of the active contacts, by
// central second differences (an independent check of the solver's stability test).
inline double SmallestCurvature(const SlipPotential& phi, const VectorXd& theta, double h) {
  const Model& model = phi.model;
  const int N = model.num_dofs();
  Data data(model);
  ForwardKinematics(model, theta, data);
  MatrixXd A = MatrixXd::Zero(N, 0), Z = MatrixXd::Identity(N, N);
  if (!phi.active.empty()) {
    ContactGradients(model, data, phi.active, &A);
    const Eigen::HouseholderQR<MatrixXd> qr(A);
    Z = MatrixXd(qr.householderQ()).rightCols(N - A.cols());
  }
  const int M = static_cast<int>(Z.cols());
  MatrixXd H(M, M);
  for (int i = 0; i < M; ++i) {
    for (int j = i; j < M; ++j) {
      const VectorXd a = h * Z.col(i), b = h * Z.col(j);
      H(i, j) = H(j, i) = (phi(theta + a + b) - phi(theta + a - b) - phi(theta - a + b) + phi(theta - a - b)) /
                          (4 * h * h);
    }
  }
  return Eigen::SelfAdjointEigenSolver<MatrixXd>(H, Eigen::EigenvaluesOnly).eigenvalues().minCoeff();
}

enum class PressShape { kPlane, kSphere, kCylinder };

inline const char* ShapeName(PressShape s) {
  return s == PressShape::kPlane ? "plane" : s == PressShape::kSphere ? "sphere" : "cylinder";
}

// The friction tests' and benchmarks' pressed rods: a rod along +z pressed sideways (+x) by a dead tip load onto a surface 5 mm beside its
// tip; forces[1] is a lateral (y) tip load that the tests grow.
inline v1::Model PressedRod(PressShape shape, int n, double EI, double mu_s, double mu_k) {
  v1::Model m = UniformRodProto(n, 0.1, EI, 0.75 * EI);
  m.set_name(std::string("pressed-rod-") + ShapeName(shape) + "-" + std::to_string(n));
  for (int k = 0; k < 2; ++k) {
    auto* f = m.add_forces();
    f->set_link(n);
    f->set_distance(m.links(n).length());
    SetVec(f->mutable_force(), {k == 0 ? 1e-3 * EI / 2e-5 : 0.0, 0, 0});
  }
  const double R = 0.02;
  switch (shape) {
    case PressShape::kPlane: SetPlane(&m, Vec3(0.005, 0, 0), Vec3(-1, 0, 0), Vec3(0, 1, 0)); break;
    case PressShape::kSphere: SetSphere(&m, Vec3(0.005 + R, 0, 0.1), R, false); break;
    case PressShape::kCylinder: SetCylinder(&m, Vec3(0.005 + R, 0, 0), Vec3(0, 0, 1), R, false); break;
  }
  m.mutable_surface()->mutable_friction()->set_static_(mu_s);
  m.mutable_surface()->mutable_friction()->set_kinetic(mu_k);
  return m;
}

}  // namespace cathplan::testing
