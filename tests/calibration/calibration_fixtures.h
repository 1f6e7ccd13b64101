// Catheters of the calibration tests: several layouts and surfaces, free and in contact.
#pragma once

#include <cmath>
#include <random>
#include <vector>

#include "calibration/calibrate.h"
#include "tests/contact_fixtures.h"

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

/// Currents that bend the rods towards +x (onto the plane, sphere, ellipsoid): a moment
/// about +y from the x coils in a field along +z.
inline VectorXd Pressing(const Model& m, double a = 1.0) {
  VectorXd u = VectorXd::Zero(m.num_currents());
  u[0] = -0.02 * a;
  u[3] = -0.03 * a;
  if (m.num_currents() > 4) u[4] = 0.004 * a;
  return u;
}

}  // namespace cathplan::testing
