#include "calibration/parameters.h"

#include <algorithm>
#include <cmath>

#include "model/posed_surface.h"
#include "model/so3.h"

namespace cathplan {
namespace {

Vec3 ToVec3(const google::protobuf::RepeatedField<double>& f) {
  return f.size() == 3 ? Vec3(f[0], f[1], f[2]) : Vec3::Zero();
}
void SetVec3(google::protobuf::RepeatedField<double>* f, const Vec3& v) {
  f->Clear();
  for (int i = 0; i < 3; ++i) f->Add(v[i]);
}
Mat3 ToMat3(const google::protobuf::RepeatedField<double>& f) {
  Mat3 R = Mat3::Identity();
  if (f.size() == 9) {
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) R(r, c) = f[3 * r + c];
  }
  return R;
}
void SetMat3(google::protobuf::RepeatedField<double>* f, const Mat3& R) {
  f->Clear();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) f->Add(R(r, c));
}
const char* kAxis[3] = {"x", "y", "z"};
// A surface's rotation is a correction of its pose, bounded (rad): a closed shape's
// symmetries (half a turn maps an ellipsoid onto itself) are then not within the fit's reach.
constexpr double kMaxSurfaceTurn = 0.3;

// The arc a joint stands for: half of each neighbouring link.
double JointArc(const Model& m, int joint0) {
  return 0.5 * (m.link_length[joint0] + m.link_length[joint0 + 1]);
}

}  // namespace

const std::vector<std::string>& CalibrationGroupNames() {
  static const std::vector<std::string> names = {"rest",      "rest-curvature", "surface",
                                                 "stiffness", "moment",         "field",
                                                 "base"};
  return names;
}

void CalibrationParameters::Add(const Entry& e, ParameterInfo info, double initial) {
  entries_.push_back(e);
  info_.push_back(std::move(info));
  initial_.conservativeResize(initial_.size() + 1);
  initial_[initial_.size() - 1] = initial;
}

int CalibrationParameters::First(Kind kind) const {
  for (size_t j = 0; j < entries_.size(); ++j) {
    if (entries_[j].kind == kind) return static_cast<int>(j);
  }
  return -1;
}

