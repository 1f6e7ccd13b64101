// Validation of model files (model.md § File format): every rule is broken once, on an
// otherwise valid model, and the error must name the field.
#include "model/model_io.h"

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <fstream>
#include <functional>
#include <limits>
#include <string>
#include <vector>

#include <google/protobuf/util/message_differencer.h>
#include <gtest/gtest.h>

#include "proto/json.h"
#include "tests/fixtures.h"

namespace cathplan {
namespace {

using testing::RichProto;
using testing::SetVec;
using testing::UniformRodProto;

// Substring checks without gmock (the tests link gtest only).
::testing::AssertionResult Contains(const std::string& text, const std::string& part) {
  if (text.find(part) != std::string::npos) return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure() << "\"" << text << "\" does not contain \"" << part << "\"";
}
#define EXPECT_CONTAINS(text, part) EXPECT_TRUE(Contains((text), (part)))
#define ASSERT_CONTAINS(text, part) ASSERT_TRUE(Contains((text), (part)))

constexpr int kN = 6;  // RichProto's joints: links 0..6, joints 0..5, actuators on 3 and 6.

std::string Validate(const v1::Model& proto, bool* ok) {
  Model m;
  std::string error;
  *ok = ModelFromProto(proto, &m, &error);
  return error;
}

// ---------------------------------------------------------------------------------------
// Valid models.

TEST(ModelFromProto, AcceptsRichModel) {
  const v1::Model proto = RichProto(kN);
  Model m;
  std::string error;
  ASSERT_TRUE(ModelFromProto(proto, &m, &error)) << error;
  EXPECT_EQ(m.num_joints(), kN);
  EXPECT_EQ(m.link_length.size(), static_cast<size_t>(kN + 1));
  EXPECT_EQ(m.actuators.size(), 2u);
  EXPECT_EQ(m.forces.size(), 1u);
  EXPECT_TRUE(m.has_surface());
  EXPECT_EQ(m.name, "rich");
}

TEST(ModelFromProto, AcceptsUniformRodWithEverythingOptionalLeftOut) {
  // No rest, actuators, forces, field, gravity or surface: all have defaults.
  const v1::Model proto = UniformRodProto(3);
  Model m;
  std::string error;
  ASSERT_TRUE(ModelFromProto(proto, &m, &error)) << error;
  EXPECT_EQ(m.num_joints(), 3);
  EXPECT_FALSE(m.has_surface());
  EXPECT_EQ(m.field, Vec3::Zero());
  EXPECT_EQ(m.gravity, Vec3::Zero());
  for (const Vec3& r : m.rest) EXPECT_EQ(r, Vec3::Zero());
}

TEST(ModelFromProto, AcceptsSingleJoint) {
  v1::Model proto = UniformRodProto(1);
  bool ok = false;
  const std::string error = Validate(proto, &ok);
  EXPECT_TRUE(ok) << error;
}

struct AcceptCase {
  std::string name;
  std::function<void(v1::Model*)> change;
};

class ModelAccepts : public ::testing::TestWithParam<AcceptCase> {};

TEST_P(ModelAccepts, Validates) {
  v1::Model proto = RichProto(kN);
  GetParam().change(&proto);
  bool ok = false;
  const std::string error = Validate(proto, &ok);
  EXPECT_TRUE(ok) << GetParam().name << ": " << error;
}

const std::vector<AcceptCase>& AcceptCases() {
  static const std::vector<AcceptCase> cases = {
      {"Link0LengthZero", [](v1::Model* m) { m->mutable_links(0)->set_length(0.0); }},
      {"Link0LengthZeroWithForceAtZero",
       [](v1::Model* m) {
         m->mutable_links(0)->set_length(0.0);
         m->mutable_forces(0)->set_link(0);
         m->mutable_forces(0)->set_distance(0.0);
       }},
      {"MassZero", [](v1::Model* m) { m->mutable_links(2)->set_mass(0.0); }},
      {"RestEmpty", [](v1::Model* m) { m->mutable_joints(1)->clear_rest(); }},
      {"ForceDistanceZero", [](v1::Model* m) { m->mutable_forces(0)->set_distance(0.0); }},
      {"ForceDistanceLinkLength",
       [](v1::Model* m) {
         m->mutable_forces(0)->set_distance(m->links(m->forces(0).link()).length());
       }},
      {"ActuatorOnLastLink", [](v1::Model* m) { m->mutable_actuators(0)->set_link(kN); }},
      {"ActuatorOnLink0", [](v1::Model* m) { m->mutable_actuators(0)->set_link(0); }},
      {"ForceOnLastLink",
       [](v1::Model* m) {
         m->mutable_forces(0)->set_link(kN);
         m->mutable_forces(0)->set_distance(m->links(kN).length());
       }},
      {"NoActuators", [](v1::Model* m) { m->clear_actuators(); }},
      {"NoForces", [](v1::Model* m) { m->clear_forces(); }},
      {"NoSurface", [](v1::Model* m) { m->clear_surface(); }},
      {"NoField", [](v1::Model* m) { m->clear_field(); }},
      {"NoGravity", [](v1::Model* m) { m->clear_gravity(); }},
      // Coil axes are columns: unit columns with non-unit rows are fine (non-orthogonal
      // coils are allowed: only unit axes are required).
      {"CoilAxesUnitColumnsNonUnitRows",
       [](v1::Model* m) {
         SetVec(m->mutable_actuators(0)->mutable_coil_axes(), {1, 1, 0, 0, 0, 0, 0, 0, 1});
       }},
      {"RotationWithinTolerance",
       [](v1::Model* m) {
         SetVec(m->mutable_base()->mutable_rotation(), {1 + 1e-13, 0, 0, 0, 1, 0, 0, 0, 1});
       }},
      {"PlaneNormalWithinTolerance",
       [](v1::Model* m) {
         SetVec(m->mutable_surface()->mutable_plane()->mutable_normal(), {0, 0, 1 + 1e-12});
         SetVec(m->mutable_surface()->mutable_plane()->mutable_axis(), {1, 0, 0});
       }},
      {"ZeroTurnsArea",
       [](v1::Model* m) { SetVec(m->mutable_actuators(0)->mutable_turns_area(), {0, 0, 0}); }},
  };
  return cases;
}

INSTANTIATE_TEST_SUITE_P(Rules, ModelAccepts, ::testing::ValuesIn(AcceptCases()),
                         [](const ::testing::TestParamInfo<AcceptCase>& p) {
                           return p.param.name;
                         });

// ---------------------------------------------------------------------------------------
// Every rule broken once.

struct RejectCase {
  std::string name;
  std::function<void(v1::Model*)> change;
  std::string field;  // the error must contain this
};

void PrintTo(const RejectCase& c, std::ostream* os) { *os << c.name; }
void PrintTo(const AcceptCase& c, std::ostream* os) { *os << c.name; }

class ModelRejects : public ::testing::TestWithParam<RejectCase> {};

TEST_P(ModelRejects, NamesTheField) {
  const RejectCase& c = GetParam();
  v1::Model proto = RichProto(kN);
  c.change(&proto);
  Model m;
  m.name = "untouched";
  std::string error;
  EXPECT_FALSE(ModelFromProto(proto, &m, &error)) << c.name;
  EXPECT_CONTAINS(error, c.field) << c.name;
  RecordProperty("error", error);
  EXPECT_EQ(m.name, "untouched") << "a rejected model must not be filled in";
}

const std::vector<RejectCase>& RejectCases() {
  static const std::vector<RejectCase> cases = {
      // n >= 1 joints, links == joints + 1.
      {"NoJoints",
       [](v1::Model* m) {
         m->clear_joints();
         m->clear_actuators();
         m->clear_forces();
         while (m->links_size() > 1) m->mutable_links()->RemoveLast();
       },
       "joints"},
      {"NoJointsNoLinks",
       [](v1::Model* m) {
         m->clear_joints();
         m->clear_links();
         m->clear_actuators();
         m->clear_forces();
       },
       "joints"},
      {"TooFewLinks",
       [](v1::Model* m) {
         m->mutable_links()->RemoveLast();
         m->clear_actuators();
         m->clear_forces();
       },
       "links"},
      {"TooManyLinks", [](v1::Model* m) { m->add_links()->set_length(0.01); }, "links"},
      {"LinksEqualJoints",
       [](v1::Model* m) {
         m->add_joints()->CopyFrom(m->joints(0));  // n+1 joints, n+1 links
       },
       "links"},
      // Lengths > 0 except link 0 (>= 0).
      {"LinkLengthZero", [](v1::Model* m) { m->mutable_links(2)->set_length(0.0); },
       "links[2].length"},
      {"LastLinkLengthZero", [](v1::Model* m) { m->mutable_links(kN)->set_length(0.0); },
       "links[6].length"},
      {"LinkLengthNegative", [](v1::Model* m) { m->mutable_links(1)->set_length(-0.01); },
       "links[1].length"},
      {"Link0LengthNegative", [](v1::Model* m) { m->mutable_links(0)->set_length(-1e-6); },
       "links[0].length"},
      // Masses >= 0.
      {"MassNegative", [](v1::Model* m) { m->mutable_links(3)->set_mass(-1e-4); },
       "links[3].mass"},
      {"Link0MassNegative", [](v1::Model* m) { m->mutable_links(0)->set_mass(-1e-4); },
       "links[0].mass"},
      // Stiffnesses > 0, exactly 3.
      {"StiffnessZero",
       [](v1::Model* m) { m->mutable_joints(1)->mutable_stiffness()->Set(0, 0.0); },
       "joints[1].stiffness[0]"},
      {"StiffnessTorsionZero",
       [](v1::Model* m) { m->mutable_joints(0)->mutable_stiffness()->Set(2, 0.0); },
       "joints[0].stiffness[2]"},
      {"StiffnessNegative",
       [](v1::Model* m) { m->mutable_joints(2)->mutable_stiffness()->Set(1, -1e-4); },
       "joints[2].stiffness[1]"},
      {"StiffnessMissing", [](v1::Model* m) { m->mutable_joints(3)->clear_stiffness(); },
       "joints[3].stiffness"},
      {"StiffnessTwoNumbers",
       [](v1::Model* m) { SetVec(m->mutable_joints(0)->mutable_stiffness(), {1e-4, 1e-4}); },
       "joints[0].stiffness"},
      {"StiffnessFourNumbers",
       [](v1::Model* m) {
         SetVec(m->mutable_joints(0)->mutable_stiffness(), {1e-4, 1e-4, 1e-4, 1e-4});
       },
       "joints[0].stiffness"},
      // rest: empty or exactly 3.
      {"RestTwoNumbers",
       [](v1::Model* m) { SetVec(m->mutable_joints(0)->mutable_rest(), {0, 0}); },
       "joints[0].rest"},
      {"RestFourNumbers",
       [](v1::Model* m) { SetVec(m->mutable_joints(4)->mutable_rest(), {0, 0, 0, 0}); },
       "joints[4].rest"},
      // base: present, position 3 numbers, rotation 9 numbers, orthonormal, det +1.
      {"BaseMissing", [](v1::Model* m) { m->clear_base(); }, "base"},
      {"BasePositionMissing", [](v1::Model* m) { m->mutable_base()->clear_position(); },
       "base.position"},
      {"BasePositionTwoNumbers",
       [](v1::Model* m) { SetVec(m->mutable_base()->mutable_position(), {0, 0}); },
       "base.position"},
      {"BasePositionFourNumbers",
       [](v1::Model* m) { SetVec(m->mutable_base()->mutable_position(), {0, 0, 0, 0}); },
       "base.position"},
      {"BaseRotationMissing", [](v1::Model* m) { m->mutable_base()->clear_rotation(); },
       "base.rotation"},
      {"BaseRotationEightNumbers",
       [](v1::Model* m) {
         SetVec(m->mutable_base()->mutable_rotation(), {1, 0, 0, 0, 1, 0, 0, 0});
       },
       "base.rotation"},
      {"BaseRotationTenNumbers",
       [](v1::Model* m) {
         SetVec(m->mutable_base()->mutable_rotation(), {1, 0, 0, 0, 1, 0, 0, 0, 1, 0});
       },
       "base.rotation"},
      {"BaseRotationScaled",
       [](v1::Model* m) {
         SetVec(m->mutable_base()->mutable_rotation(), {2, 0, 0, 0, 2, 0, 0, 0, 2});
       },
       "base.rotation"},
      {"BaseRotationZero",
       [](v1::Model* m) {
         SetVec(m->mutable_base()->mutable_rotation(), {0, 0, 0, 0, 0, 0, 0, 0, 0});
       },
       "base.rotation"},
      {"BaseRotationShear",
       [](v1::Model* m) {
         SetVec(m->mutable_base()->mutable_rotation(), {1, 0.1, 0, 0, 1, 0, 0, 0, 1});
       },
       "base.rotation"},
      {"BaseRotationOffByMicro",
       [](v1::Model* m) {
         SetVec(m->mutable_base()->mutable_rotation(), {1 + 1e-6, 0, 0, 0, 1, 0, 0, 0, 1});
       },
       "base.rotation"},
      {"BaseRotationReflection",
       [](v1::Model* m) {
         SetVec(m->mutable_base()->mutable_rotation(), {1, 0, 0, 0, 1, 0, 0, 0, -1});
       },
       "base.rotation"},
      {"BaseRotationPointReflection",
       [](v1::Model* m) {
         SetVec(m->mutable_base()->mutable_rotation(), {-1, 0, 0, 0, -1, 0, 0, 0, -1});
       },
       "base.rotation"},
      // Actuators: link in range, coil_axes 9 numbers with unit columns, turns_area 3.
      {"ActuatorLinkOutOfRange", [](v1::Model* m) { m->mutable_actuators(0)->set_link(kN + 1); },
       "actuators[0].link"},
      {"ActuatorLinkHuge", [](v1::Model* m) { m->mutable_actuators(1)->set_link(4000000000u); },
       "actuators[1].link"},
      {"CoilAxesMissing", [](v1::Model* m) { m->mutable_actuators(0)->clear_coil_axes(); },
       "actuators[0].coil_axes"},
      {"CoilAxesEightNumbers",
       [](v1::Model* m) {
         SetVec(m->mutable_actuators(0)->mutable_coil_axes(), {1, 0, 0, 0, 1, 0, 0, 0});
       },
       "actuators[0].coil_axes"},
      {"CoilAxesThreeNumbers",
       [](v1::Model* m) { SetVec(m->mutable_actuators(1)->mutable_coil_axes(), {1, 0, 0}); },
       "actuators[1].coil_axes"},
      {"CoilAxesScaledColumn",
       [](v1::Model* m) {
         SetVec(m->mutable_actuators(0)->mutable_coil_axes(), {2, 0, 0, 0, 1, 0, 0, 0, 1});
       },
       "actuators[0].coil_axes"},
      {"CoilAxesZeroColumn",
       [](v1::Model* m) {
         SetVec(m->mutable_actuators(1)->mutable_coil_axes(), {1, 0, 0, 0, 0, 0, 0, 0, 1});
       },
       "actuators[1].coil_axes"},
      // Unit rows but not unit columns: read row-major, column 0 is (1, 1, 0).
      {"CoilAxesUnitRowsNonUnitColumns",
       [](v1::Model* m) {
         SetVec(m->mutable_actuators(0)->mutable_coil_axes(), {1, 0, 0, 1, 0, 0, 0, 0, 1});
       },
       "actuators[0].coil_axes"},
      {"CoilAxesOffByMicro",
       [](v1::Model* m) {
         SetVec(m->mutable_actuators(0)->mutable_coil_axes(), {1, 0, 0, 0, 1, 0, 0, 0, 1 + 1e-6});
       },
       "actuators[0].coil_axes"},
      {"TurnsAreaMissing", [](v1::Model* m) { m->mutable_actuators(0)->clear_turns_area(); },
       "actuators[0].turns_area"},
      {"TurnsAreaTwoNumbers",
       [](v1::Model* m) { SetVec(m->mutable_actuators(1)->mutable_turns_area(), {1e-3, 1e-3}); },
       "actuators[1].turns_area"},
      // turns_area >= 0, each of the three (zero is accepted: ModelAccepts.ZeroTurnsArea).
      {"TurnsAreaNegative",
       [](v1::Model* m) { SetVec(m->mutable_actuators(1)->mutable_turns_area(), {1e-3, -1e-9, 1e-3}); },
       "actuators[1].turns_area[1]"},
      {"TurnsAreaNegativeLast",
       [](v1::Model* m) { SetVec(m->mutable_actuators(0)->mutable_turns_area(), {1e-3, 1e-3, -1e-3}); },
       "actuators[0].turns_area[2]"},
      // Point forces: link in range, distance within [0, length], force 3 numbers.
      {"ForceLinkOutOfRange", [](v1::Model* m) { m->mutable_forces(0)->set_link(kN + 1); },
       "forces[0].link"},
      {"ForceDistanceNegative", [](v1::Model* m) { m->mutable_forces(0)->set_distance(-1e-6); },
       "forces[0].distance"},
      {"ForceDistanceBeyondLink",
       [](v1::Model* m) {
         m->mutable_forces(0)->set_distance(m->links(m->forces(0).link()).length() * 1.01);
       },
       "forces[0].distance"},
      {"ForceDistanceOnZeroLengthLink0",
       [](v1::Model* m) {
         m->mutable_links(0)->set_length(0.0);
         m->mutable_forces(0)->set_link(0);
         m->mutable_forces(0)->set_distance(1e-4);
       },
       "forces[0].distance"},
      {"SecondForceDistanceBeyondLink",
       [](v1::Model* m) {
         auto* f = m->add_forces();
         f->set_link(1);
         f->set_distance(1.0);
         SetVec(f->mutable_force(), {0, 0, 0});
       },
       "forces[1].distance"},
      {"ForceVectorMissing", [](v1::Model* m) { m->mutable_forces(0)->clear_force(); },
       "forces[0].force"},
      {"ForceVectorTwoNumbers",
       [](v1::Model* m) { SetVec(m->mutable_forces(0)->mutable_force(), {0, 1}); },
       "forces[0].force"},
      // field, gravity: empty or exactly 3.
      {"FieldTwoNumbers", [](v1::Model* m) { SetVec(m->mutable_field(), {0, 3}); }, "field"},
      {"FieldFourNumbers", [](v1::Model* m) { SetVec(m->mutable_field(), {0, 3, 0, 0}); },
       "field"},
      {"GravityTwoNumbers", [](v1::Model* m) { SetVec(m->mutable_gravity(), {0, -9.81}); },
       "gravity"},
      {"GravityFourNumbers",
       [](v1::Model* m) { SetVec(m->mutable_gravity(), {0, 0, -9.81, 0}); }, "gravity"},
      // Surface: a plane when present; point 3; normal, axis unit and orthogonal.
      {"SurfaceWithoutPlane", [](v1::Model* m) { m->mutable_surface()->clear_plane(); },
       "surface must hold one shape"},
      {"PlanePointMissing",
       [](v1::Model* m) { m->mutable_surface()->mutable_plane()->clear_point(); },
       "surface.plane.point"},
      {"PlanePointTwoNumbers",
       [](v1::Model* m) {
         SetVec(m->mutable_surface()->mutable_plane()->mutable_point(), {0, 0});
       },
       "surface.plane.point"},
      {"PlaneNormalMissing",
       [](v1::Model* m) { m->mutable_surface()->mutable_plane()->clear_normal(); },
       "surface.plane.normal"},
      {"PlaneNormalNotUnit",
       [](v1::Model* m) {
         SetVec(m->mutable_surface()->mutable_plane()->mutable_normal(), {0, 0, 2});
       },
       "surface.plane.normal"},
      {"PlaneNormalZero",
       [](v1::Model* m) {
         SetVec(m->mutable_surface()->mutable_plane()->mutable_normal(), {0, 0, 0});
       },
       "surface.plane.normal"},
      {"PlaneNormalOffByMicro",
       [](v1::Model* m) {
         auto* pl = m->mutable_surface()->mutable_plane();
         SetVec(pl->mutable_normal(), {0, 0, 1 + 1e-6});
         SetVec(pl->mutable_axis(), {1, 0, 0});
       },
       "surface.plane.normal"},
      {"PlaneNormalFourNumbers",
       [](v1::Model* m) {
         SetVec(m->mutable_surface()->mutable_plane()->mutable_normal(), {0, 0, 1, 0});
       },
       "surface.plane.normal"},
      {"PlaneAxisMissing",
       [](v1::Model* m) { m->mutable_surface()->mutable_plane()->clear_axis(); },
       "surface.plane.axis"},
      {"PlaneAxisNotUnit",
       [](v1::Model* m) {
         SetVec(m->mutable_surface()->mutable_plane()->mutable_axis(), {0.5, 0, 0});
       },
       "surface.plane.axis"},
      {"PlaneAxisTwoNumbers",
       [](v1::Model* m) { SetVec(m->mutable_surface()->mutable_plane()->mutable_axis(), {1, 0}); },
       "surface.plane.axis"},
      {"PlaneAxisParallelToNormal",
       [](v1::Model* m) {
         auto* pl = m->mutable_surface()->mutable_plane();
         SetVec(pl->mutable_normal(), {0, 0, 1});
         SetVec(pl->mutable_axis(), {0, 0, 1});
       },
       "surface.plane.axis"},
      {"PlaneAxisNotOrthogonal",
       [](v1::Model* m) {
         auto* pl = m->mutable_surface()->mutable_plane();
         const double c = std::cos(1.0), s = std::sin(1.0);  // 57 degrees to the normal
         SetVec(pl->mutable_normal(), {0, 0, 1});
         SetVec(pl->mutable_axis(), {s, 0, c});
       },
       "surface.plane.axis"},
      {"PlaneAxisSlightlyNotOrthogonal",
       [](v1::Model* m) {
         auto* pl = m->mutable_surface()->mutable_plane();
         const double t = 1e-6;
         SetVec(pl->mutable_normal(), {0, 0, 1});
         SetVec(pl->mutable_axis(), {std::cos(t), 0, std::sin(t)});
       },
       "surface.plane.axis"},
  };
  return cases;
}

INSTANTIATE_TEST_SUITE_P(Rules, ModelRejects, ::testing::ValuesIn(RejectCases()),
                         [](const ::testing::TestParamInfo<RejectCase>& p) {
                           return p.param.name;
                         });

// ---------------------------------------------------------------------------------------
// NaN and +/-Infinity in every kind of number.

struct NonFiniteCase {
  std::string name;
  std::function<void(v1::Model*, double)> put;
  std::string field;
};

void PrintTo(const NonFiniteCase& c, std::ostream* os) { *os << c.name; }

const std::vector<NonFiniteCase>& NonFiniteCases() {
  static const std::vector<NonFiniteCase> cases = {
      {"BasePosition", [](v1::Model* m, double x) { m->mutable_base()->mutable_position()->Set(1, x); },
       "base.position"},
      {"BaseRotation", [](v1::Model* m, double x) { m->mutable_base()->mutable_rotation()->Set(4, x); },
       "base.rotation"},
      {"LinkLength", [](v1::Model* m, double x) { m->mutable_links(2)->set_length(x); },
       "links[2].length"},
      {"Link0Length", [](v1::Model* m, double x) { m->mutable_links(0)->set_length(x); },
       "links[0].length"},
      {"LinkMass", [](v1::Model* m, double x) { m->mutable_links(4)->set_mass(x); },
       "links[4].mass"},
      {"Stiffness",
       [](v1::Model* m, double x) { m->mutable_joints(1)->mutable_stiffness()->Set(0, x); },
       "joints[1].stiffness"},
      {"Rest", [](v1::Model* m, double x) { m->mutable_joints(0)->mutable_rest()->Set(2, x); },
       "joints[0].rest"},
      {"CoilAxes",
       [](v1::Model* m, double x) { m->mutable_actuators(0)->mutable_coil_axes()->Set(4, x); },
       "actuators[0].coil_axes"},
      {"TurnsArea",
       [](v1::Model* m, double x) { m->mutable_actuators(1)->mutable_turns_area()->Set(1, x); },
       "actuators[1].turns_area"},
      {"ForceVector",
       [](v1::Model* m, double x) { m->mutable_forces(0)->mutable_force()->Set(0, x); },
       "forces[0].force"},
      {"ForceDistance", [](v1::Model* m, double x) { m->mutable_forces(0)->set_distance(x); },
       "forces[0].distance"},
      {"Field", [](v1::Model* m, double x) { m->mutable_field()->Set(1, x); }, "field"},
      {"Gravity", [](v1::Model* m, double x) { m->mutable_gravity()->Set(2, x); }, "gravity"},
      {"PlanePoint",
       [](v1::Model* m, double x) {
         m->mutable_surface()->mutable_plane()->mutable_point()->Set(0, x);
       },
       "surface.plane.point"},
      {"PlaneNormal",
       [](v1::Model* m, double x) {
         m->mutable_surface()->mutable_plane()->mutable_normal()->Set(1, x);
       },
       "surface.plane.normal"},
      {"PlaneAxis",
       [](v1::Model* m, double x) {
         m->mutable_surface()->mutable_plane()->mutable_axis()->Set(0, x);
       },
       "surface.plane.axis"},
  };
  return cases;
}

struct NonFiniteValue {
  std::string name;
  double value;
};

const std::vector<NonFiniteValue>& NonFiniteValues() {
  static const std::vector<NonFiniteValue> values = {
      {"NaN", std::numeric_limits<double>::quiet_NaN()},
      {"PlusInf", std::numeric_limits<double>::infinity()},
      {"MinusInf", -std::numeric_limits<double>::infinity()},
  };
  return values;
}

class ModelRejectsNonFinite
    : public ::testing::TestWithParam<std::tuple<NonFiniteCase, NonFiniteValue>> {};

TEST_P(ModelRejectsNonFinite, NamesTheField) {
  const NonFiniteCase& c = std::get<0>(GetParam());
  const NonFiniteValue& v = std::get<1>(GetParam());
  v1::Model proto = RichProto(kN);
  c.put(&proto, v.value);
  bool ok = true;
  const std::string error = Validate(proto, &ok);
  EXPECT_FALSE(ok) << c.name << " = " << v.name;
  EXPECT_CONTAINS(error, c.field) << c.name << " = " << v.name;
  RecordProperty("error", error);
}

INSTANTIATE_TEST_SUITE_P(
    EveryKindOfNumber, ModelRejectsNonFinite,
    ::testing::Combine(::testing::ValuesIn(NonFiniteCases()), ::testing::ValuesIn(NonFiniteValues())),
    [](const ::testing::TestParamInfo<std::tuple<NonFiniteCase, NonFiniteValue>>& p) {
      return std::get<0>(p.param).name + "_" + std::get<1>(p.param).name;
    });

// ---------------------------------------------------------------------------------------
// ParseModelJson: documents that are not a Model at all.

struct BadJsonCase {
  std::string name;
  std::string json;
};

void PrintTo(const BadJsonCase& c, std::ostream* os) { *os << c.name; }

class ParseModelJsonRejects : public ::testing::TestWithParam<BadJsonCase> {};

TEST_P(ParseModelJsonRejects, WithAnError) {
  v1::Model proto;
  proto.set_name("untouched");
  Model m;
  std::string error;
  EXPECT_FALSE(ParseModelJson(GetParam().json, &proto, &m, &error)) << GetParam().name;
  EXPECT_FALSE(error.empty()) << GetParam().name;
  RecordProperty("error", error);
}

INSTANTIATE_TEST_SUITE_P(
    Documents, ParseModelJsonRejects,
    ::testing::Values(BadJsonCase{"Empty", ""}, BadJsonCase{"Whitespace", "  \n\t \r\n "},
                      BadJsonCase{"NotJson", "not json"}, BadJsonCase{"OpenBrace", "{"},
                      BadJsonCase{"UnknownField", R"({"nmae": "x"})"},
                      BadJsonCase{"WrongTypeLinks", R"({"links": "abc"})"},
                      BadJsonCase{"WrongTypeLength", R"({"links": [{"length": "abc"}]})"},
                      BadJsonCase{"Array", "[]"}, BadJsonCase{"Null", "null"},
                      BadJsonCase{"EmptyObject", "{}"}),
    [](const ::testing::TestParamInfo<BadJsonCase>& p) { return p.param.name; });

TEST(ParseModelJson, UnknownFieldIsNamed) {
  v1::Model proto;
  Model m;
  std::string error;
  EXPECT_FALSE(ParseModelJson(R"({"nmae": "x"})", &proto, &m, &error));
  EXPECT_CONTAINS(error, "nmae");
}

TEST(ParseModelJson, EmptyObjectNamesTheMissingBase) {
  v1::Model proto;
  Model m;
  std::string error;
  EXPECT_FALSE(ParseModelJson("{}", &proto, &m, &error));
  EXPECT_CONTAINS(error, "base");
}

// The JSON text of RichProto with one number replaced by a JSON token: `sentinel` is set in
// the proto by `put`, printed, and replaced textually.
std::string RichJsonWith(const std::function<void(v1::Model*, double)>& put,
                         const std::string& token) {
  constexpr double kSentinel = 98765.4321;
  v1::Model proto = RichProto(kN);
  put(&proto, kSentinel);
  std::string json = proto::PrintJson(proto);
  const std::string needle = "98765.4321";
  const size_t at = json.find(needle);
  EXPECT_NE(at, std::string::npos) << json;
  if (at != std::string::npos) json.replace(at, needle.size(), token);
  EXPECT_EQ(json.find(needle), std::string::npos) << "sentinel appears twice";
  return json;
}

TEST(ParseModelJson, RoundTripOfRichModelIsAccepted) {
  // Printed and parsed back: the same message, field by field, and the same model as the
  // one validated from the original message.
  const v1::Model original = RichProto(kN);
  v1::Model proto;
  Model m, expected;
  std::string error;
  ASSERT_TRUE(ParseModelJson(proto::PrintJson(original), &proto, &m, &error)) << error;
  EXPECT_TRUE(google::protobuf::util::MessageDifferencer::Equals(proto, original))
      << proto.DebugString() << "\nis not\n" << original.DebugString();
  ASSERT_TRUE(ModelFromProto(original, &expected, &error)) << error;
  EXPECT_EQ(m.num_joints(), kN);
  EXPECT_EQ(m.link_length, expected.link_length);
  EXPECT_EQ(m.link_mass, expected.link_mass);
  for (int i = 0; i < kN; ++i) {
    EXPECT_EQ(m.stiffness[i], expected.stiffness[i]);
    EXPECT_EQ(m.rest[i], expected.rest[i]);
  }
  ASSERT_EQ(m.actuators.size(), expected.actuators.size());
  for (size_t k = 0; k < m.actuators.size(); ++k) {
    EXPECT_EQ(m.actuators[k].link, expected.actuators[k].link);
    EXPECT_EQ(m.actuators[k].moment_map, expected.actuators[k].moment_map);
  }
  EXPECT_EQ(m.field, expected.field);
  EXPECT_EQ(m.gravity, expected.gravity);
  EXPECT_EQ(m.R_base, expected.R_base);
  ASSERT_TRUE(m.chart && expected.chart);
  EXPECT_EQ(m.chart->normal, expected.chart->normal);
  EXPECT_EQ(m.chart->origin, expected.chart->origin);
  EXPECT_EQ(m.chart->e1, expected.chart->e1);
}

TEST(ParseModelJson, NaNStringLengthIsRejectedByValidation) {
  const std::string json =
      RichJsonWith([](v1::Model* m, double x) { m->mutable_links(2)->set_length(x); }, "\"NaN\"");
  ASSERT_CONTAINS(json, "\"length\": \"NaN\"");
  v1::Model proto;
  Model m;
  std::string error;
  EXPECT_FALSE(ParseModelJson(json, &proto, &m, &error));
  EXPECT_CONTAINS(error, "links[2].length");
}

struct JsonNonFiniteToken {
  std::string name;
  std::string token;
};

class ParseModelJsonRejectsNonFinite
    : public ::testing::TestWithParam<std::tuple<NonFiniteCase, JsonNonFiniteToken>> {};

TEST_P(ParseModelJsonRejectsNonFinite, NamesTheField) {
  const NonFiniteCase& c = std::get<0>(GetParam());
  const JsonNonFiniteToken& t = std::get<1>(GetParam());
  const std::string json = RichJsonWith(c.put, t.token);
  v1::Model proto;
  Model m;
  std::string error;
  EXPECT_FALSE(ParseModelJson(json, &proto, &m, &error)) << c.name << " = " << t.token;
  EXPECT_CONTAINS(error, c.field) << c.name << " = " << t.token;
  RecordProperty("error", error);
}

INSTANTIATE_TEST_SUITE_P(
    JsonStrings, ParseModelJsonRejectsNonFinite,
    ::testing::Combine(::testing::ValuesIn(NonFiniteCases()),
                       ::testing::Values(JsonNonFiniteToken{"NaN", "\"NaN\""},
                                         JsonNonFiniteToken{"PlusInf", "\"Infinity\""},
                                         JsonNonFiniteToken{"MinusInf", "\"-Infinity\""})),
    [](const ::testing::TestParamInfo<std::tuple<NonFiniteCase, JsonNonFiniteToken>>& p) {
      return std::get<0>(p.param).name + "_" + std::get<1>(p.param).name;
    });

TEST(ParseModelJson, SurfaceWithoutPlaneIsRejected) {
  v1::Model rich = RichProto(kN);
  rich.clear_surface();
  std::string json = proto::PrintJson(rich, /*pretty=*/false);
  ASSERT_EQ(json.back(), '}');
  json.insert(json.size() - 1, ",\"surface\":{}");
  v1::Model proto;
  Model m;
  std::string error;
  EXPECT_FALSE(ParseModelJson(json, &proto, &m, &error)) << json;
  EXPECT_CONTAINS(error, "surface must hold one shape");
}

TEST(ParseModelJson, NegativeLinkInFileIsNamed) {
  const std::string json =
      RichJsonWith([](v1::Model* m, double x) { m->mutable_links(1)->set_length(x); }, "-0.01");
  v1::Model proto;
  Model m;
  std::string error;
  EXPECT_FALSE(ParseModelJson(json, &proto, &m, &error));
  EXPECT_CONTAINS(error, "links[1].length");
}

// ---------------------------------------------------------------------------------------
// The bundled model, LoadModel.

TEST(BundledModel, PaperCatheterParsesAndValidates) {
  const std::string json = BundledModelJson("paper-catheter");
  ASSERT_FALSE(json.empty());
  v1::Model proto;
  Model m;
  std::string error;
  ASSERT_TRUE(ParseModelJson(json, &proto, &m, &error)) << error;
  EXPECT_EQ(proto.name(), "paper-catheter");
  EXPECT_EQ(m.num_joints(), 9);
  EXPECT_EQ(m.num_dofs(), 27);
  EXPECT_EQ(m.num_currents(), 6);
  EXPECT_TRUE(m.has_surface());
  EXPECT_EQ(m.link_length[0], 0.0);  // a joint at the base
}

TEST(BundledModel, UnknownNameIsEmpty) { EXPECT_TRUE(BundledModelJson("no-such-model").empty()); }

TEST(LoadModel, BundledName) {
  v1::Model proto;
  Model m;
  std::string error;
  ASSERT_TRUE(LoadModel("paper-catheter", &proto, &m, &error)) << error;
  EXPECT_EQ(m.num_joints(), 9);
}

TEST(LoadModel, MissingPathNamesThePath) {
  const std::string path = "/nonexistent-cathplan-dir/no-such-model-4711.json";
  v1::Model proto;
  Model m;
  std::string error;
  EXPECT_FALSE(LoadModel(path, &proto, &m, &error));
  EXPECT_CONTAINS(error, path);
}

class LoadModelFile : public ::testing::Test {
 protected:
  void SetUp() override {
    path_ = ::testing::TempDir() + "cathplan_model_io_test_" +
            std::to_string(reinterpret_cast<uintptr_t>(this)) + ".json";
  }
  void TearDown() override { std::remove(path_.c_str()); }
  void Write(const std::string& text) {
    std::ofstream out(path_, std::ios::binary);
    out << text;
  }
  std::string path_;
};

TEST_F(LoadModelFile, ValidFile) {
  Write(proto::PrintJson(RichProto(kN)));
  v1::Model proto;
  Model m;
  std::string error;
  ASSERT_TRUE(LoadModel(path_, &proto, &m, &error)) << error;
  EXPECT_EQ(proto.name(), "rich");
}

TEST_F(LoadModelFile, BrokenFileNamesPathAndField) {
  Write(RichJsonWith([](v1::Model* m, double x) { m->mutable_links(1)->set_length(x); }, "-1"));
  v1::Model proto;
  Model m;
  std::string error;
  EXPECT_FALSE(LoadModel(path_, &proto, &m, &error));
  EXPECT_CONTAINS(error, path_);
  EXPECT_CONTAINS(error, "links[1].length");
}

TEST_F(LoadModelFile, EmptyFileIsRejected) {
  Write("");
  v1::Model proto;
  Model m;
  std::string error;
  EXPECT_FALSE(LoadModel(path_, &proto, &m, &error));
  EXPECT_CONTAINS(error, path_);
}

}  // namespace
}  // namespace cathplan
