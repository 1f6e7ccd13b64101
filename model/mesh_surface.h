// A closed triangle mesh as a smooth implicit surface (contact.md § One surface, any shape).
//
// The mesh is read from a file (OBJ or STL, coordinates in metres) or taken inline
// (vertices, faces), checked to be closed, manifold, consistently oriented, not inverted and
// free of zero-area triangles, and replaced by a C^2 function h with the properties of
// model/surface.h whose zero set lies within `smoothing` of the triangles:
//
//   d(x)  the signed distance to the triangles (negative inside the solid), sampled on a
//         grid of spacing s over a box around the mesh: exact within 3 s of the triangles
//         (each node's nearest triangle, the sign from its angle-weighted pseudonormal),
//         beyond by handing nearest triangles on from node to node;
//   g(x)  the tensor-product quintic B-spline (C^4) whose coefficients are those samples
//         with a Laplacian correction, c = d - (sigma^2 / 2) Laplacian_s d (sigma^2 = s^2 / 2,
//         the variance of the quintic kernel): a local quasi-interpolant, exact to O(s^4)
//         where d is smooth, a smoothing of it over about s where the mesh bends at an edge;
//   h(x)  = sigma_free g / phi(|grad g|^2), phi = sqrt where |grad g| >= 1/2 (everywhere
//         near the surface: there |grad h| = 1 exactly on g = 0) and a positive C^2
//         continuation of it below (near the medial axis, far from the surface): C^3 (C^2
//         at that knee). The grid's box reaches max(10 s, a tenth of the mesh's diagonal)
//         beyond the mesh's box; over its outer 4 s (at least 2 s away from the mesh's box) h
//         is blended (C^2, smootherstep) into sigma_free (|x - c| - r0), c the mesh box's
//         centre and r0 half its smallest extent, which is h beyond: finite, of the right
//         sign, growing away from the mesh, so that Project() and the solvers come back.
// sigma_free = +1 when the free side is inside the solid (`inside`), -1 outside.
// approximation_error() is measured after the build: the largest distance found between
// the zero set and the triangles (MeshSurfaceInfo; README § Meshes).
#pragma once

#include <memory>
#include <string>

#include "cathplan/v1/cathplan.pb.h"
#include "model/surface.h"

namespace cathplan {

/// The most triangles a mesh may have unless told otherwise (files and inline alike).
inline constexpr int kMaxMeshTriangles = 200000;
/// The largest mesh file read (bytes).
inline constexpr long kMaxMeshFileBytes = 64L << 20;

/// How a mesh surface is built. The defaults are what model files get.
struct MeshSurfaceOptions {
  /// Grid spacing s (m); 0: chosen from `smoothing` (where the mesh bends by an angle a at
  /// an edge the zero set rounds it off by about a s / 2, so s = 2 smoothing / a for the
  /// largest a, at most a twelfth of the mesh's smallest extent), halved until the measured
  /// approximation error is within smoothing. Given: used as it is (and the build fails
  /// when the error is more than smoothing).
  double grid_spacing = 0.0;
  /// The most triangles accepted (a server passes its own limit).
  int max_triangles = kMaxMeshTriangles;
  /// Take a build of the same mesh from the last few (off: always build; benchmarks).
  bool use_cache = true;
};

/// What one build did (for benchmarks and the README's numbers).
struct MeshSurfaceInfo {
  int vertices = 0;                  // after merging coincident vertices
  int triangles = 0;
  double max_dihedral_turn = 0.0;    // (rad) the largest angle between neighbours' normals
  double grid_spacing = 0.0;         // s (m) of the grid finally used
  long grid_nodes = 0;               // nodes of the grid
  long exact_nodes = 0;              // nodes within 3 s of the triangles (d exact there)
  double approximation_error = 0.0;  // (m), as approximation_error()
  double read_seconds = 0.0;         // reading, checking, the AABB tree
  double build_seconds = 0.0;        // the grid, the spline and the error measurement
  bool cached = false;               // taken from the last few builds (build_seconds 0)
};

/// Validates `mesh` (field names "surface.mesh.*" in *error, or the file's name) and builds
/// its surface. `allow_files`: whether `mesh.file` may be read (relative to `base_dir`,
/// confined to it: no absolute path, no `..`, no symbolic link out of it); a model that
/// arrived over the network must carry its mesh inline.
bool MakeMeshSurface(const v1::Mesh& mesh, bool inside, bool allow_files,
                     const std::string& base_dir, std::unique_ptr<Surface>* out,
                     std::string* error);

/// The same with build options; *info (optional) receives what the build measured.
bool MakeMeshSurface(const v1::Mesh& mesh, bool inside, bool allow_files,
                     const std::string& base_dir, const MeshSurfaceOptions& options,
                     std::unique_ptr<Surface>* out, std::string* error,
                     MeshSurfaceInfo* info = nullptr);

}  // namespace cathplan