bool CalibrationParameters::Create(const v1::Model& nominal_proto, const Model& nominal,
                                   const std::vector<std::string>& groups,
                                   CalibrationParameters* out, std::string* why) {
  CalibrationParameters& c = *out;
  c = CalibrationParameters();
  c.proto_ = nominal_proto;
  c.nominal_ = nominal;
  c.initial_.resize(0);
  const auto& names = CalibrationGroupNames();
  std::vector<std::string> seen;
  if (groups.empty()) {
    *why = "--fit: no parameter group given";
    return false;
  }
  for (const std::string& g : groups) {
    if (std::find(names.begin(), names.end(), g) == names.end()) {
      std::string list;
      for (const auto& n : names) list += (list.empty() ? "" : ", ") + n;
      *why = "--fit: unknown group '" + g + "' (expected one of: " + list + ")";
      return false;
    }
    if (std::find(seen.begin(), seen.end(), g) != seen.end()) continue;
    seen.push_back(g);
  }
  if (std::find(seen.begin(), seen.end(), "rest") != seen.end() &&
      std::find(seen.begin(), seen.end(), "rest-curvature") != seen.end()) {
    *why = "--fit: give either 'rest' or 'rest-curvature', not both (the pre-bend is a rest shape)";
    return false;
  }
  const int n = nominal.num_joints();
  // Fixed order, whatever the order given.
  for (const std::string& g : names) {
    if (std::find(seen.begin(), seen.end(), g) == seen.end()) continue;
    if (g == "rest") {
      for (int i = 0; i < n; ++i)
        for (int a = 0; a < 3; ++a) {
          c.Add({Kind::kRest, i, a},
                {"rest[" + std::to_string(i + 1) + "]." + kAxis[a], g, "rad", 1e-2}, 0.0);
        }
    } else if (g == "rest-curvature") {
      for (int a = 0; a < 2; ++a) {
        c.Add({Kind::kRestCurvature, a}, {std::string("rest-curvature.") + kAxis[a], g, "1/m", 1.0},
              0.0);
      }
    } else if (g == "stiffness") {
      c.Add({Kind::kBendScale}, {"stiffness.bending", g, "1", 0.1, 0.05, 20.0}, 1.0);
      c.Add({Kind::kTorsionScale}, {"stiffness.torsion", g, "1", 0.1, 0.05, 20.0}, 1.0);
    } else if (g == "moment") {
      if (nominal.actuators.empty()) {
        *why = "--fit moment: the model has no actuators";
        return false;
      }
      for (size_t k = 0; k < nominal.actuators.size(); ++k) {
        c.Add({Kind::kMoment, static_cast<int>(k)},
              {"moment[" + std::to_string(k) + "]", g, "1", 0.1, 0.05, 20.0}, 1.0);
      }
    } else if (g == "field") {
      const double scale = std::max(0.05 * nominal.field.norm(), 1e-4);
      for (int a = 0; a < 3; ++a) {
        c.Add({Kind::kField, a}, {std::string("field.") + kAxis[a], g, "T", scale}, nominal.field[a]);
      }
    } else if (g == "base") {
      for (int a = 0; a < 3; ++a) {
        c.Add({Kind::kBaseTranslation, a}, {std::string("base.") + kAxis[a], g, "m", 1e-3}, 0.0);
      }
      for (int a = 0; a < 3; ++a) {
        c.Add({Kind::kBaseRotation, a}, {std::string("base.rotation.") + kAxis[a], g, "rad", 1e-2},
              0.0);
      }
    } else if (g == "surface") {
      if (!nominal.has_surface()) {
        *why = "--fit surface: the model has no surface";
        return false;
      }
      const v1::Surface& s = nominal_proto.surface();
      c.s_inside_ = s.inside();
      switch (s.shape_case()) {
        case v1::Surface::kPlane: {
          c.surface_kind_ = "plane";
          c.s_point_ = ToVec3(s.plane().point());
          c.s_normal_ = ToVec3(s.plane().normal()).normalized();
          Vec3 t1 = ToVec3(s.plane().axis());
          t1 -= t1.dot(c.s_normal_) * c.s_normal_;
          c.s_t1_ = t1.normalized();
          c.s_t2_ = c.s_normal_.cross(c.s_t1_);
          c.Add({Kind::kPlaneOffset}, {"surface.offset", g, "m", 1e-3}, 0.0);
          c.Add({Kind::kPlaneSlope, 0}, {"surface.slope1", g, "1", 1e-2}, 0.0);
          c.Add({Kind::kPlaneSlope, 1}, {"surface.slope2", g, "1", 1e-2}, 0.0);
          break;
        }
        case v1::Surface::kSphere:
          c.surface_kind_ = "sphere";
          c.s_point_ = ToVec3(s.sphere().center());
          c.s_radius_ = s.sphere().radius();
          for (int a = 0; a < 3; ++a) {
            c.Add({Kind::kTranslation, a}, {std::string("surface.center.") + kAxis[a], g, "m", 1e-3}, 0.0);
          }
          c.Add({Kind::kRadius}, {"surface.radius", g, "m", 1e-3, 1e-6, 1e300}, c.s_radius_);
          break;
        case v1::Surface::kEllipsoid:
        case v1::Surface::kCylinder:
          if (s.shape_case() == v1::Surface::kEllipsoid) {
            c.surface_kind_ = "ellipsoid";
            c.s_point_ = ToVec3(s.ellipsoid().center());
            c.s_rotation_ = ToMat3(s.ellipsoid().rotation());
          } else {
            c.surface_kind_ = "cylinder";
            c.s_point_ = ToVec3(s.cylinder().point());
            c.s_axis_ = ToVec3(s.cylinder().direction()).normalized();
          }
          for (int a = 0; a < 3; ++a) {
            c.Add({Kind::kTranslation, a}, {std::string("surface.translation.") + kAxis[a], g, "m", 1e-3}, 0.0);
          }
          for (int a = 0; a < 3; ++a) {
            c.Add({Kind::kRotation, a}, {std::string("surface.rotation.") + kAxis[a], g, "rad", 1e-2, -kMaxSurfaceTurn, kMaxSurfaceTurn}, 0.0);
          }
          break;
        case v1::Surface::kMesh: {
          // A rigid offset and rotation of the mesh (model/posed_surface.h: its distance grid
          // is built once and moved), the rotation about the chart's origin when there is
          // one (where the catheter touches), else about the inline vertices' centroid.
          c.surface_kind_ = "mesh";
          c.s_mesh_ = nominal.surface;
          if (const auto* posed = dynamic_cast<const PosedSurface*>(nominal.surface.get())) {
            c.s_mesh_ = posed->base();
            c.s_rotation_ = posed->rotation();
            c.s_mesh_t_ = posed->translation();
          }
          const v1::Mesh& mesh = s.mesh();
          if (s.origin_size() == 3) {
            c.s_point_ = ToVec3(s.origin());
          } else if (mesh.vertices_size() >= 3) {
            Vec3 sum = Vec3::Zero();
            for (int v = 0; v + 2 < mesh.vertices_size(); v += 3) {
              sum += Vec3(mesh.vertices(v), mesh.vertices(v + 1), mesh.vertices(v + 2));
            }
            c.s_point_ = c.s_rotation_ * (sum / (mesh.vertices_size() / 3)) + c.s_mesh_t_;
          } else {
            c.s_point_ = c.s_mesh_t_;
          }
          for (int a = 0; a < 3; ++a) {
            c.Add({Kind::kTranslation, a}, {std::string("surface.translation.") + kAxis[a], g, "m", 1e-3}, 0.0);
          }
          for (int a = 0; a < 3; ++a) {
            c.Add({Kind::kRotation, a}, {std::string("surface.rotation.") + kAxis[a], g, "rad", 1e-2, -kMaxSurfaceTurn, kMaxSurfaceTurn}, 0.0);
          }
          break;
        }
        default:
          *why = "--fit surface: the model's surface has no shape";
          return false;
      }
    }
  }
  // The rest group's smoothness prior: first differences of the deltas.
  const int jr = c.First(Kind::kRest);
  if (jr >= 0) {
    c.prior_ = MatrixXd::Zero(3 * (n - 1), c.size());
    for (int i = 0; i + 1 < n; ++i)
      for (int a = 0; a < 3; ++a) {
        c.prior_(3 * i + a, jr + 3 * (i + 1) + a) = 1.0 / c.rest_smoothness;
        c.prior_(3 * i + a, jr + 3 * i + a) = -1.0 / c.rest_smoothness;
      }
  } else {
    c.prior_.resize(0, c.size());
  }
  return true;
}

