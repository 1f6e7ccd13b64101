#include "model/model_io.h"

#include <cmath>
#include <fstream>
#include <sstream>

#include "model/bundled_models.h"
#include "proto/json.h"

namespace cathplan {
namespace {

constexpr double kUnitTolerance = 1e-9;  // model.md: rotations, unit vectors, orthogonality

using Repeated = google::protobuf::RepeatedField<double>;

std::string Index(const std::string& list, int i) {
  return list + "[" + std::to_string(i) + "]";
}

bool Fail(std::string* error, const std::string& what) {
  *error = what;
  return false;
}

bool CheckFinite(double value, const std::string& field, std::string* error) {
  if (std::isfinite(value)) return true;
  return Fail(error, field + " must be a finite number");
}

Vec3 ToVec3(const Repeated& v) { return {v[0], v[1], v[2]}; }

Mat3 ToMat3RowMajor(const Repeated& v) {
  Mat3 m;
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) m(r, c) = v[3 * r + c];
  return m;
}

// An optional vector: empty reads as zero.
bool OptionalVec3(const Repeated& v, const std::string& field, Vec3* out, std::string* error) {
  if (v.empty()) {
    out->setZero();
    return true;
  }
  if (!CheckVector(v, 3, field, error)) return false;
  *out = ToVec3(v);
  return true;
}

bool UnitVector(const Repeated& v, const std::string& field, Vec3* out, std::string* error) {
  if (!CheckVector(v, 3, field, error)) return false;
  *out = ToVec3(v);
  if (std::abs(out->norm() - 1.0) > kUnitTolerance) {
    return Fail(error, field + " must be a unit vector (its norm is " +
                           std::to_string(out->norm()) + ")");
  }
  return true;
}

}  // namespace

bool CheckVector(const Repeated& values, int size, const std::string& field, std::string* error) {
  if (values.size() != size) {
    return Fail(error, field + " must have exactly " + std::to_string(size) + " numbers (it has " +
                           std::to_string(values.size()) + ")");
  }
  for (int i = 0; i < size; ++i) {
    if (!CheckFinite(values[i], Index(field, i), error)) return false;
  }
  return true;
}

