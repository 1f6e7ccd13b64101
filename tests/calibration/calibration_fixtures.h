// Catheters of the calibration tests: several layouts and surfaces, free and in contact.
#pragma once

#include <cmath>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "calibration/calibrate.h"
#include "kkt/solve.h"
#include "tests/contact_fixtures.h"
#include "tests/mesh_fixtures.h"

namespace cathplan::testing {

/// A 9-joint rod with coils at links 5 and 9 in a field across it, its links weighted, a
/// slightly tilted base, and a tilted plane beside it (free side -x): currents with
/// negative x-coil values bend it onto the plane.
inline v1::Model RodBesidePlane(int n = 9) {
  v1::Model m = UniformRodProto(n, 0.1, 2e-5, 1.5e-5);
  m.set_name("rod-beside-plane");
  const double c = std::cos(0.05), s = std::sin(0.05);
  SetVec(m.mutable_base()->mutable_rotation(), {c, 0, s, 0, 1, 0, -s, 0, c});
  for (int j = 0; j < m.links_size(); ++j) m.mutable_links(j)->set_mass(2e-5);
  SetVec(m.mutable_gravity(), {0, -9.81, 0});
  AddTipCoils(&m, (n + 1) / 2, 1.5e-3);
  AddTipCoils(&m, n, 2e-3);
  SetVec(m.mutable_field(), {0.0, 0.3, 3.0});
  const Vec3 normal = Vec3(-1, 0, 0.15).normalized();
  SetPlane(&m, Vec3(0.03, 0, 0.05), normal, Vec3(0, 1, 0));
  return m;
}

/// The sphere rod with an ellipsoid instead (outside free).
inline v1::Model RodBesideEllipsoid() {
  v1::Model m = SteerableRod();
  m.set_name("rod-beside-ellipsoid");
  const Mat3 R = Eigen::AngleAxisd(0.3, Vec3(0.2, 1, 0.1).normalized()).toRotationMatrix();
  SetEllipsoid(&m, Vec3(0.04, 0.004, 0.095), R, Vec3(0.03, 0.02, 0.025), false);
  return m;
}

/// A mesh posed in space: its vertices in its own frame, Mesh.position and Mesh.rotation.
inline void SetPosedMesh(v1::Model* m, const TriMesh& mesh, double smoothing, const Vec3& position,
                         const Mat3& R, bool inside) {
  v1::Surface* s = m->mutable_surface();
  *s->mutable_mesh() = mesh.ToProto(smoothing);
  SetVec(s->mutable_mesh()->mutable_position(), {position.x(), position.y(), position.z()});
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) s->mutable_mesh()->add_rotation(R(r, c));
  s->set_inside(inside);
}

/// The ellipsoid rod's surface as a coarse mesh (1280 triangles) of the same ellipsoid, in
/// its own frame, posed where the ellipsoid is.
inline v1::Model RodBesideEllipsoidMesh() {
  v1::Model m = SteerableRod();
  m.set_name("rod-beside-ellipsoid-mesh");
  const Mat3 R = Eigen::AngleAxisd(0.3, Vec3(0.2, 1, 0.1).normalized()).toRotationMatrix();
  SetPosedMesh(&m, EllipsoidMesh(3, Vec3(0.03, 0.02, 0.025)), 3e-4, Vec3(0.04, 0.004, 0.095), R, false);
  return m;
}

/// A 9-joint rod beside a box (12 triangles, outside free) whose face x = -1 cm the tip
/// presses on (3.5 cm from the straight rod), the box turned about x (its face's normal).
inline v1::Model RodBesideBoxMesh() {
  v1::Model m = UniformRodProto(9, 0.1, 2e-5, 1.5e-5);
  m.set_name("rod-beside-box-mesh");
  for (int j = 0; j < m.links_size(); ++j) m.mutable_links(j)->set_mass(2e-5);
  SetVec(m.mutable_gravity(), {0, -9.81, 0});
  AddTipCoils(&m, 5, 1.5e-3);
  AddTipCoils(&m, 9, 2e-3);
  SetVec(m.mutable_field(), {0.0, 0.3, 3.0});
  const Mat3 R = Eigen::AngleAxisd(0.2, Vec3::UnitX()).toRotationMatrix();
  SetPosedMesh(&m, BoxMesh(Vec3(-0.01, -0.03, -0.04), Vec3(0.01, 0.03, 0.04)), 1e-3, Vec3(0.045, 0, 0.08), R,
               false);
  return m;
}

/// Currents that bend the rods towards +x (onto the plane, sphere, ellipsoid): a moment
/// about +y from the x coils in a field along +z.
inline VectorXd Pressing(const Model& m, double a = 1.0) {
  VectorXd u = VectorXd::Zero(m.num_currents());
  u[0] = -0.02 * a;
  u[3] = -0.03 * a;
  if (m.num_currents() > 4) u[4] = 0.004 * a;
  return u;
}

