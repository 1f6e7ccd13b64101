// The parameters a calibration fits (calibration.md § cathplan calibrate) and the exact
// derivatives of the equilibrium with respect to them.
//
// A parameter vector p moves a nominal model: the groups are
//   rest            a rest rotation per joint (deltas, rad), with a smoothness prior
//   rest-curvature  a constant-curvature pre-bend (kx, ky) (1/m): rest_i += [kx, ky, 0] l_i
//   surface         plane: offset along the nominal normal and two slopes along e1, e2;
//                   sphere: centre (delta) and radius; ellipsoid, cylinder, mesh: a rigid
//                   translation and rotation (rotation vector) about its centre / axis point
//                   (a mesh: about the chart's origin, else its vertices' centroid; the
//                   fitted pose is written to Mesh.position and Mesh.rotation)
//   stiffness       one scale on the bending stiffnesses (k_x, k_y), one on torsion (k_z)
//   moment          one scale per actuator on its coils' turns_area
//   field           the field vector B (T), absolute
//   base            the base's translation (m) and a rotation vector (rad), R_0 = Exp(w) R_0
//
// The derivatives (the implicit function theorem on the KKT conditions of eq. (8), as for
// J_q in kkt/jacobians.h): at an equilibrium with active contacts A,
//
//   [ H_L  A ] [dtheta/dp ]   [ -d(grad_theta L)/dp ]
//   [ A^T  0 ] [dlambda/dp] = [ -dh_k/dp            ]      dx/dp = J_k dtheta/dp + dx/dp|_theta
//
// where d(grad_theta L)/dp holds the loads' dependence on p and, through the contact forces
// -lambda_k grad h(q_k), the surface's pose and the base's motion of the contact points.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "cathplan/v1/cathplan.pb.h"
#include "model/kinematics.h"
#include "model/model.h"

namespace cathplan {

/// The group names of calibration.md, plus `rest-curvature`.
const std::vector<std::string>& CalibrationGroupNames();

struct ParameterInfo {
  std::string name;    // "surface.offset", "moment[1]", "rest[3].x"
  std::string group;   // "surface"
  std::string unit;    // "m", "rad", "1", "T", "1/m"
  double scale = 1.0;  // a typical change: the rank test's and the prior's unit
  double lower = -1e300, upper = 1e300;
};

class CalibrationParameters {
 public:
  /// The parameters of `groups` on the nominal model. False with *why for an unknown group,
  /// or a group the model does not have (surface without one, moment without actuators).
  static bool Create(const v1::Model& nominal_proto, const Model& nominal,
                     const std::vector<std::string>& groups, CalibrationParameters* out,
                     std::string* why);

  int size() const { return static_cast<int>(info_.size()); }
  const std::vector<ParameterInfo>& info() const { return info_; }
  const VectorXd& initial() const { return initial_; }
  const Model& nominal() const { return nominal_; }

  /// The nominal model moved to p: the same model with the fitted fields replaced.
  void Apply(const VectorXd& p, Model* model) const;
  /// The nominal model file moved to p (every other field unchanged).
  v1::Model ApplyToProto(const VectorXd& p) const;

  /// The prior's residuals r = P p - c (rest group: first differences of the joints' rest
  /// deltas over `rest_smoothness` rad) and their Jacobian P; 0 rows without it.
  int num_prior_residuals() const { return static_cast<int>(prior_.rows()); }
  void PriorResiduals(const VectorXd& p, VectorXd* r, MatrixXd* J) const;

  /// The partial derivatives at an equilibrium of `model` (= Apply(p)): data holds
  /// ForwardKinematics(theta) and ComputeLagrangianLoads(u, lambda). Fills
  ///   dgrad (3n x P): d(grad_theta L)/dp at fixed theta, lambda
  ///   dh    (|active| x P): dh_k/dp at fixed theta
  ///   dtip  (3 x P): dx/dp at fixed theta
  void PartialDerivatives(const Model& model, const VectorXd& p, const VectorXd& u,
                          const VectorXd& lambda, const std::vector<int>& active,
                          const Data& data, MatrixXd* dgrad, MatrixXd* dh, MatrixXd* dtip) const;

  double rest_smoothness = 0.02;  // rad: the prior's scale on rest_i+1 - rest_i (deltas)

 private:
  enum class Kind {
    kRest, kRestCurvature, kBendScale, kTorsionScale, kMoment, kField, kBaseTranslation,
    kBaseRotation, kPlaneOffset, kPlaneSlope, kTranslation, kRotation, kRadius
  };
  struct Entry {
    Kind kind;
    int index = 0;      // joint (0-based), axis, actuator, slope
    int component = 0;  // axis of a joint's rest
  };
  void Add(const Entry& e, ParameterInfo info, double initial);
  /// The surface's change at point x for parameter j: dh and d(grad h) at fixed x.
  void SurfacePartial(const Model& model, const VectorXd& p, int j, const Vec3& x,
                      double* dh, Vec3* dgrad) const;
  Vec3 RotationRate(const VectorXd& p, int j) const;  // spatial angular rate of entry j
  int First(Kind kind) const;  // index of the first entry of that kind, -1 if none

  v1::Model proto_;
  Model nominal_;
  std::vector<Entry> entries_;
  std::vector<ParameterInfo> info_;
  VectorXd initial_;
  MatrixXd prior_;
  std::string surface_kind_;
  // Nominal surface pose, per kind.
  Vec3 s_point_ = Vec3::Zero(), s_normal_ = Vec3::UnitZ(), s_axis_ = Vec3::UnitX(),
       s_t1_ = Vec3::UnitX(), s_t2_ = Vec3::UnitY();
  Mat3 s_rotation_ = Mat3::Identity();
  Vec3 s_radii_ = Vec3::Ones();
  double s_radius_ = 1.0;
  // A mesh: its surface unposed (the grid built once) and its nominal pose x = R y + t.
  std::shared_ptr<const Surface> s_mesh_;
  Vec3 s_mesh_t_ = Vec3::Zero();
  bool s_inside_ = false;
};

}  // namespace cathplan