void CalibrationParameters::PriorResiduals(const VectorXd& p, VectorXd* r, MatrixXd* J) const {
  *r = prior_ * (p - initial_);
  if (J) *J = prior_;
}

Vec3 CalibrationParameters::RotationRate(const VectorXd& p, int j) const {
  const int first = j - entries_[j].index;
  const Vec3 w = p.segment<3>(first);
  // Exp(w + dw) = Exp(J_l(w) dw) Exp(w): the spatial rate of a left-multiplied rotation.
  const Mat3 Jl = so3::RightJacobian(w, so3::ComputeCoefficients(w.squaredNorm())).transpose();
  return Jl.col(entries_[j].index);
}

void CalibrationParameters::Apply(const VectorXd& p, Model* model) const {
  *model = nominal_;
  Model& m = *model;
  Vec3 t = Vec3::Zero(), w = Vec3::Zero(), st = Vec3::Zero(), sw = Vec3::Zero();
  double offset = 0.0, radius = s_radius_;
  Eigen::Vector2d slope = Eigen::Vector2d::Zero();
  bool surface = false;
  for (int j = 0; j < size(); ++j) {
    const Entry& e = entries_[j];
    switch (e.kind) {
      case Kind::kRest: m.rest[e.index][e.component] += p[j]; break;
      case Kind::kRestCurvature:
        for (int i = 0; i < m.num_joints(); ++i) m.rest[i][e.index] += p[j] * JointArc(m, i);
        break;
      case Kind::kBendScale:
        for (int i = 0; i < m.num_joints(); ++i) {
          m.stiffness[i].head<2>() = p[j] * nominal_.stiffness[i].head<2>();
        }
        break;
      case Kind::kTorsionScale:
        for (int i = 0; i < m.num_joints(); ++i) m.stiffness[i].z() = p[j] * nominal_.stiffness[i].z();
        break;
      case Kind::kMoment: {
        Actuator& a = m.actuators[e.index];
        a.turns_area = p[j] * nominal_.actuators[e.index].turns_area;
        a.moment_map = a.coil_axes * a.turns_area.asDiagonal();
        break;
      }
      case Kind::kField: m.field[e.index] = p[j]; break;
      case Kind::kBaseTranslation: t[e.index] = p[j]; break;
      case Kind::kBaseRotation: w[e.index] = p[j]; break;
      case Kind::kPlaneOffset: offset = p[j]; surface = true; break;
      case Kind::kPlaneSlope: slope[e.index] = p[j]; surface = true; break;
      case Kind::kTranslation: st[e.index] = p[j]; surface = true; break;
      case Kind::kRotation: sw[e.index] = p[j]; surface = true; break;
      case Kind::kRadius: radius = p[j]; surface = true; break;
    }
  }
  m.p_base = nominal_.p_base + t;
  m.R_base = so3::Exp(w) * nominal_.R_base;
  if (!surface) return;
  if (surface_kind_ == "plane") {
    const Vec3 normal = (s_normal_ + slope[0] * s_t1_ + slope[1] * s_t2_).normalized();
    const Vec3 point = s_point_ + offset * s_normal_;
    m.surface = MakePlane(point, normal);
    if (m.chart) {
      // The plane's chart: its point and its axis, moved with it.
      SurfaceChart chart;
      chart.origin = point;
      chart.normal = normal;
      chart.e1 = (s_t1_ - s_t1_.dot(normal) * normal).normalized();
      chart.e2 = normal.cross(chart.e1);
      if (proto_.surface().origin_size() == 3) {
        std::string why;
        SurfaceChart c2;
        if (MakeChart(*m.surface, ToVec3(proto_.surface().origin()), ToVec3(proto_.surface().axis()),
                      1.0, &c2, &why)) {
          chart = c2;
        }
      }
      m.chart = chart;
    }
  } else {
    if (surface_kind_ == "mesh") {
      const Mat3 Rw = so3::Exp(sw);
      m.surface = MakePosedSurface(s_mesh_, Rw * s_rotation_, Rw * (s_mesh_t_ - s_point_) + s_point_ + st);
    } else if (surface_kind_ == "sphere") {
      m.surface = MakeSphere(s_point_ + st, radius, s_inside_);
    } else if (surface_kind_ == "ellipsoid") {
      m.surface = MakeEllipsoid(s_point_ + st, so3::Exp(sw) * s_rotation_,
                                ToVec3(proto_.surface().ellipsoid().radii()), s_inside_);
    } else {
      m.surface = MakeCylinder(s_point_ + st, so3::Exp(sw) * s_axis_, proto_.surface().cylinder().radius(),
                               s_inside_);
    }
    if (m.chart && proto_.surface().origin_size() == 3) {
      std::string why;
      SurfaceChart chart;
      Vec3 axis = proto_.surface().axis_size() == 3 ? ToVec3(proto_.surface().axis()) : m.chart->e1;
      if (MakeChart(*m.surface, ToVec3(proto_.surface().origin()), axis, 1.0, &chart, &why)) m.chart = chart;
    }
  }
}