// The true tips of a sequence (each from the previous equilibrium) plus Gaussian noise.
inline std::vector<TipObservation> Observe(const v1::Model& truth, const std::vector<VectorXd>& currents,
                                    double noise, std::mt19937& rng) {
  const Model m = Validated(truth);
  std::normal_distribution<double> g(0.0, noise);
  std::vector<TipObservation> obs;
  VectorXd theta = VectorXd::Zero(m.num_dofs()), lambda;
  for (const VectorXd& u : currents) {
    const EquilibriumResult r = SolveEquilibrium(m, u, theta, EquilibriumOptions(), lambda);
    EXPECT_TRUE(r.is_success()) << r.message;
    theta = r.theta;
    lambda = r.lambda();
    TipObservation o;
    o.u = u;
    o.tip = r.tip + Vec3(g(rng), g(rng), g(rng));
    obs.push_back(o);
  }
  return obs;
}

// Currents that sweep free space and press onto the surface: the pressing direction at
// 0.2..1.4 of its size plus a random part on every coil.
inline std::vector<VectorXd> Sweep(const Model& m, int count, double random_part, std::mt19937& rng,
                           double sweep_max = 1.4) {
  std::uniform_real_distribution<double> a(0.2, sweep_max), r(-random_part, random_part);
  std::vector<VectorXd> us;
  for (int i = 0; i < count; ++i) {
    VectorXd u = Pressing(m, a(rng));
    for (int k = 0; k < u.size(); ++k) u[k] += r(rng);
    us.push_back(u);
  }
  return us;
}

// rms per axis of predicted - measured for the model `proto` on observations `obs`.
inline double PredictionRms(const v1::Model& proto, const std::vector<TipObservation>& obs) {
  const Model m = Validated(proto);
  double s = 0.0;
  VectorXd theta = VectorXd::Zero(m.num_dofs()), lambda;
  for (const TipObservation& o : obs) {
    const EquilibriumResult r = SolveEquilibrium(m, o.u, theta, EquilibriumOptions(), lambda);
    EXPECT_TRUE(r.is_success());
    theta = r.theta;
    lambda = r.lambda();
    s += (r.tip - o.tip).squaredNorm();
  }
  return std::sqrt(s / (3.0 * obs.size()));
}

struct Truth {
  const char* name;
  v1::Model nominal;
  std::vector<std::string> groups;
  std::vector<std::pair<std::string, double>> moves;  // parameter name -> true value
  double random_part;                                 // A, on every coil
  double sweep_max;                                   // of Pressing()
};

// The true model: the nominal one with the named parameters moved.
inline v1::Model TrueModel(const Truth& t, CalibrationParameters* params, VectorXd* p_true) {
  const Model m = Validated(t.nominal);
  std::string why;
  EXPECT_TRUE(CalibrationParameters::Create(t.nominal, m, t.groups, params, &why)) << why;
  *p_true = params->initial();
  for (const auto& [name, value] : t.moves) {
    bool found = false;
    for (int j = 0; j < params->size(); ++j) {
      if (params->info()[j].name == name) {
        (*p_true)[j] = value;
        found = true;
      }
    }
    EXPECT_TRUE(found) << name;
  }
  return params->ApplyToProto(*p_true);
}

/// One synthetic experiment on a Truth: the true model and the true parameters, the nominal
/// model, and the seeded generator that every sweep and every noise draw of it takes from
/// (in the order of the calls, so that a test is reproducible).
struct SyntheticExperiment {
  SyntheticExperiment(const Truth& t, unsigned seed)
      : truth(TrueModel(t, &params, &p_true)), nominal(Validated(t.nominal)), rng(seed),
        random_part(t.random_part), sweep_max(t.sweep_max) {}

  /// The true tips of `count` currents of a sweep (Sweep, up to the truth's sweep_max of
  /// Pressing()) with Gaussian noise of `noise` (m) on every axis.
  std::vector<TipObservation> Observed(int count, double noise) {
    return Observe(truth, Sweep(nominal, count, random_part, rng, sweep_max), noise, rng);
  }

  CalibrationParameters params;  // before `truth`: TrueModel fills it
  VectorXd p_true;
  const v1::Model truth;
  const Model nominal;
  std::mt19937 rng;
  const double random_part, sweep_max;
};

// Weight on the links: without gravity (or another load that does not scale with them)
// scaling every stiffness and every moment together leaves each equilibrium unchanged, so
// stiffness and moment could not both be determined.
inline v1::Model Weighted(v1::Model m) {
  for (int j = 0; j < m.links_size(); ++j) m.mutable_links(j)->set_mass(2e-5);
  testing::SetVec(m.mutable_gravity(), {0, -9.81, 0});
  return m;
}

}  // namespace cathplan::testing
