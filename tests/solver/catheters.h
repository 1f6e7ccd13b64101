// Catheters of the Ipopt tests: every load of model.md (gravity, a point force, rest angles,
// two actuators) on a uniform rod along +z, in free space and against a plane, a sphere and
// a cylinder (inside and out), an ellipsoid and its mesh, touched by the tip or along the body.
#pragma once

#include <string>
#include <vector>

#include "tests/fixtures.h"
#include "tests/mesh_fixtures.h"

namespace cathplan::testing {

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
/// angles, a point force on link n - 1, a coil triple at mid-length and at the tip, and the
/// field B along +x (an axial moment bends the rod towards +x).
inline v1::Model LoadedRod(int n, std::initializer_list<double> g) {
  v1::Model m = UniformRodProto(n, 0.1, 2e-5, 1.6e-5);
  for (int j = 0; j <= n; ++j) m.mutable_links(j)->set_mass(2e-5 + 2e-6 * j);
  for (int i = 0; i < n; ++i) {
    SetVec(m.mutable_joints(i)->mutable_rest(), {0.004 * (i % 3), -0.003, 0.002 * (i % 2)});
  }
  auto* a1 = m.add_actuators();
  a1->set_link(n / 2);
  SetVec(a1->mutable_coil_axes(), {1, 0, 0, 0, 1, 0, 0, 0, 1});
  SetVec(a1->mutable_turns_area(), {1.4e-3, 1.4e-3, 1.1e-3});
  auto* a2 = m.add_actuators();
  a2->set_link(n);
  const double c = std::cos(0.3), s = std::sin(0.3);
  SetVec(a2->mutable_coil_axes(), {c, -s, 0, s, c, 0, 0, 0, 1});
  SetVec(a2->mutable_turns_area(), {1.2e-3, 1.0e-3, 0.9e-3});
  auto* f = m.add_forces();
  f->set_link(n - 1);
  f->set_distance(0.5 * m.links(n - 1).length());
  SetVec(f->mutable_force(), {0.0004, -0.0002, 0.0001});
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
