// Catheters and surfaces of the contact layer's tests (contact.md): curved shapes, contacts
// along the body, a closed-form case.
#pragma once

#include <cmath>
#include <string>

#include "tests/fixtures.h"

namespace cathplan::testing {

inline void SetSphere(v1::Model* m, const Vec3& c, double r, bool inside) {
  auto* s = m->mutable_surface();
  SetVec(s->mutable_sphere()->mutable_center(), {c.x(), c.y(), c.z()});
  s->mutable_sphere()->set_radius(r);
  s->set_inside(inside);
}

inline void SetCylinder(v1::Model* m, const Vec3& p, const Vec3& dir, double r, bool inside) {
  auto* s = m->mutable_surface();
  SetVec(s->mutable_cylinder()->mutable_point(), {p.x(), p.y(), p.z()});
  SetVec(s->mutable_cylinder()->mutable_direction(), {dir.x(), dir.y(), dir.z()});
  s->mutable_cylinder()->set_radius(r);
  s->set_inside(inside);
}

inline void SetEllipsoid(v1::Model* m, const Vec3& c, const Mat3& R, const Vec3& radii, bool inside) {
  auto* s = m->mutable_surface();
  auto* e = s->mutable_ellipsoid();
  SetVec(e->mutable_center(), {c.x(), c.y(), c.z()});
  e->clear_rotation();
  for (int r = 0; r < 3; ++r)
    for (int col = 0; col < 3; ++col) e->add_rotation(R(r, col));
  SetVec(e->mutable_radii(), {radii.x(), radii.y(), radii.z()});
  s->set_inside(inside);
}

inline void SetPlane(v1::Model* m, const Vec3& p, const Vec3& n, const Vec3& axis) {
  auto* pl = m->mutable_surface()->mutable_plane();
  SetVec(pl->mutable_point(), {p.x(), p.y(), p.z()});
  SetVec(pl->mutable_normal(), {n.x(), n.y(), n.z()});
  SetVec(pl->mutable_axis(), {axis.x(), axis.y(), axis.z()});
}

inline void SetChart(v1::Model* m, const Vec3& origin, const Vec3& axis) {
  auto* s = m->mutable_surface();
  SetVec(s->mutable_origin(), {origin.x(), origin.y(), origin.z()});
  SetVec(s->mutable_axis(), {axis.x(), axis.y(), axis.z()});
}

inline void AddTipCoils(v1::Model* m, int link, double turns_area = 2e-3) {
  auto* a = m->add_actuators();
  a->set_link(link);
  SetVec(a->mutable_coil_axes(), {1, 0, 0, 0, 1, 0, 0, 0, 1});
  SetVec(a->mutable_turns_area(), {turns_area, turns_area, 0.5 * turns_area});
}

/// A 10-joint rod (0.1 m along +z) with coils at its middle and its tip in a 3 T field
/// along +z: currents bend it in x and y.
inline v1::Model SteerableRod(int n = 10) {
  v1::Model m = UniformRodProto(n, 0.1, 2e-5, 1.5e-5);
  AddTipCoils(&m, n / 2);
  AddTipCoils(&m, n);
  SetVec(m.mutable_field(), {0, 0, 3.0});
  return m;
}

/// The steerable rod with a sphere beside its tip (outside free): currents press the tip
/// on it.
inline v1::Model RodBesideSphere() {
  v1::Model m = SteerableRod();
  m.set_name("rod-beside-sphere");
  SetSphere(&m, Vec3(0.035, 0.004, 0.095), 0.025, false);
  return m;
}

/// The steerable rod in a tube of radius 8 mm (inside free) parallel to it, 2 mm off its
/// axis, every joint a contact point, gravity across the tube: it sags onto the wall.
inline v1::Model RodInTube(double gravity = 9.81, int link_samples = 0) {
  v1::Model m = SteerableRod();
  m.set_name("rod-in-tube");
  for (int j = 0; j < m.links_size(); ++j) m.mutable_links(j)->set_mass(0.0003);
  SetVec(m.mutable_gravity(), {-gravity, 0, 0});
  SetCylinder(&m, Vec3(0.002, 0, 0), Vec3(0, 0, 1), 0.008, true);
  m.mutable_surface()->set_contacts("body");
  m.mutable_surface()->set_link_samples(link_samples);
  return m;
}

/// A rod clamped horizontally 4 mm above a wall (plane z = 0) under gravity: heavy enough to
/// lie along the wall, every joint and `link_samples` points per link contacts.
inline v1::Model RodAlongWall(int link_samples = 1) {
  v1::Model m = UniformRodProto(12, 0.12, 2e-5, 1.5e-5);
  m.set_name("rod-along-wall");
  SetVec(m.mutable_base()->mutable_position(), {0, 0, 0.004});
  SetVec(m.mutable_base()->mutable_rotation(), {0, 0, 1, 0, 1, 0, -1, 0, 0});  // z_link = +x
  for (int j = 0; j < m.links_size(); ++j) m.mutable_links(j)->set_mass(0.00005);
  SetVec(m.mutable_gravity(), {0, 0, -9.81});
  AddTipCoils(&m, 12);
  SetVec(m.mutable_field(), {0, 0, 3.0});
  SetPlane(&m, Vec3(0, 0, 0), Vec3(0, 0, 1), Vec3(1, 0, 0));
  m.mutable_surface()->set_contacts("body");
  m.mutable_surface()->set_link_samples(link_samples);
  return m;
}

}  // namespace cathplan::testing