v1::Model CalibrationParameters::ApplyToProto(const VectorXd& p) const {
  Model m;
  Apply(p, &m);
  v1::Model out = proto_;
  for (int i = 0; i < m.num_joints(); ++i) {
    v1::Joint* joint = out.mutable_joints(i);
    SetVec3(joint->mutable_stiffness(), m.stiffness[i]);
    if (joint->rest_size() == 3 || m.rest[i] != Vec3::Zero()) SetVec3(joint->mutable_rest(), m.rest[i]);
  }
  for (size_t k = 0; k < m.actuators.size(); ++k) {
    SetVec3(out.mutable_actuators(k)->mutable_turns_area(), m.actuators[k].turns_area);
  }
  if (out.field_size() == 3 || m.field != Vec3::Zero()) SetVec3(out.mutable_field(), m.field);
  if (First(Kind::kBaseTranslation) >= 0) {
    SetVec3(out.mutable_base()->mutable_position(), m.p_base);
    SetMat3(out.mutable_base()->mutable_rotation(), m.R_base);
  }
  if (!surface_kind_.empty()) {
    v1::Surface* s = out.mutable_surface();
    Vec3 st = Vec3::Zero(), sw = Vec3::Zero();
    double offset = 0.0, radius = s_radius_;
    Eigen::Vector2d slope = Eigen::Vector2d::Zero();
    for (int j = 0; j < size(); ++j) {
      const Entry& e = entries_[j];
      if (e.kind == Kind::kPlaneOffset) offset = p[j];
      if (e.kind == Kind::kPlaneSlope) slope[e.index] = p[j];
      if (e.kind == Kind::kTranslation) st[e.index] = p[j];
      if (e.kind == Kind::kRotation) sw[e.index] = p[j];
      if (e.kind == Kind::kRadius) radius = p[j];
    }
    if (surface_kind_ == "plane") {
      const Vec3 normal = (s_normal_ + slope[0] * s_t1_ + slope[1] * s_t2_).normalized();
      SetVec3(s->mutable_plane()->mutable_point(), s_point_ + offset * s_normal_);
      SetVec3(s->mutable_plane()->mutable_normal(), normal);
      SetVec3(s->mutable_plane()->mutable_axis(), (s_t1_ - s_t1_.dot(normal) * normal).normalized());
    } else if (surface_kind_ == "mesh") {
      const Mat3 Rw = so3::Exp(sw);
      SetVec3(s->mutable_mesh()->mutable_position(), Rw * (s_mesh_t_ - s_point_) + s_point_ + st);
      SetMat3(s->mutable_mesh()->mutable_rotation(), Rw * s_rotation_);
    } else if (surface_kind_ == "sphere") {
      SetVec3(s->mutable_sphere()->mutable_center(), s_point_ + st);
      s->mutable_sphere()->set_radius(radius);
    } else if (surface_kind_ == "ellipsoid") {
      SetVec3(s->mutable_ellipsoid()->mutable_center(), s_point_ + st);
      SetMat3(s->mutable_ellipsoid()->mutable_rotation(), so3::Exp(sw) * s_rotation_);
    } else {
      SetVec3(s->mutable_cylinder()->mutable_point(), s_point_ + st);
      SetVec3(s->mutable_cylinder()->mutable_direction(), so3::Exp(sw) * s_axis_);
    }
  }
  return out;
}

