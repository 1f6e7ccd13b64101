// The catheter's pseudo-rigid-body model: immutable once validated.
//
// A chain of n + 1 rigid links joined by n spherical joints (model.md § Geometry). Link 0
// is clamped to the base; joint i joins link i-1 to link i. Every link's body z axis runs
// along it. Build one with ModelFromProto() or ParseModelJson() (model_io.h), which
// validate every rule of model.md; code that holds a Model may rely on them.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <Eigen/LU>

namespace cathplan {

using Vec3 = Eigen::Vector3d;
using Mat3 = Eigen::Matrix3d;
using Eigen::MatrixXd;
using Eigen::VectorXd;

/// A set of coils rigidly fixed to one link. Its body-frame magnetic moment is
/// mu = moment_map u_k with moment_map = C_k S_k (m^2), so mu is in A m^2 (Appendix A).
struct Actuator {
  int link = 0;
  Mat3 coil_axes = Mat3::Identity();      // C_k: unit coil axes as columns, body frame.
  Vec3 turns_area = Vec3::Zero();         // diag(S_k): turns x area (m^2).
  Mat3 moment_map = Mat3::Zero();         // C_k S_k.
};

/// A constant spatial force F (N) on link `link` at `distance` s (m) from its proximal end.
struct PointForce {
  int link = 0;
  double distance = 0.0;
  Vec3 force = Vec3::Zero();
};

/// The plane h = n^T (p0 - x) <= 0; surface coordinates y = [e1 e2]^T (x - p0).
struct Plane {
  Vec3 point = Vec3::Zero();   // p0 (m)
  Vec3 normal = Vec3::UnitZ(); // n, towards the free side
  Vec3 e1 = Vec3::UnitX();
  Vec3 e2 = Vec3::UnitY();     // n x e1
};

struct Model {
  std::string name;
  Vec3 p_base = Vec3::Zero();              // p_0 (m)
  Mat3 R_base = Mat3::Identity();          // R_0
  std::vector<double> link_length;         // l_j (m), j = 0..n
  std::vector<double> link_mass;           // m_j (kg), j = 0..n
  std::vector<Vec3> stiffness;             // diag K_i (N m/rad), stored at i-1, i = 1..n
  std::vector<Vec3> rest;                  // rest_i (rad), stored at i-1
  std::vector<Actuator> actuators;
  std::vector<PointForce> forces;
  Vec3 field = Vec3::Zero();               // B (T), spatial
  Vec3 gravity = Vec3::Zero();             // g (m/s^2), spatial
  std::optional<Plane> plane;              // absent: free space

  int num_joints() const { return static_cast<int>(stiffness.size()); }
  int num_dofs() const { return 3 * num_joints(); }
  int num_currents() const { return 3 * static_cast<int>(actuators.size()); }
  bool has_surface() const { return plane.has_value(); }
  /// Total length from base to tip (m).
  double length() const;
};

/// |h| <= this (m) counts as contact (model.md § Surface constraint).
inline constexpr double kContactTolerance = 1e-9;

}  // namespace cathplan
