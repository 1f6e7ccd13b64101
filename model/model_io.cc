#include "model/model_io.h"

#include <cmath>
#include <fstream>
#include <sstream>

#include "model/bundled_models.h"
#include "model/mesh_surface.h"
#include "model/posed_surface.h"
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

// The flow (README § Contact stability): zeros read as blood's defaults.
bool FlowFromProto(const v1::Flow& p, Flow* flow, std::string* error) {
  if (!OptionalVec3(p.velocity(), "flow.velocity", &flow->velocity, error)) return false;
  const struct {
    double value;
    const char* name;
    double fallback;
    double* out;
  } scalars[] = {{p.density(), "flow.density", 1060.0, &flow->density},
                 {p.drag_coefficient(), "flow.drag_coefficient", 1.2, &flow->drag_coefficient},
                 {p.diameter(), "flow.diameter", 0.0, &flow->diameter}};
  for (const auto& s : scalars) {
    if (!CheckFinite(s.value, s.name, error)) return false;
    if (s.value < 0.0) return Fail(error, std::string(s.name) + " must be >= 0");
    *s.out = s.value == 0.0 ? s.fallback : s.value;
  }
  if (!flow->velocity.isZero(0.0) && flow->diameter <= 0.0) {
    return Fail(error, "flow.diameter must be > 0 (the catheter's outer diameter, m) when flow.velocity is not zero");
  }
  return true;
}

bool Rotation(const Repeated& v, const std::string& field, Mat3* out, std::string* error) {
  if (!CheckVector(v, 9, field, error)) return false;
  *out = ToMat3RowMajor(v);
  const double orth = (out->transpose() * *out - Mat3::Identity()).cwiseAbs().maxCoeff();
  if (orth > kUnitTolerance) {
    return Fail(error, field + " must be orthonormal (R^T R - I is off by " +
                           std::to_string(orth) + ")");
  }
  if (std::abs(out->determinant() - 1.0) > kUnitTolerance) {
    return Fail(error, field + " must have determinant +1 (a rotation, not a reflection)");
  }
  return true;
}