void CalibrationParameters::SurfacePartial(const Model& model, const VectorXd& p, int j,
                                           const Vec3& x, double* dh, Vec3* dgrad) const {
  const Entry& e = entries_[j];
  const SurfaceValue sv = model.surface->Evaluate(x);
  switch (e.kind) {
    case Kind::kPlaneOffset: {
      // h = n^T (p0 + d n0 - x)
      *dh = -sv.grad.dot(s_normal_);
      dgrad->setZero();
      return;
    }
    case Kind::kPlaneSlope: {
      const int jo = First(Kind::kPlaneOffset), js = First(Kind::kPlaneSlope);
      const Vec3 v = s_normal_ + p[js] * s_t1_ + p[js + 1] * s_t2_;
      const Vec3 n = v.normalized();
      const Vec3 dn = (Mat3::Identity() - n * n.transpose()) * (e.index == 0 ? s_t1_ : s_t2_) / v.norm();
      const Vec3 point = s_point_ + p[jo] * s_normal_;
      *dh = dn.dot(point - x);
      *dgrad = -dn;
      return;
    }
    case Kind::kTranslation:
      *dh = -sv.grad[e.index];
      *dgrad = -sv.hess.col(e.index);
      return;
    case Kind::kRotation: {
      const int jt = First(Kind::kTranslation);
      const Vec3 center = s_point_ + p.segment<3>(jt);
      const Vec3 omega = RotationRate(p, j);
      const Vec3 v = omega.cross(x - center);
      *dh = -sv.grad.dot(v);
      *dgrad = omega.cross(sv.grad) - sv.hess * v;
      return;
    }
    case Kind::kRadius: {
      const int jt = First(Kind::kTranslation);
      const Vec3 d = x - (s_point_ + p.segment<3>(jt));
      const double r = p[j], s = s_inside_ ? 1.0 : -1.0;
      *dh = -s * (d.squaredNorm() + r * r) / (2.0 * r * r);
      *dgrad = -s * d / (r * r);
      return;
    }
    default:
      *dh = 0.0;
      dgrad->setZero();
  }
}