bool ModelFromProto(const v1::Model& proto, Model* model, std::string* error) {
  Model m;
  m.name = proto.name();

  // Base.
  if (!proto.has_base()) return Fail(error, "base is required");
  if (!CheckVector(proto.base().position(), 3, "base.position", error)) return false;
  if (!CheckVector(proto.base().rotation(), 9, "base.rotation", error)) return false;
  m.p_base = ToVec3(proto.base().position());
  m.R_base = ToMat3RowMajor(proto.base().rotation());
  const double orth = (m.R_base.transpose() * m.R_base - Mat3::Identity()).cwiseAbs().maxCoeff();
  if (orth > kUnitTolerance) {
    return Fail(error, "base.rotation must be orthonormal (R^T R - I is off by " +
                           std::to_string(orth) + ")");
  }
  if (std::abs(m.R_base.determinant() - 1.0) > kUnitTolerance) {
    return Fail(error, "base.rotation must have determinant +1 (a rotation, not a reflection)");
  }

  // Links and joints.
  const int num_links = proto.links_size();
  const int n = proto.joints_size();
  if (n < 1) return Fail(error, "joints must have at least 1 entry");
  if (num_links != n + 1) {
    return Fail(error, "links must have joints + 1 = " + std::to_string(n + 1) +
                           " entries (it has " + std::to_string(num_links) + ")");
  }
  for (int j = 0; j < num_links; ++j) {
    const v1::Link& link = proto.links(j);
    const std::string f = Index("links", j);
    if (!CheckFinite(link.length(), f + ".length", error)) return false;
    if (!CheckFinite(link.mass(), f + ".mass", error)) return false;
    if (j == 0 ? link.length() < 0.0 : link.length() <= 0.0) {
      return Fail(error, f + ".length must be " + (j == 0 ? ">= 0" : "> 0"));
    }
    if (link.mass() < 0.0) return Fail(error, f + ".mass must be >= 0");
    m.link_length.push_back(link.length());
    m.link_mass.push_back(link.mass());
  }
  for (int i = 0; i < n; ++i) {
    const v1::Joint& joint = proto.joints(i);
    const std::string f = Index("joints", i);
    if (!CheckVector(joint.stiffness(), 3, f + ".stiffness", error)) return false;
    for (int c = 0; c < 3; ++c) {
      if (joint.stiffness(c) <= 0.0) {
        return Fail(error, Index(f + ".stiffness", c) + " must be > 0");
      }
    }
    Vec3 rest;
    if (!OptionalVec3(joint.rest(), f + ".rest", &rest, error)) return false;
    m.stiffness.push_back(ToVec3(joint.stiffness()));
    m.rest.push_back(rest);
  }

  // Actuators.
  for (int k = 0; k < proto.actuators_size(); ++k) {
    const v1::Actuator& a = proto.actuators(k);
    const std::string f = Index("actuators", k);
    if (a.link() > static_cast<uint32_t>(n)) {
      return Fail(error, f + ".link must name a link 0.." + std::to_string(n));
    }
    if (!CheckVector(a.coil_axes(), 9, f + ".coil_axes", error)) return false;
    if (!CheckVector(a.turns_area(), 3, f + ".turns_area", error)) return false;
    Actuator act;
    act.link = static_cast<int>(a.link());
    act.coil_axes = ToMat3RowMajor(a.coil_axes());
    for (int c = 0; c < 3; ++c) {
      const double norm = act.coil_axes.col(c).norm();
      if (std::abs(norm - 1.0) > kUnitTolerance) {
        return Fail(error, f + ".coil_axes column " + std::to_string(c) +
                               " must be a unit vector (its norm is " + std::to_string(norm) +
                               ")");
      }
      if (a.turns_area(c) < 0.0) return Fail(error, Index(f + ".turns_area", c) + " must be >= 0");
    }
    act.turns_area = ToVec3(a.turns_area());
    act.moment_map = act.coil_axes * act.turns_area.asDiagonal();
    m.actuators.push_back(act);
  }

  // Point forces.
  for (int k = 0; k < proto.forces_size(); ++k) {
    const v1::PointForce& pf = proto.forces(k);
    const std::string f = Index("forces", k);
    if (pf.link() > static_cast<uint32_t>(n)) {
      return Fail(error, f + ".link must name a link 0.." + std::to_string(n));
    }
    if (!CheckFinite(pf.distance(), f + ".distance", error)) return false;
    const double l = m.link_length[pf.link()];
    if (pf.distance() < 0.0 || pf.distance() > l) {
      return Fail(error, f + ".distance must lie within its link, 0 to " + std::to_string(l) +
                             " m");
    }
    if (!CheckVector(pf.force(), 3, f + ".force", error)) return false;
    m.forces.push_back({static_cast<int>(pf.link()), pf.distance(), ToVec3(pf.force())});
  }

  if (!OptionalVec3(proto.field(), "field", &m.field, error)) return false;
  if (!OptionalVec3(proto.gravity(), "gravity", &m.gravity, error)) return false;

  // Surface.
  if (proto.has_surface()) {
    if (!proto.surface().has_plane()) return Fail(error, "surface.plane is required when surface is given");
    const v1::Plane& pl = proto.surface().plane();
    Plane plane;
    if (!CheckVector(pl.point(), 3, "surface.plane.point", error)) return false;
    plane.point = ToVec3(pl.point());
    if (!UnitVector(pl.normal(), "surface.plane.normal", &plane.normal, error)) return false;
    if (!UnitVector(pl.axis(), "surface.plane.axis", &plane.e1, error)) return false;
    if (std::abs(plane.normal.dot(plane.e1)) > kUnitTolerance) {
      return Fail(error, "surface.plane.axis must be orthogonal to surface.plane.normal");
    }
    plane.e2 = plane.normal.cross(plane.e1);
    m.plane = plane;
  }

  *model = std::move(m);
  return true;
}

bool ParseModelJson(const std::string& json, v1::Model* proto, Model* model, std::string* error) {
  v1::Model parsed;
  if (!proto::ParseJson(json, &parsed, error)) return false;
  if (!ModelFromProto(parsed, model, error)) return false;
  if (proto) *proto = std::move(parsed);
  return true;
}

std::string BundledModelJson(const std::string& name) {
  for (const BundledModel& b : BundledModels()) {
    if (name == b.name) return b.json;
  }
  return {};
}

bool LoadModel(const std::string& path_or_name, v1::Model* proto, Model* model,
               std::string* error) {
  std::ifstream in(path_or_name, std::ios::binary);
  std::string text;
  if (in) {
    std::ostringstream ss;
    ss << in.rdbuf();
    text = ss.str();
  } else {
    text = BundledModelJson(path_or_name);
    if (text.empty()) {
      std::string names;
      for (const BundledModel& b : BundledModels()) names += std::string(names.empty() ? "" : ", ") + b.name;
      return Fail(error, "cannot read model file '" + path_or_name +
                             "' (and it is not a bundled model: " + names + ")");
    }
  }
  std::string why;
  if (!ParseModelJson(text, proto, model, &why)) return Fail(error, path_or_name + ": " + why);
  return true;
}

}  // namespace cathplan
