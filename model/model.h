// The catheter's pseudo-rigid-body model: immutable once validated.
//
// A chain of n + 1 rigid links joined by n spherical joints (model.md § Geometry). Link 0
// is clamped to the base; joint i joins link i-1 to link i. Every link's body z axis runs
// along it. Build one with ModelFromProto() or ParseModelJson() (model_io.h), which
// validate every rule of model.md; code that holds a Model may rely on them.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <Eigen/LU>

#include "model/surface.h"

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

/// A point of the chain that may touch the surface: q = p_link + R_link [0, 0, distance]
/// (contact.md § Which points touch). contacts[0] is always the tip.
struct ContactPoint {
  int link = 0;
  double distance = 0.0;  // (m) from the link's proximal end
  std::string name;       // "tip", "joint 3", "link 2 @ 0.5"
};

/// Quasistatic Coulomb friction (contact.md § Friction): 0 <= mu_k <= mu_s.
struct Friction {
  double mu_s = 0.0;
  double mu_k = 0.0;
  bool enabled() const { return mu_s > 0.0; }
};

/// A steady, uniform flow's drag (README § Contact stability): on every link j a dead load
///   f_j = 1/2 rho C_D (d l_j) v |v|   (N)
/// at its midpoint, the drag of a cylinder of diameter d held across the flow. A dead load
/// is conservative (potential -f_j^T p_mid,j), so it enters the energy, its gradient, its
/// Hessian and the Jacobians like gravity does.
struct Flow {
  Vec3 velocity = Vec3::Zero();     // v (m/s), spatial
  double density = 1060.0;          // rho (kg/m^3): blood
  double drag_coefficient = 1.2;    // C_D: a circular cylinder across the flow, Re ~ 1e2..1e4
  double diameter = 0.0;            // d (m)
  /// The drag per unit length (N/m): 1/2 rho C_D d v |v|.
  Vec3 DragPerLength() const {
    return 0.5 * density * drag_coefficient * diameter * velocity.norm() * velocity;
  }
  bool active() const { return diameter > 0.0 && !velocity.isZero(0.0); }
};

enum class ContactMode { kTip, kBody };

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
  // The surface (model/surface.h); null: free space.
  std::shared_ptr<const Surface> surface;
  /// Surface coordinates: always for a plane (origin = its point, e1 = its axis); for other
  /// shapes when the model names an origin and an axis.
  std::optional<SurfaceChart> chart;
  ContactMode contact_mode = ContactMode::kTip;
  int link_samples = 0;
  /// The points that may touch, tip first; empty without a surface. Points on link 0 are
  /// clamped (they cannot move) and are checked to lie on the free side instead.
  std::vector<ContactPoint> contacts;
  Friction friction;
  Flow flow;  // no drag unless flow.active()

  int num_joints() const { return static_cast<int>(stiffness.size()); }
  int num_dofs() const { return 3 * num_joints(); }
  int num_currents() const { return 3 * static_cast<int>(actuators.size()); }
  int num_contacts() const { return static_cast<int>(contacts.size()); }
  bool has_surface() const { return surface != nullptr; }
  /// Total length from base to tip (m).
  double length() const;
};

/// |h| <= this (m) counts as contact (model.md § Surface constraint).
inline constexpr double kContactTolerance = 1e-9;

}  // namespace cathplan