void CalibrationParameters::PartialDerivatives(const Model& model, const VectorXd& p,
                                               const VectorXd& u, const VectorXd& lambda,
                                               const std::vector<int>& active, const Data& data,
                                               MatrixXd* dgrad, MatrixXd* dh, MatrixXd* dtip) const {
  const int n = model.num_joints(), N = model.num_dofs(), P = size();
  const int a = static_cast<int>(active.size());
  dgrad->setZero(N, P);
  dh->setZero(a, P);
  dtip->setZero(3, P);
  MatrixXd A;
  if (First(Kind::kMoment) >= 0) {
    A.resize(N, model.num_currents());
    ActuationMatrix(model, data, A);
  }
  // The contact points that carry a force, and their Jacobians.
  std::vector<int> loaded;
  std::vector<MatrixXd> Jq(model.num_contacts());
  for (int k = 0; k < model.num_contacts(); ++k) {
    const bool is_active = std::find(active.begin(), active.end(), k) != active.end();
    const bool has_force = lambda.size() > k && lambda[k] != 0.0;
    if (has_force) loaded.push_back(k);
    if (has_force || is_active) {
      Jq[k].resize(3, N);
      ContactPointJacobian(model, data, k, Jq[k]);
    }
  }
  // Suffix sums of the links' spatial magnetic moments: joint i carries links i..n.
  std::vector<Vec3> mag_suffix(n + 2, Vec3::Zero());
  if (First(Kind::kField) >= 0) {
    for (int l = n; l >= 1; --l) mag_suffix[l] = mag_suffix[l + 1] + data.link_magnetic[l];
  }
  for (int j = 0; j < P; ++j) {
    const Entry& e = entries_[j];
    auto col = dgrad->col(j);
    switch (e.kind) {
      case Kind::kRest: col[3 * e.index + e.component] = -model.stiffness[e.index][e.component]; break;
      case Kind::kRestCurvature:
        for (int i = 0; i < n; ++i) col[3 * i + e.index] = -model.stiffness[i][e.index] * JointArc(model, i);
        break;
      case Kind::kBendScale:
      case Kind::kTorsionScale:
        for (int i = 0; i < n; ++i) {
          const Vec3 d = data.theta.segment<3>(3 * i) - model.rest[i];
          for (int c = 0; c < 3; ++c) {
            if ((c == 2) == (e.kind == Kind::kTorsionScale)) col[3 * i + c] = nominal_.stiffness[i][c] * d[c];
          }
        }
        break;
      case Kind::kMoment:
        col = A.middleCols(3 * e.index, 3) * u.segment<3>(3 * e.index) / p[j];
        break;
      case Kind::kField:
        for (int i = 1; i <= n; ++i) {
          col.segment<3>(3 * (i - 1)) = -data.S[i].transpose() * mag_suffix[i].cross(Vec3::Unit(e.index));
        }
        break;
      case Kind::kBaseTranslation:
      case Kind::kBaseRotation: {
        const bool rot = e.kind == Kind::kBaseRotation;
        const Vec3 omega = rot ? RotationRate(p, j) : Vec3::Zero();
        auto velocity = [&](const Vec3& q) -> Vec3 {
          return rot ? Vec3(omega.cross(q - model.p_base)) : Vec3(Vec3::Unit(e.index));
        };
        if (rot) {
          // d(grad U)/d(rotation of the whole chain about p_0), loads fixed in space: the
          // mixed second derivative -S_i^T T_i^T omega (the Hessian's proximal blocks).
          for (int i = 1; i <= n; ++i) {
            col.segment<3>(3 * (i - 1)) -= data.S[i].transpose() * data.T[i].transpose() * omega;
          }
        }
        for (int k : loaded) {
          col += lambda[k] * Jq[k].transpose() * (data.contact[k].hess * velocity(data.contact_point[k]));
        }
        for (int r = 0; r < a; ++r) {
          const int k = active[r];
          (*dh)(r, j) = data.contact[k].grad.dot(velocity(data.contact_point[k]));
        }
        dtip->col(j) = velocity(data.tip);
        break;
      }
      default: {  // the surface's pose
        double h = 0.0;
        Vec3 g;
        for (int k : loaded) {
          SurfacePartial(model, p, j, data.contact_point[k], &h, &g);
          col += lambda[k] * Jq[k].transpose() * g;
        }
        for (int r = 0; r < a; ++r) {
          SurfacePartial(model, p, j, data.contact_point[active[r]], &h, &g);
          (*dh)(r, j) = h;
        }
      }
    }
  }
}

}  // namespace cathplan
