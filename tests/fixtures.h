// Shared test fixtures: the models every test suite draws on, and finite differences.
#pragma once

#include <cmath>
#include <random>
#include <string>

#include <gtest/gtest.h>

#include "cathplan/v1/cathplan.pb.h"
#include "model/kinematics.h"
#include "model/model_io.h"

namespace cathplan::testing {

inline Model Validated(const v1::Model& proto) {
  Model m;
  std::string error;
  EXPECT_TRUE(ModelFromProto(proto, &m, &error)) << error;
  return m;
}

inline void SetVec(google::protobuf::RepeatedField<double>* f, std::initializer_list<double> v) {
  f->Clear();
  for (double x : v) f->Add(x);
}

inline void IdentityBase(v1::Model* m) {
  SetVec(m->mutable_base()->mutable_position(), {0, 0, 0});
  SetVec(m->mutable_base()->mutable_rotation(), {1, 0, 0, 0, 1, 0, 0, 0, 1});
}

/// A uniform rod of length L along +z (identity base), n joints at the centres of n equal
/// segments: end links of L/(2n), inner links of L/n, k = EI / (L/n) in bending and
/// GJ / (L/n) in torsion. This midpoint lumping converges at second order in 1/n.
inline v1::Model UniformRodProto(int n, double L = 0.1, double EI = 2e-5, double GJ = 1.5e-5) {
  v1::Model m;
  m.set_name("uniform-rod-" + std::to_string(n));
  IdentityBase(&m);
  const double seg = L / n;
  for (int j = 0; j <= n; ++j) {
    auto* link = m.add_links();
    link->set_length(j == 0 || j == n ? 0.5 * seg : seg);
  }
  for (int i = 0; i < n; ++i) {
    SetVec(m.add_joints()->mutable_stiffness(), {EI / seg, EI / seg, GJ / seg});
  }
  return m;
}

/// Two coil triples on a rod of n joints: at mid-length (axes the frame's) and at the tip
/// (rotated 0.3 rad about z), and a point `force` (N) at the middle of link n - 1.
inline void AddTwoActuatorsAndForce(v1::Model* m, std::initializer_list<double> force) {
  const int n = m->joints_size();
  auto* a1 = m->add_actuators();
  a1->set_link(n / 2);
  SetVec(a1->mutable_coil_axes(), {1, 0, 0, 0, 1, 0, 0, 0, 1});
  SetVec(a1->mutable_turns_area(), {1.4e-3, 1.4e-3, 1.1e-3});
  auto* a2 = m->add_actuators();
  a2->set_link(n);
  const double c = std::cos(0.3), s = std::sin(0.3);
  SetVec(a2->mutable_coil_axes(), {c, -s, 0, s, c, 0, 0, 0, 1});
  SetVec(a2->mutable_turns_area(), {1.2e-3, 1.0e-3, 0.9e-3});
  auto* f = m->add_forces();
  f->set_link(n - 1);
  f->set_distance(0.5 * m->links(n - 1).length());
  SetVec(f->mutable_force(), force);
}

/// Everything at once: gravity, point forces, rest angles, two actuators (one with
/// rotated coils), a tilted base and a plane. For derivative tests.
inline v1::Model RichProto(int n = 6) {
  v1::Model m = UniformRodProto(n, 0.1, 2e-5, 1.6e-5);
  m.set_name("rich");
  const double c = std::cos(0.4), s = std::sin(0.4);
  SetVec(m.mutable_base()->mutable_position(), {0.01, -0.02, 0.03});
  SetVec(m.mutable_base()->mutable_rotation(), {1, 0, 0, 0, c, -s, 0, s, c});
  for (int j = 0; j <= n; ++j) m.mutable_links(j)->set_mass(0.0004 + 0.0001 * j);
  for (int i = 0; i < n; ++i) {
    SetVec(m.mutable_joints(i)->mutable_stiffness(), {2e-4 * (1 + 0.1 * i), 2.5e-4, 1.7e-4});
    SetVec(m.mutable_joints(i)->mutable_rest(), {0.05 * i, -0.03, 0.02 * (i % 2)});
  }
  AddTwoActuatorsAndForce(&m, {0.003, -0.002, 0.001});
  SetVec(m.mutable_field(), {0.2, 3.0, -0.4});
  SetVec(m.mutable_gravity(), {0, 0, -9.81});
  auto* pl = m.mutable_surface()->mutable_plane();
  SetVec(pl->mutable_point(), {0, 0, 0.2});
  const double cn = std::cos(0.2), sn = std::sin(0.2);
  SetVec(pl->mutable_normal(), {0, sn, -cn});
  SetVec(pl->mutable_axis(), {1, 0, 0});
  return m;
}

inline Model PaperCatheter() {
  v1::Model proto;
  Model m;
  std::string error;
  EXPECT_TRUE(ParseModelJson(BundledModelJson("paper-catheter"), &proto, &m, &error)) << error;
  return m;
}

// The bundled catheter's model file, as the message (for tests that edit it).
inline v1::Model PaperCatheterProto() {
  v1::Model proto;
  Model m;
  std::string error;
  EXPECT_TRUE(ParseModelJson(BundledModelJson("paper-catheter"), &proto, &m, &error)) << error;
  return proto;
}

inline VectorXd RandomVector(int size, double scale, std::mt19937& rng) {
  std::uniform_real_distribution<double> dist(-scale, scale);
  VectorXd v(size);
  for (int i = 0; i < size; ++i) v[i] = dist(rng);
  return v;
}

/// Central differences of a vector function f: R^k -> R^m, step h. Error O(h^2).
template <typename F>
MatrixXd CentralDifference(F&& f, const VectorXd& x, double h) {
  const VectorXd f0 = f(x);
  MatrixXd J(f0.size(), x.size());
  for (int k = 0; k < x.size(); ++k) {
    VectorXd xp = x, xm = x;
    xp[k] += h;
    xm[k] -= h;
    J.col(k) = (f(xp) - f(xm)) / (2.0 * h);
  }
  return J;
}

/// max |A - B| / max(|B|_max, floor): a relative error over the whole matrix.
inline double RelativeError(const MatrixXd& A, const MatrixXd& B, double floor = 1e-300) {
  return (A - B).cwiseAbs().maxCoeff() / std::max(B.cwiseAbs().maxCoeff(), floor);
}

}  // namespace cathplan::testing
