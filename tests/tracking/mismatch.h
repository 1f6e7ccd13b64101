// Catheters that are not their model: perturbations of a model (the plant of a tracking
// test) of the kinds the paper names (§ V): the surface's distance and slope, the
// stiffness, the initial deflection; and a rigid shift whose offset is known exactly.
#pragma once

#include <cmath>

#include "tests/fixtures.h"

namespace cathplan::testing {

inline Vec3 Get3(const google::protobuf::RepeatedField<double>& f) { return {f[0], f[1], f[2]}; }
inline void Set3(google::protobuf::RepeatedField<double>* f, const Vec3& v) { SetVec(f, {v.x(), v.y(), v.z()}); }

/// The plane moved by `offset` (m) along its free normal (towards the catheter when > 0)
/// and tilted by `angle` (rad) about the in-plane axis e1 through `pivot`.
inline void MovePlane(v1::Model* m, double offset, double angle, const Vec3& pivot) {
  auto* pl = m->mutable_surface()->mutable_plane();
  const Vec3 n = Get3(pl->normal()).normalized(), e1 = Get3(pl->axis()).normalized();
  const Mat3 R = Eigen::AngleAxisd(angle, e1).toRotationMatrix();
  const Vec3 q = pivot - n.dot(pivot - Get3(pl->point())) * n;  // the pivot on the plane
  Set3(pl->mutable_point(), q + offset * (R * n));
  Set3(pl->mutable_normal(), R * n);
  Set3(pl->mutable_axis(), R * e1);
}

inline void ScaleStiffness(v1::Model* m, double scale) {
  for (auto& j : *m->mutable_joints()) {
    for (auto& k : *j.mutable_stiffness()) k *= scale;
  }
}

/// A constant-curvature rest shape: every joint's rest rotation `per_joint` (rad).
inline void RestDeflection(v1::Model* m, const Vec3& per_joint) {
  for (auto& j : *m->mutable_joints()) Set3(j.mutable_rest(), per_joint);
}

/// The base and the plane translated by t (m): with t in the plane the plant is the model
/// moved rigidly, so its tip's chart coordinates are the model's plus [e1 e2]^T t exactly.
inline void TranslateRigidly(v1::Model* m, const Vec3& t) {
  auto* base = m->mutable_base();
  if (base->position_size() == 0) SetVec(base->mutable_position(), {0, 0, 0});
  Set3(base->mutable_position(), Get3(base->position()) + t);
  auto* pl = m->mutable_surface()->mutable_plane();
  Set3(pl->mutable_point(), Get3(pl->point()) + t);
}

}  // namespace cathplan::testing
