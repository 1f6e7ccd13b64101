// Independent checks of friction steps: the incremental potential of a slip step, and its
// curvature on the contacts' manifold by second differences.
#pragma once

#include <vector>

#include <Eigen/Eigenvalues>
#include <Eigen/QR>

#include "model/kinematics.h"
#include "model/model.h"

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

}  // namespace cathplan::testing
