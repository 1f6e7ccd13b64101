// Triangle meshes for the mesh tests and benchmarks (no GoogleTest here: the benchmarks
// include it too).
#pragma once

#include <array>
#include <cmath>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include <Eigen/Core>

#include "cathplan/v1/cathplan.pb.h"

namespace cathplan::testing {

struct TriMesh {
  std::vector<Eigen::Vector3d> vertices;
  std::vector<std::array<int, 3>> faces;  // counter-clockwise seen from outside

  v1::Mesh ToProto(double smoothing) const {
    v1::Mesh m;
    for (const auto& v : vertices) {
      for (int c = 0; c < 3; ++c) m.add_vertices(v[c]);
    }
    for (const auto& f : faces) {
      for (int c = 0; c < 3; ++c) m.add_faces(static_cast<uint32_t>(f[c]));
    }
    m.set_smoothing(smoothing);
    return m;
  }
};

/// The unit icosahedron subdivided `level` times (20 * 4^level faces), every vertex on the
/// unit sphere, faces counter-clockwise seen from outside.
inline TriMesh Icosphere(int level) {
  const double t = (1.0 + std::sqrt(5.0)) / 2.0;
  TriMesh m;
  for (const auto& v : std::vector<Eigen::Vector3d>{
           {-1, t, 0}, {1, t, 0}, {-1, -t, 0}, {1, -t, 0}, {0, -1, t}, {0, 1, t},
           {0, -1, -t}, {0, 1, -t}, {t, 0, -1}, {t, 0, 1}, {-t, 0, -1}, {-t, 0, 1}}) {
    m.vertices.push_back(v.normalized());
  }
  m.faces = {{0, 11, 5}, {0, 5, 1},  {0, 1, 7},   {0, 7, 10}, {0, 10, 11}, {1, 5, 9}, {5, 11, 4},
             {11, 10, 2}, {10, 7, 6}, {7, 1, 8},  {3, 9, 4},  {3, 4, 2},   {3, 2, 6}, {3, 6, 8},
             {3, 8, 9},  {4, 9, 5},  {2, 4, 11}, {6, 2, 10}, {8, 6, 7},   {9, 8, 1}};
  for (int l = 0; l < level; ++l) {
    std::map<std::pair<int, int>, int> mid;
    auto midpoint = [&](int a, int b) {
      const auto key = std::minmax(a, b);
      auto it = mid.find(key);
      if (it != mid.end()) return it->second;
      m.vertices.push_back((m.vertices[a] + m.vertices[b]).normalized());
      return mid[key] = static_cast<int>(m.vertices.size()) - 1;
    };
    std::vector<std::array<int, 3>> faces;
    for (const auto& f : m.faces) {
      const int a = midpoint(f[0], f[1]), b = midpoint(f[1], f[2]), c = midpoint(f[2], f[0]);
      faces.push_back({f[0], a, c});
      faces.push_back({f[1], b, a});
      faces.push_back({f[2], c, b});
      faces.push_back({a, b, c});
    }
    m.faces = std::move(faces);
  }
  return m;
}

/// An icosphere mapped onto the ellipsoid |diag(radii)^-1 R^T (x - center)| = 1 (radii in m,
/// R maps the ellipsoid's axes to space): every vertex lies on the ellipsoid.
inline TriMesh EllipsoidMesh(int level, const Eigen::Vector3d& radii,
                             const Eigen::Vector3d& center = Eigen::Vector3d::Zero(),
                             const Eigen::Matrix3d& R = Eigen::Matrix3d::Identity()) {
  TriMesh m = Icosphere(level);
  for (auto& v : m.vertices) v = center + R * radii.cwiseProduct(v);
  return m;
}

/// A closed box [lo, hi] of 12 triangles.
inline TriMesh BoxMesh(const Eigen::Vector3d& lo, const Eigen::Vector3d& hi) {
  TriMesh m;
  for (int k = 0; k < 8; ++k) {
    m.vertices.emplace_back(k & 1 ? hi.x() : lo.x(), k & 2 ? hi.y() : lo.y(), k & 4 ? hi.z() : lo.z());
  }
  m.faces = {{0, 2, 1}, {1, 2, 3}, {4, 5, 6}, {5, 7, 6}, {0, 1, 4}, {1, 5, 4},
             {2, 6, 3}, {3, 6, 7}, {0, 4, 2}, {2, 4, 6}, {1, 3, 5}, {3, 7, 5}};
  return m;
}

/// Wavefront OBJ text of m (1-based indices).
inline std::string ToObj(const TriMesh& m) {
  std::string s;
  char buf[128];
  for (const auto& v : m.vertices) {
    std::snprintf(buf, sizeof buf, "v %.17g %.17g %.17g\n", v.x(), v.y(), v.z());
    s += buf;
  }
  for (const auto& f : m.faces) {
    std::snprintf(buf, sizeof buf, "f %d %d %d\n", f[0] + 1, f[1] + 1, f[2] + 1);
    s += buf;
  }
  return s;
}

}  // namespace cathplan::testing
