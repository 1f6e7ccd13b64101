// Catheters and surfaces of the contact layer's tests (contact.md): curved shapes, contacts
// along the body, a closed-form case.
#pragma once

#include <cmath>
#include <string>
#include <vector>

#include "tests/fixtures.h"
#include "tests/mesh_fixtures.h"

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

// The catheters of the solver tests (tests/solver: Ipopt, the lifted NLP): every load of
// model.md (gravity, a point force, rest angles, two actuators) on a uniform rod along +z,
// in free space and against a plane, a sphere and a cylinder (inside and out), an
// ellipsoid and its mesh, touched by the tip or along the body.
struct CatheterCase {
  std::string name;
  v1::Model proto;
  std::vector<double> u;
  int min_active = 0;  // the contacts expected to touch: at least this many
  /// Body contacts whose gradients depend on the others' (points inside links lying flat):
  /// their forces are not determined, only the load they sum to.
  bool dependent_contacts = false;
  /// Whether Ipopt's reduced formulation converges from the straight catheter. It does not
  /// in the tube (measured: hundreds of iterations to a folded stationary point, or none):
  /// linearised in the joint angles, every joint's gap is a poor model of a large step.
  bool reduced_converges = true;
};

/// A rod of n joints along +z from the origin with gravity `g` (m/s^2), masses, small rest
/// angles, a point force on link n - 1, a coil triple at mid-length and at the tip
/// (AddTwoActuatorsAndForce), and the field B along +x (an axial moment bends the rod
/// towards +x).
inline v1::Model LoadedRod(int n, std::initializer_list<double> g) {
  v1::Model m = UniformRodProto(n, 0.1, 2e-5, 1.6e-5);
  for (int j = 0; j <= n; ++j) m.mutable_links(j)->set_mass(2e-5 + 2e-6 * j);
  for (int i = 0; i < n; ++i) {
    SetVec(m.mutable_joints(i)->mutable_rest(), {0.004 * (i % 3), -0.003, 0.002 * (i % 2)});
  }
  AddTwoActuatorsAndForce(&m, {0.0004, -0.0002, 0.0001});
  SetVec(m.mutable_field(), {3.0, 0.2, -0.1});
  SetVec(m.mutable_gravity(), g);
  return m;
}