bool Positive(double value, const std::string& field, std::string* error) {
  if (!CheckFinite(value, field, error)) return false;
  if (!(value > 0.0)) return Fail(error, field + " must be > 0");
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

namespace {

// The shape of surface `s` (contact.md § One surface, any shape); a plane also gives the
// default chart.
bool ShapeFromProto(const v1::Surface& s, const ModelSource& source, Model* m,
                    std::optional<SurfaceChart>* plane_chart, std::string* error) {
  const bool inside = s.inside();
  switch (s.shape_case()) {
    case v1::Surface::kPlane: {
      const v1::Plane& pl = s.plane();
      SurfaceChart chart;
      if (inside) {
        return Fail(error, "surface.inside must be absent or false for a plane (its normal "
                           "says which side is free)");
      }
      if (!CheckVector(pl.point(), 3, "surface.plane.point", error)) return false;
      chart.origin = ToVec3(pl.point());
      if (!UnitVector(pl.normal(), "surface.plane.normal", &chart.normal, error)) return false;
      if (!UnitVector(pl.axis(), "surface.plane.axis", &chart.e1, error)) return false;
      if (std::abs(chart.normal.dot(chart.e1)) > kUnitTolerance) {
        return Fail(error, "surface.plane.axis must be orthogonal to surface.plane.normal");
      }
      chart.e2 = chart.normal.cross(chart.e1);
      m->surface = MakePlane(chart.origin, chart.normal);
      *plane_chart = chart;
      return true;
    }
    case v1::Surface::kSphere: {
      const v1::Sphere& sp = s.sphere();
      if (!CheckVector(sp.center(), 3, "surface.sphere.center", error)) return false;
      if (!Positive(sp.radius(), "surface.sphere.radius", error)) return false;
      m->surface = MakeSphere(ToVec3(sp.center()), sp.radius(), inside);
      return true;
    }
    case v1::Surface::kEllipsoid: {
      const v1::Ellipsoid& e = s.ellipsoid();
      Mat3 R;
      if (!CheckVector(e.center(), 3, "surface.ellipsoid.center", error)) return false;
      if (!Rotation(e.rotation(), "surface.ellipsoid.rotation", &R, error)) return false;
      if (!CheckVector(e.radii(), 3, "surface.ellipsoid.radii", error)) return false;
      for (int c = 0; c < 3; ++c) {
        if (!Positive(e.radii(c), Index("surface.ellipsoid.radii", c), error)) return false;
      }
      m->surface = MakeEllipsoid(ToVec3(e.center()), R, ToVec3(e.radii()), inside);
      return true;
    }
    case v1::Surface::kCylinder: {
      const v1::Cylinder& c = s.cylinder();
      Vec3 dir;
      if (!CheckVector(c.point(), 3, "surface.cylinder.point", error)) return false;
      if (!UnitVector(c.direction(), "surface.cylinder.direction", &dir, error)) return false;
      if (!Positive(c.radius(), "surface.cylinder.radius", error)) return false;
      m->surface = MakeCylinder(ToVec3(c.point()), dir, c.radius(), inside);
      return true;
    }
    case v1::Surface::kMesh: {
      std::unique_ptr<Surface> mesh;
      MeshSurfaceOptions options;
      options.max_triangles = source.max_mesh_triangles;
      if (!MakeMeshSurface(s.mesh(), inside, source.allow_files, source.base_dir, options, &mesh,
                           error)) {
        return false;
      }
      m->surface = std::move(mesh);
      // Its pose (model/posed_surface.h), when given.
      if (s.mesh().position_size() > 0 || s.mesh().rotation_size() > 0) {
        Vec3 position = Vec3::Zero();
        Mat3 R = Mat3::Identity();
        if (s.mesh().position_size() > 0 &&
            !CheckVector(s.mesh().position(), 3, "surface.mesh.position", error)) {
          return false;
        }
        if (s.mesh().position_size() > 0) position = ToVec3(s.mesh().position());
        if (s.mesh().rotation_size() > 0 &&
            !Rotation(s.mesh().rotation(), "surface.mesh.rotation", &R, error)) {
          return false;
        }
        m->surface = MakePosedSurface(m->surface, R, position);
      }
      return true;
    }
    case v1::Surface::SHAPE_NOT_SET:
      break;
  }
  return Fail(error, "surface must hold one shape: plane, sphere, ellipsoid, cylinder or mesh");
}

// Contact points (contact.md § Which points touch): the tip first, then with "body" every
// joint p_2 .. p_n and `link_samples` points evenly inside every link 1..n. Points on link 0
// (joint 1 among them) are clamped: they must lie strictly on the free side.
bool ContactsFromProto(const v1::Surface& s, Model* m, std::string* error) {
  const int n = m->num_joints();
  if (s.contacts().empty() || s.contacts() == "tip") {
    m->contact_mode = ContactMode::kTip;
  } else if (s.contacts() == "body") {
    m->contact_mode = ContactMode::kBody;
  } else {
    return Fail(error, "surface.contacts must be \"tip\" or \"body\" (it is \"" +
                           s.contacts().substr(0, 32) + "\")");
  }
  if (s.link_samples() > 0 && m->contact_mode != ContactMode::kBody) {
    return Fail(error, "surface.link_samples needs surface.contacts: \"body\"");
  }
  constexpr uint32_t kMaxLinkSamples = 64;
  if (s.link_samples() > kMaxLinkSamples) {
    return Fail(error, "surface.link_samples must be at most " + std::to_string(kMaxLinkSamples));
  }
  m->link_samples = static_cast<int>(s.link_samples());
  m->contacts.clear();
  m->contacts.push_back({n, m->link_length[n], "tip"});
  if (m->contact_mode == ContactMode::kBody) {
    for (int i = 2; i <= n; ++i) m->contacts.push_back({i, 0.0, "joint " + std::to_string(i)});
    for (int j = 1; j <= n; ++j) {
      for (int k = 1; k <= m->link_samples; ++k) {
        const double f = static_cast<double>(k) / (m->link_samples + 1);
        char name[64];
        std::snprintf(name, sizeof name, "link %d @ %.4g", j, f);
        m->contacts.push_back({j, f * m->link_length[j], name});
      }
    }
  }
  // The clamped points: joint 1 (and the base) cannot move. Only the body touches: with
  // the tip alone (the paper) where the base sits does not matter, as in model.md.
  const Vec3 p1 = m->p_base + m->R_base.col(2) * m->link_length[0];
  if (m->contact_mode == ContactMode::kBody &&
      (m->surface->Value(p1) > 0.0 || m->surface->Value(m->p_base) > 0.0)) {
    return Fail(error, "the clamped link 0 lies on the wrong side of the surface (the base and "
                       "joint 1 must be on the free side)");
  }
  return true;
}

}  // namespace

bool ModelFromProto(const v1::Model& proto, Model* model, std::string* error,
                    const ModelSource& source) {
  Model m;
  m.name = proto.name();

  // Base.
  if (!proto.has_base()) return Fail(error, "base is required");
  if (!CheckVector(proto.base().position(), 3, "base.position", error)) return false;
  m.p_base = ToVec3(proto.base().position());
  if (!Rotation(proto.base().rotation(), "base.rotation", &m.R_base, error)) return false;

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
  if (proto.has_flow() && !FlowFromProto(proto.flow(), &m.flow, error)) return false;

  // Surface.
  if (proto.has_surface()) {
    const v1::Surface& sp = proto.surface();
    std::optional<SurfaceChart> plane_chart;
    if (!ShapeFromProto(sp, source, &m, &plane_chart, error)) return false;
    if (!ContactsFromProto(sp, &m, error)) return false;
    // The chart: a plane's own unless origin or axis are given; other shapes only then.
    if (!sp.origin().empty() || !sp.axis().empty()) {
      if (!CheckVector(sp.origin(), 3, "surface.origin", error)) return false;
      Vec3 axis;
      if (!UnitVector(sp.axis(), "surface.axis", &axis, error)) return false;
      SurfaceChart chart;
      std::string why;
      // "Far" is a quarter of the catheter: a chart is for the part of the surface it reaches.
      const double max_distance = 0.25 * m.length();
      if (!MakeChart(*m.surface, ToVec3(sp.origin()), axis, max_distance, &chart, &why)) {
        return Fail(error, "surface.origin " + why);
      }
      m.chart = chart;
    } else if (plane_chart) {
      m.chart = plane_chart;
    }
    if (sp.has_friction()) {
      const v1::Friction& f = sp.friction();
      if (!CheckFinite(f.static_(), "surface.friction.static", error)) return false;
      if (!CheckFinite(f.kinetic(), "surface.friction.kinetic", error)) return false;
      if (f.static_() < 0.0) return Fail(error, "surface.friction.static must be >= 0");
      if (f.kinetic() < 0.0) return Fail(error, "surface.friction.kinetic must be >= 0");
      if (f.kinetic() > f.static_()) {
        return Fail(error, "surface.friction.kinetic must be <= surface.friction.static");
      }
      m.friction.mu_s = f.static_();
      m.friction.mu_k = f.kinetic();
    }
  }

  *model = std::move(m);
  return true;
}

bool ParseModelJson(const std::string& json, v1::Model* proto, Model* model, std::string* error,
                    const ModelSource& source) {
  v1::Model parsed;
  if (!proto::ParseJson(json, &parsed, error)) return false;
  if (!ModelFromProto(parsed, model, error, source)) return false;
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
  ModelSource source;
  if (in) {
    source.allow_files = true;
    const size_t slash = path_or_name.find_last_of('/');
    source.base_dir = slash == std::string::npos ? "." : path_or_name.substr(0, slash);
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
  if (!ParseModelJson(text, proto, model, &why, source)) return Fail(error, path_or_name + ": " + why);
  return true;
}

}  // namespace cathplan