inline std::vector<CatheterCase> CatheterCases() {
  std::vector<CatheterCase> cases;
  {
    CatheterCase c{"free_space", LoadedRod(8, {0, -9.81, 0}), {0.02, 0.03, 0.1, -0.02, 0.01, 0.12}};
    cases.push_back(c);
  }
  {
    CatheterCase c{"tip_on_plane", LoadedRod(10, {0, -9.81, 0}), {0, 0, 0.1, 0.01, 0, 0.12}, 1};
    auto* pl = c.proto.mutable_surface()->mutable_plane();
    SetVec(pl->mutable_point(), {0.03, 0, 0});
    SetVec(pl->mutable_normal(), {-1, 0, 0});
    SetVec(pl->mutable_axis(), {0, 0, 1});
    cases.push_back(c);
  }
  {
    // The free tip would end 3 mm inside the ball.
    CatheterCase c{"tip_on_sphere", LoadedRod(9, {0, -9.81, 0}), {0, 0.01, 0.04, 0, 0, 0.05}, 1};
    auto* sp = c.proto.mutable_surface()->mutable_sphere();
    SetVec(sp->mutable_center(), {0.0659, -0.0179, 0.0848});
    sp->set_radius(0.025);
    cases.push_back(c);
  }
  {
    CatheterCase c{"tip_inside_cylinder", LoadedRod(12, {-9.81, 0, 0}), {0, 0, 0.1, 0, 0.01, 0.1}, 1};
    auto* cy = c.proto.mutable_surface()->mutable_cylinder();
    SetVec(cy->mutable_point(), {0, 0, 0});
    SetVec(cy->mutable_direction(), {0, 0, 1});
    cy->set_radius(0.02);
    c.proto.mutable_surface()->set_inside(true);
    cases.push_back(c);
  }
  {
    // Lying in a tube: from a clamp 0.2 mm above the tube's lowest line, gravity across the
    // tube lays the rod onto it.
    CatheterCase c{"body_in_tube", LoadedRod(12, {-9.81, 0, 0}), {0, 0.002, 0.004, 0, 0.002, 0.005}, 4};
    SetVec(c.proto.mutable_base()->mutable_position(), {-0.0038, 0, 0});
    auto* cy = c.proto.mutable_surface()->mutable_cylinder();
    SetVec(cy->mutable_point(), {0, 0, 0});
    SetVec(cy->mutable_direction(), {0, 0, 1});
    cy->set_radius(0.004);
    c.proto.mutable_surface()->set_inside(true);
    c.proto.mutable_surface()->set_contacts("body");
    c.reduced_converges = false;
    cases.push_back(c);
  }
  {
    // On a wall 0.5 mm below the clamp, touched by the joints.
    CatheterCase c{"body_on_wall", LoadedRod(10, {-9.81, 0, 0}), {0, 0.002, 0.004, 0, 0.002, 0.005}, 2};
    auto* pl = c.proto.mutable_surface()->mutable_plane();
    SetVec(pl->mutable_point(), {-0.0005, 0, 0});
    SetVec(pl->mutable_normal(), {1, 0, 0});
    SetVec(pl->mutable_axis(), {0, 0, 1});
    c.proto.mutable_surface()->set_contacts("body");
    cases.push_back(c);
  }
  {
    // Along a wall 0.5 mm below the clamp, with a sample inside every link: the links lie
    // flat on it.
    CatheterCase c{"body_along_wall", LoadedRod(10, {-9.81, 0, 0}), {0, 0.002, 0.004, 0, 0.002, 0.005},
                   4, true};
    auto* pl = c.proto.mutable_surface()->mutable_plane();
    SetVec(pl->mutable_point(), {-0.0005, 0, 0});
    SetVec(pl->mutable_normal(), {1, 0, 0});
    SetVec(pl->mutable_axis(), {0, 0, 1});
    c.proto.mutable_surface()->set_contacts("body");
    c.proto.mutable_surface()->set_link_samples(1);
    cases.push_back(c);
  }
  {
    // Inside an ellipsoid chamber, rotated about y; the field bends the tip onto its side.
    CatheterCase c{"tip_inside_ellipsoid", LoadedRod(10, {0, -9.81, 0}), {0, 0, 0.1, 0.01, 0, 0.12}, 1};
    auto* e = c.proto.mutable_surface()->mutable_ellipsoid();
    SetVec(e->mutable_center(), {0.002, 0.001, 0.05});
    const double a = 0.2, ca = std::cos(a), sa = std::sin(a);
    SetVec(e->mutable_rotation(), {ca, 0, sa, 0, 1, 0, -sa, 0, ca});
    SetVec(e->mutable_radii(), {0.018, 0.022, 0.07});
    c.proto.mutable_surface()->set_inside(true);
    cases.push_back(c);
  }
  {
    // The same chamber as a mesh (an icosphere of 1280 faces mapped onto it).
    CatheterCase c{"tip_inside_mesh", LoadedRod(10, {0, -9.81, 0}), {0, 0, 0.1, 0.01, 0, 0.12}, 1};
    const double a = 0.2, ca = std::cos(a), sa = std::sin(a);
    Eigen::Matrix3d R;
    R << ca, 0, sa, 0, 1, 0, -sa, 0, ca;
    const TriMesh mesh = EllipsoidMesh(3, {0.018, 0.022, 0.07}, {0.002, 0.001, 0.05}, R);
    *c.proto.mutable_surface()->mutable_mesh() = mesh.ToProto(5e-4);
    c.proto.mutable_surface()->set_inside(true);
    cases.push_back(c);
  }
  {
    // Inside a ball, every joint a contact point (a convex free side: straight links stay
    // inside); the tip touches, the joints do not.
    CatheterCase c{"body_inside_sphere", LoadedRod(12, {0, -9.81, 0}), {0, 0, 0.1, 0.01, 0, 0.12}, 1};
    auto* sp = c.proto.mutable_surface()->mutable_sphere();
    SetVec(sp->mutable_center(), {-0.012, 0, 0.045});
    sp->set_radius(0.05);
    c.proto.mutable_surface()->set_inside(true);
    c.proto.mutable_surface()->set_contacts("body");
    cases.push_back(c);
  }
  {
    // Outside a post across the rod's bending plane: the tip rests on it.
    CatheterCase c{"tip_outside_cylinder", LoadedRod(10, {0, -9.81, 0}), {0, 0, 0.1, 0.01, 0, 0.12}, 1};
    auto* cy = c.proto.mutable_surface()->mutable_cylinder();
    SetVec(cy->mutable_point(), {0.07, 0, 0.07});
    SetVec(cy->mutable_direction(), {0, 1, 0});
    cy->set_radius(0.01);
    cases.push_back(c);
  }
  {
    // Draped over a large ball 0.5 mm below the clamp's line, the joints touching (an obstacle: a
    // link may cut the ball between its joints, so a sample inside every link too).
    CatheterCase c{"body_over_ball", LoadedRod(10, {-9.81, 0, 0}), {0, 0.002, 0.004, 0, 0.002, 0.005}, 2};
    auto* sp = c.proto.mutable_surface()->mutable_sphere();
    SetVec(sp->mutable_center(), {-0.2005, 0, 0.04});
    sp->set_radius(0.2);
    c.proto.mutable_surface()->set_contacts("body");
    c.proto.mutable_surface()->set_link_samples(1);
    cases.push_back(c);
  }
  return cases;
}

}  // namespace cathplan::testing
