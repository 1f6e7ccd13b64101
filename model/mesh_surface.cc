// The mesh surface (model/mesh_surface.h). This is the one translation unit that includes
// CGAL and assimp: their headers are heavy, and both stay PRIVATE to cathplan_model.
#include "model/mesh_surface.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cctype>
#include <cerrno>
#include <chrono>
#include <climits>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <list>
#include <map>
#include <mutex>
#include <vector>

#include <CGAL/AABB_traits.h>
#include <CGAL/AABB_tree.h>
#include <CGAL/AABB_triangle_primitive.h>
#include <CGAL/Simple_cartesian.h>
#include <assimp/IOStream.hpp>
#include <assimp/IOSystem.hpp>
#include <assimp/Importer.hpp>
#include <assimp/postprocess.h>
#include <assimp/scene.h>

namespace cathplan {
namespace {

using Clock = std::chrono::steady_clock;
using Vec3i = Eigen::Vector3i;

double Seconds(Clock::time_point since) {
  return std::chrono::duration<double>(Clock::now() - since).count();
}

bool Fail(std::string* error, const std::string& what) {
  *error = what;
  return false;
}

std::string Number(double x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.6g", x);
  return buf;
}

std::string FormatPoint(const Vec3& p) {
  return "(" + Number(p.x()) + ", " + Number(p.y()) + ", " + Number(p.z()) + ")";
}

// ---------------------------------------------------------------------------------------
// Reading.

struct TriangleMesh {
  std::vector<Vec3> vertices;
  std::vector<Vec3i> faces;
};

// Where errors point: the file, or the inline fields. Inline meshes name vertices by their
// index in `vertices`; a file's are named by position (its own numbering is lost to STL).
struct Origin {
  std::string what;  // "surface.mesh" or "surface.mesh.file 'chamber.obj'"
  bool from_file = false;
  std::string Vertex(const TriangleMesh& m, int v) const {
    return from_file ? FormatPoint(m.vertices[v]) : std::to_string(v);
  }
};

// assimp must not open any file but the one we hand it in memory: an OBJ names material
// libraries (`mtllib`) that could lie anywhere. Every other open fails (assimp then goes on
// with default materials, which we do not use).
class NoFiles final : public Assimp::IOSystem {
 public:
  bool Exists(const char*) const override { return false; }
  char getOsSeparator() const override { return '/'; }
  Assimp::IOStream* Open(const char*, const char*) override { return nullptr; }
  void Close(Assimp::IOStream* stream) override { delete stream; }
};

std::string Lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

// Resolves `file` inside `base_dir` (contact.md: relative to the model file, confined to
// its folder) and reads it whole, with the size cap.
bool ReadConfined(const std::string& file, const std::string& base_dir, const Origin& origin,
                  std::string* bytes, std::string* error) {
  if (file.find('\0') != std::string::npos) {
    return Fail(error, origin.what + " must not contain a NUL character");
  }
  if (file[0] == '/') {
    return Fail(error, origin.what + " must be a path relative to the model file's folder "
                                     "(not an absolute path)");
  }
  for (size_t start = 0; start <= file.size();) {
    const size_t slash = std::min(file.find('/', start), file.size());
    if (file.compare(start, slash - start, "..") == 0 && slash - start == 2) {
      return Fail(error, origin.what + " must stay inside the model file's folder (no '..')");
    }
    start = slash + 1;
  }
  char base_real[PATH_MAX], file_real[PATH_MAX];
  if (!realpath(base_dir.empty() ? "." : base_dir.c_str(), base_real)) {
    return Fail(error, origin.what + ": cannot open the model file's folder '" + base_dir +
                           "' (" + std::strerror(errno) + ")");
  }
  const std::string joined = std::string(base_real) + "/" + file;
  if (!realpath(joined.c_str(), file_real)) {
    return Fail(error, origin.what + ": cannot read it (" + std::strerror(errno) + ")");
  }
  const std::string root = std::string(base_real) == "/" ? "/" : std::string(base_real) + "/";
  if (std::string(file_real).compare(0, root.size(), root) != 0) {
    return Fail(error, origin.what + " leads outside the model file's folder (through a "
                                     "symbolic link)");
  }
  const int fd = open(file_real, O_RDONLY | O_CLOEXEC);
  if (fd < 0) return Fail(error, origin.what + ": cannot read it (" + std::strerror(errno) + ")");
  struct stat st;
  bool ok = fstat(fd, &st) == 0;
  if (ok && !S_ISREG(st.st_mode)) {
    close(fd);
    return Fail(error, origin.what + " is not a regular file");
  }
  if (ok && st.st_size > kMaxMeshFileBytes) {
    close(fd);
    return Fail(error, origin.what + " has " + std::to_string(st.st_size) +
                           " bytes, more than the limit of " + std::to_string(kMaxMeshFileBytes));
  }
  if (ok) {
    bytes->resize(static_cast<size_t>(st.st_size));
    size_t done = 0;
    while (ok && done < bytes->size()) {
      const ssize_t got = read(fd, &(*bytes)[done], bytes->size() - done);
      if (got < 0 && errno == EINTR) continue;
      ok = got > 0;
      if (ok) done += static_cast<size_t>(got);
    }
  }
  const int read_errno = errno;
  close(fd);
  if (!ok) return Fail(error, origin.what + ": cannot read it (" + std::strerror(read_errno) + ")");
  return true;
}

// Merges vertices at exactly the same position (an STL stores every triangle's corners
// apart; assimp's own merging also compares normals, so it would not join them).
struct PositionLess {
  bool operator()(const Vec3& a, const Vec3& b) const {
    return std::lexicographical_compare(a.data(), a.data() + 3, b.data(), b.data() + 3);
  }
};

bool ReadMeshFile(const v1::Mesh& mesh, const std::string& base_dir, const Origin& origin,
                  int max_triangles, TriangleMesh* out, std::string* error) {
  const std::string& file = mesh.file();
  const size_t dot = file.find_last_of('.');
  const std::string ext = dot == std::string::npos ? "" : Lower(file.substr(dot + 1));
  if (ext != "obj" && ext != "stl") {
    return Fail(error, origin.what + " must be an OBJ (.obj) or STL (.stl) file");
  }
  std::string bytes;
  if (!ReadConfined(file, base_dir, origin, &bytes, error)) return false;
  if (bytes.empty()) return Fail(error, origin.what + " is empty");

  Assimp::Importer importer;
  importer.SetIOHandler(new NoFiles);  // the importer owns it
  const aiScene* scene =
      importer.ReadFileFromMemory(bytes.data(), bytes.size(), aiProcess_Triangulate, ext.c_str());
  if (!scene) {
    return Fail(error, origin.what + " is not a readable " + (ext == "obj" ? "OBJ" : "STL") +
                           " file (" + importer.GetErrorString() + ")");
  }
  std::map<Vec3, int, PositionLess> index;
  long triangles = 0, others = 0;
  for (unsigned m = 0; m < scene->mNumMeshes; ++m) {
    const aiMesh* am = scene->mMeshes[m];
    for (unsigned f = 0; f < am->mNumFaces; ++f) {
      if (am->mFaces[f].mNumIndices == 3) ++triangles; else ++others;
    }
  }
  if (triangles == 0 && others == 0) {
    return Fail(error, origin.what + " is not a readable " + (ext == "obj" ? "OBJ" : "STL") +
                           " file (there are no triangles in it)");
  }
  if (others > 0) {
    return Fail(error, origin.what + " has " + std::to_string(others) +
                           " faces that are points or lines, not triangles");
  }
  if (triangles > max_triangles) {
    return Fail(error, origin.what + " has " + std::to_string(triangles) +
                           " triangles, more than the limit of " + std::to_string(max_triangles));
  }
  for (unsigned m = 0; m < scene->mNumMeshes; ++m) {
    const aiMesh* am = scene->mMeshes[m];
    for (unsigned f = 0; f < am->mNumFaces; ++f) {
      Vec3i face;
      for (int c = 0; c < 3; ++c) {
        const aiVector3D& v = am->mVertices[am->mFaces[f].mIndices[c]];
        const Vec3 p(v.x, v.y, v.z);
        if (!p.allFinite()) {
          return Fail(error, origin.what + " has a vertex that is not a finite number");
        }
        auto it = index.emplace(p, static_cast<int>(out->vertices.size())).first;
        if (it->second == static_cast<int>(out->vertices.size())) out->vertices.push_back(p);
        face[c] = it->second;
      }
      out->faces.push_back(face);
    }
  }
  return true;
}

bool ReadInline(const v1::Mesh& mesh, int max_triangles, TriangleMesh* out, std::string* error) {
  const int nv = mesh.vertices_size(), nf = mesh.faces_size();
  if (nv % 3 != 0) {
    return Fail(error, "surface.mesh.vertices must have a multiple of 3 numbers (it has " +
                           std::to_string(nv) + ")");
  }
  if (nf % 3 != 0) {
    return Fail(error, "surface.mesh.faces must have a multiple of 3 indices (it has " +
                           std::to_string(nf) + ")");
  }
  if (nf / 3 > max_triangles) {
    return Fail(error, "surface.mesh.faces has " + std::to_string(nf / 3) +
                           " triangles, more than the limit of " + std::to_string(max_triangles));
  }
  if (nv / 3 > 3 * max_triangles) {
    return Fail(error, "surface.mesh.vertices has " + std::to_string(nv / 3) +
                           " vertices, more than the limit of " +
                           std::to_string(3 * max_triangles));
  }
  for (int i = 0; i < nv; ++i) {
    if (!std::isfinite(mesh.vertices(i))) {
      return Fail(error, "surface.mesh.vertices[" + std::to_string(i) + "] must be a finite number");
    }
  }
  for (int i = 0; i < nf; ++i) {
    if (mesh.faces(i) >= static_cast<uint32_t>(nv / 3)) {
      return Fail(error, "surface.mesh.faces[" + std::to_string(i) + "] = " +
                             std::to_string(mesh.faces(i)) + " is out of range (the mesh has " +
                             std::to_string(nv / 3) + " vertices)");
    }
  }
  out->vertices.resize(nv / 3);
  for (int v = 0; v < nv / 3; ++v) {
    out->vertices[v] = Vec3(mesh.vertices(3 * v), mesh.vertices(3 * v + 1), mesh.vertices(3 * v + 2));
  }
  out->faces.resize(nf / 3);
  for (int f = 0; f < nf / 3; ++f) {
    out->faces[f] = Vec3i(static_cast<int>(mesh.faces(3 * f)), static_cast<int>(mesh.faces(3 * f + 1)),
                          static_cast<int>(mesh.faces(3 * f + 2)));
  }
  return true;
}

// ---------------------------------------------------------------------------------------
// Checking: the topology every later step relies on.

// A triangle whose doubled area is below this times the square of the mesh's size is
// degenerate (zero area to round-off in its vertices).
constexpr double kDegenerateArea = 1e-12;

struct Topology {
  std::vector<std::array<int, 2>> edges;   // undirected, each once
  std::vector<std::array<int, 3>> face_edges;  // edge of (v0 v1), (v1 v2), (v2 v0)
};

bool CheckMesh(const TriangleMesh& m, const Origin& origin, Topology* topo, std::string* error) {
  const int nf = static_cast<int>(m.faces.size());
  if (nf < 4) {
    return Fail(error, origin.what + " has " + std::to_string(nf) +
                           " triangles; a closed mesh has at least 4");
  }
  Eigen::AlignedBox3d box;
  for (const Vec3i& f : m.faces) {
    for (int c = 0; c < 3; ++c) box.extend(m.vertices[f[c]]);
  }
  const double size = box.diagonal().norm();
  int degenerate = 0, first_degenerate = -1;
  for (int f = 0; f < nf; ++f) {
    const Vec3i& t = m.faces[f];
    const Vec3& a = m.vertices[t[0]];
    const double area2 = (m.vertices[t[1]] - a).cross(m.vertices[t[2]] - a).norm();
    if (t[0] == t[1] || t[1] == t[2] || t[2] == t[0] || !(area2 > kDegenerateArea * size * size)) {
      if (degenerate++ == 0) first_degenerate = f;
    }
  }
  if (degenerate > 0) {
    const Vec3i& t = m.faces[first_degenerate];
    return Fail(error, origin.what + ": " + std::to_string(degenerate) +
                           " degenerate (zero-area) triangles, e.g. face " +
                           std::to_string(first_degenerate) + " (vertices " +
                           origin.Vertex(m, t[0]) + ", " + origin.Vertex(m, t[1]) + ", " +
                           origin.Vertex(m, t[2]) + ")");
  }

  // Every directed edge (a -> b) of every face, sorted by its undirected key.
  struct Directed {
    int lo, hi;
    bool forward;  // a < b
    int face, corner;
  };
  std::vector<Directed> directed;
  directed.reserve(3 * nf);
  for (int f = 0; f < nf; ++f) {
    for (int c = 0; c < 3; ++c) {
      const int a = m.faces[f][c], b = m.faces[f][(c + 1) % 3];
      directed.push_back({std::min(a, b), std::max(a, b), a < b, f, c});
    }
  }
  std::sort(directed.begin(), directed.end(), [](const Directed& x, const Directed& y) {
    return x.lo != y.lo ? x.lo < y.lo : x.hi != y.hi ? x.hi < y.hi : x.face < y.face;
  });
  int open = 0, nonmanifold = 0, misoriented = 0;
  std::array<int, 2> first_open{}, first_nonmanifold{}, first_misoriented{};
  topo->edges.clear();
  topo->face_edges.assign(nf, {-1, -1, -1});
  for (size_t i = 0; i < directed.size();) {
    size_t j = i;
    while (j < directed.size() && directed[j].lo == directed[i].lo && directed[j].hi == directed[i].hi) ++j;
    const std::array<int, 2> e{directed[i].lo, directed[i].hi};
    const size_t count = j - i;
    if (count == 1) {
      if (open++ == 0) first_open = e;
    } else if (count > 2) {
      if (nonmanifold++ == 0) first_nonmanifold = e;
    } else if (directed[i].forward == directed[i + 1].forward) {
      if (misoriented++ == 0) first_misoriented = e;
    }
    const int id = static_cast<int>(topo->edges.size());
    topo->edges.push_back(e);
    for (size_t k = i; k < j; ++k) topo->face_edges[directed[k].face][directed[k].corner] = id;
    i = j;
  }
  auto between = [&](const std::array<int, 2>& e) {
    return "between vertices " + origin.Vertex(m, e[0]) + " and " + origin.Vertex(m, e[1]);
  };
  if (nonmanifold > 0) {
    return Fail(error, origin.what + ": " + std::to_string(nonmanifold) +
                           " non-manifold edges (shared by more than two triangles), e.g. " +
                           between(first_nonmanifold));
  }
  if (open > 0) {
    return Fail(error, origin.what + ": " + std::to_string(open) +
                           " open edges (the mesh is not closed), e.g. " + between(first_open));
  }
  if (misoriented > 0) {
    return Fail(error, origin.what + ": " + std::to_string(misoriented) +
                           " edges where two triangles meet with opposite orientations (the "
                           "faces are not consistently oriented), e.g. " +
                           between(first_misoriented));
  }
  // Signed volume (divergence theorem): positive when the faces are counter-clockwise seen
  // from outside.
  double volume = 0.0;
  const Vec3 c = box.center();
  for (const Vec3i& t : m.faces) {
    volume += (m.vertices[t[0]] - c).dot((m.vertices[t[1]] - c).cross(m.vertices[t[2]] - c)) / 6.0;
  }
  if (!(volume > 0.0)) {
    return Fail(error, origin.what + " is inverted: its signed volume is " + Number(volume) +
                           " m^3 (faces must be counter-clockwise seen from outside; reverse "
                           "the order of every face's vertices)");
  }
  return true;
}

// ---------------------------------------------------------------------------------------
// The exact signed distance to the triangles.

using Kernel = CGAL::Simple_cartesian<double>;
using CgalPoint = Kernel::Point_3;
using CgalTriangle = Kernel::Triangle_3;
using TriangleIterator = std::vector<CgalTriangle>::const_iterator;
using Primitive = CGAL::AABB_triangle_primitive<Kernel, TriangleIterator>;
using AabbTree = CGAL::AABB_tree<CGAL::AABB_traits<Kernel, Primitive>>;
using Hint = AabbTree::Point_and_primitive_id;

enum class Feature { kFace, kEdge, kVertex };

// The point of triangle (a, b, c) nearest p and the feature it lies on (Ericson, Real-Time
// Collision Detection § 5.1.5): corner 0/1/2 for a vertex, edge (k, k+1) for an edge.
Vec3 ClosestOnTriangle(const Vec3& p, const Vec3& a, const Vec3& b, const Vec3& c,
                       Feature* feature, int* which) {
  const Vec3 ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0.0 && d2 <= 0.0) {
    *feature = Feature::kVertex, *which = 0;
    return a;
  }
  const Vec3 bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0.0 && d4 <= d3) {
    *feature = Feature::kVertex, *which = 1;
    return b;
  }
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0) {
    *feature = Feature::kEdge, *which = 0;
    return a + ab * (d1 / (d1 - d3));
  }
  const Vec3 cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0.0 && d5 <= d6) {
    *feature = Feature::kVertex, *which = 2;
    return c;
  }
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0) {
    *feature = Feature::kEdge, *which = 2;
    return a + ac * (d2 / (d2 - d6));
  }
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0) {
    *feature = Feature::kEdge, *which = 1;
    return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
  }
  const double denom = 1.0 / (va + vb + vc);
  *feature = Feature::kFace, *which = 0;
  return a + ab * (vb * denom) + ac * (vc * denom);
}

// The triangles, their AABB tree and the angle-weighted pseudonormals that give the sign of
// the distance (Baerentzen and Aanaes, IEEE TVCG 11(3), 2005: exact for a closed,
// consistently oriented manifold mesh).
class Triangles {
 public:
  Triangles(TriangleMesh mesh, const Topology& topo) : mesh_(std::move(mesh)) {
    const int nf = static_cast<int>(mesh_.faces.size());
    face_normal_.resize(nf);
    vertex_normal_.assign(mesh_.vertices.size(), Vec3::Zero());
    edge_normal_.assign(topo.edges.size(), Vec3::Zero());
    face_edges_ = topo.face_edges;
    edges_ = topo.edges;
    cgal_.reserve(nf);
    for (int f = 0; f < nf; ++f) {
      const Vec3i& t = mesh_.faces[f];
      const Vec3 p[3] = {mesh_.vertices[t[0]], mesh_.vertices[t[1]], mesh_.vertices[t[2]]};
      const Vec3 n = (p[1] - p[0]).cross(p[2] - p[0]).normalized();
      face_normal_[f] = n;
      for (int c = 0; c < 3; ++c) {
        const Vec3 u = p[(c + 1) % 3] - p[c], w = p[(c + 2) % 3] - p[c];
        const double angle = std::atan2(u.cross(w).norm(), u.dot(w));
        vertex_normal_[t[c]] += angle * n;
        edge_normal_[face_edges_[f][c]] += n;
      }
      cgal_.emplace_back(CgalPoint(p[0].x(), p[0].y(), p[0].z()),
                         CgalPoint(p[1].x(), p[1].y(), p[1].z()),
                         CgalPoint(p[2].x(), p[2].y(), p[2].z()));
      box_.extend(p[0]), box_.extend(p[1]), box_.extend(p[2]);
    }
    tree_.insert(cgal_.cbegin(), cgal_.cend());
    tree_.build();
    tree_.accelerate_distance_queries();  // built now: later const queries only read
  }

  const TriangleMesh& mesh() const { return mesh_; }
  const Eigen::AlignedBox3d& box() const { return box_; }
  const std::vector<std::array<int, 2>>& edges() const { return edges_; }

  /// The signed distance d (m, negative inside the solid) at x. `hint_face`, when given,
  /// is a nearby query's nearest triangle (or -1) and receives this one's.
  double Signed(const Vec3& x, int* hint_face = nullptr) const {
    const CgalPoint q(x.x(), x.y(), x.z());
    int f;
    if (hint_face && *hint_face >= 0) {
      // The hint's point bounds the search: the hinted triangle's point nearest x.
      const Vec3i& t = mesh_.faces[*hint_face];
      Feature feature;
      int which;
      const Vec3 c = ClosestOnTriangle(x, mesh_.vertices[t[0]], mesh_.vertices[t[1]],
                                       mesh_.vertices[t[2]], &feature, &which);
      const Hint hint(CgalPoint(c.x(), c.y(), c.z()), cgal_.cbegin() + *hint_face);
      f = static_cast<int>(tree_.closest_point_and_primitive(q, hint).second - cgal_.cbegin());
    } else {
      f = static_cast<int>(tree_.closest_point_and_primitive(q).second - cgal_.cbegin());
    }
    if (hint_face) *hint_face = f;
    return SignedTo(x, f);
  }

  /// The distance from x to triangle f, signed by the pseudonormal of its nearest feature
  /// (the signed distance to the mesh when f is the nearest triangle).
  double SignedTo(const Vec3& x, int f) const {
    const Vec3i& t = mesh_.faces[f];
    Feature feature;
    int which;
    const Vec3 c = ClosestOnTriangle(x, mesh_.vertices[t[0]], mesh_.vertices[t[1]],
                                     mesh_.vertices[t[2]], &feature, &which);
    const Vec3& pseudo = feature == Feature::kFace   ? face_normal_[f]
                         : feature == Feature::kEdge ? edge_normal_[face_edges_[f][which]]
                                                     : vertex_normal_[t[which]];
    const Vec3 r = x - c;
    return r.dot(pseudo) >= 0.0 ? r.norm() : -r.norm();
  }

  /// The distance (m) from x to triangle f.
  double DistanceTo(const Vec3& x, int f) const {
    const Vec3i& t = mesh_.faces[f];
    Feature feature;
    int which;
    return (x - ClosestOnTriangle(x, mesh_.vertices[t[0]], mesh_.vertices[t[1]],
                                  mesh_.vertices[t[2]], &feature, &which))
        .norm();
  }

  const Vec3& FaceNormal(int f) const { return face_normal_[f]; }
  int FaceEdge(int f, int corner) const { return face_edges_[f][corner]; }

  /// The largest angle (rad) between the normals of two triangles that share an edge.
  double MaxDihedralTurn() const {
    std::vector<int> first(edges_.size(), -1);
    double turn = 0.0;
    for (size_t f = 0; f < mesh_.faces.size(); ++f) {
      for (int c = 0; c < 3; ++c) {
        int& other = first[face_edges_[f][c]];
        if (other < 0) {
          other = static_cast<int>(f);
        } else {
          const Vec3& a = face_normal_[other];
          const Vec3& b = face_normal_[f];
          turn = std::max(turn, std::atan2(a.cross(b).norm(), a.dot(b)));
        }
      }
    }
    return turn;
  }

 private:
  TriangleMesh mesh_;
  std::vector<Vec3> face_normal_, vertex_normal_, edge_normal_;
  std::vector<std::array<int, 3>> face_edges_;
  std::vector<std::array<int, 2>> edges_;
  std::vector<CgalTriangle> cgal_;
  AabbTree tree_;
  Eigen::AlignedBox3d box_;
};

// ---------------------------------------------------------------------------------------
// The quintic B-spline.

// The uniform quintic B-spline's six pieces on t in [0, 1): weight of node i - 2 + a at
// x = i + t, as polynomial coefficients of t^0..t^5, times 120.
constexpr double kQuintic[6][6] = {
    {1, -5, 10, -10, 5, -1},   {26, -50, 20, 20, -20, 5}, {66, 0, -60, 0, 30, -10},
    {26, 50, 20, -20, -20, 10}, {1, 5, 10, 10, 5, -5},     {0, 0, 0, 0, 0, 1},
};

// The six weights and their derivatives of orders 0..order in x (grid units scaled by
// 1/spacing^k): basis[k][a].
void QuinticBasis(double t, int order, double inv_spacing, double basis[4][6]) {
  for (int a = 0; a < 6; ++a) {
    const double* c = kQuintic[a];
    // Horner for the polynomial and its first three derivatives (divided by k!).
    double p0 = c[5], p1 = 0.0, p2 = 0.0, p3 = 0.0;
    for (int k = 4; k >= 0; --k) {
      p3 = p3 * t + p2;
      p2 = p2 * t + p1;
      p1 = p1 * t + p0;
      p0 = p0 * t + c[k];
    }
    basis[0][a] = p0 / 120.0;
    if (order >= 1) basis[1][a] = p1 / 120.0 * inv_spacing;
    if (order >= 2) basis[2][a] = 2.0 * p2 / 120.0 * inv_spacing * inv_spacing;
    if (order >= 3) basis[3][a] = 6.0 * p3 / 120.0 * inv_spacing * inv_spacing * inv_spacing;
  }
}

// g and its derivatives at one point.
struct Jet {
  double g = 0.0;
  Vec3 G = Vec3::Zero();  // grad g
  Mat3 H = Mat3::Zero();  // Hess g
  Mat3 TG = Mat3::Zero(); // sum_k G_k d^3 g / dx_i dx_j dx_k
};

// d is exact (an AABB query) on the nodes within this many spacings of a triangle's box,
// which holds every node within that distance of the triangles: a wall that parts inside
// from outside, so that the nodes beyond take their sign from their neighbours.
constexpr double kExactBand = 3.0;
// The grid reaches this far beyond the mesh's box: the larger of so many spacings and so
// much of its diagonal. The spline is defined up to 3 (low side) or 4 to 5 (high side)
// spacings from the grid's edge, and blended into the far field over the kShell spacings
// inside that: h is the normalised spline alone to at least kPadSpacings - 4 - kShell = 2
// spacings beyond the mesh's box.
constexpr double kPadSpacings = 10.0;
constexpr double kPadFraction = 0.1;
constexpr double kShell = 4.0;
// The dense grid is bounded (memory: 4 bytes a node, and the build's 16).
constexpr long kMaxGridNodes = 1L << 22;
// phi(s) = sqrt(s) for |grad g|^2 = s >= kPhiKnee; below, the quadratic continuation that
// keeps phi, phi', phi'' continuous and phi >= 0.375 sqrt(kPhiKnee) > 0.
constexpr double kPhiKnee = 0.25;

class Grid {
 public:
  // Samples d on every node of a box around the mesh: exactly within kExactBand spacings
  // of the triangles, and beyond by passing each node's nearest triangle on to its
  // neighbours in breadth-first order (the distance to the best of its neighbours'
  // nearest triangles: exact where one of them is the nearest, an upper bound elsewhere;
  // only the far field, which the spline needs but the zero set does not). False when the
  // grid would have more than kMaxGridNodes nodes (*nodes says how many).
  bool Build(const Triangles& tri, double spacing, long* nodes, long* exact,
             std::vector<std::pair<Vec3, int>>* near) {
    spacing_ = spacing;
    inv_ = 1.0 / spacing;
    const double pad = std::max(kPadSpacings * spacing, kPadFraction * tri.box().diagonal().norm());
    origin_ = tri.box().min() - Vec3::Constant(pad);
    const Vec3 extent = tri.box().sizes() + Vec3::Constant(2.0 * pad);
    double total_real = 1.0;
    for (int a = 0; a < 3; ++a) {
      const double na = std::ceil(extent[a] * inv_) + 1.0;
      total_real *= na;
      n_[a] = static_cast<int>(std::min(na, 1e9));
    }
    *nodes = static_cast<long>(std::min(total_real, 1e18));
    if (total_real > static_cast<double>(kMaxGridNodes)) return false;
    const long total = *nodes;
    const long stride[3] = {1, n_[0], static_cast<long>(n_[0]) * n_[1]};
    // The valid region of the spline: every coefficient it needs is an interior node's.
    lo_ = origin_ + Vec3::Constant(3.0 * spacing);
    for (int a = 0; a < 3; ++a) hi_[a] = origin_[a] + (n_[a] - 5) * spacing;

    std::vector<double> d(total, 0.0);
    std::vector<int> face(total, -1);
    std::vector<unsigned char> state(total, 0);  // 0 unseen, 1 queued, 2 final
    std::vector<long> queue;
    // The band: every triangle against the nodes of its box grown by kExactBand spacings,
    // each node keeping its nearest triangle (Bridson's narrow-band rasterisation). A node
    // within kExactBand s of the mesh meets its nearest triangle here, so its d is exact.
    const TriangleMesh& m = tri.mesh();
    const double band = kExactBand * spacing;
    for (size_t f = 0; f < m.faces.size(); ++f) {
      const Vec3i& t = m.faces[f];
      Eigen::AlignedBox3d box;
      for (int c = 0; c < 3; ++c) box.extend(m.vertices[t[c]]);
      const Vec3 lo = (box.min() - origin_) * inv_ - Vec3::Constant(kExactBand);
      const Vec3 hi = (box.max() - origin_) * inv_ + Vec3::Constant(kExactBand);
      const Vec3 normal = tri.FaceNormal(static_cast<int>(f));
      const Vec3& a = m.vertices[t[0]];
      for (int k = static_cast<int>(std::ceil(lo.z())); k <= static_cast<int>(hi.z()); ++k) {
        for (int j = static_cast<int>(std::ceil(lo.y())); j <= static_cast<int>(hi.y()); ++j) {
          for (int i = static_cast<int>(std::ceil(lo.x())); i <= static_cast<int>(hi.x()); ++i) {
            const long node = Index(i, j, k);
            const Vec3 x = Position(node);
            if (std::abs(normal.dot(x - a)) > band) continue;  // too far from its plane
            const double dist = tri.DistanceTo(x, static_cast<int>(f));
            if (dist > band || (state[node] && dist >= d[node])) continue;
            if (!state[node]) queue.push_back(node);
            state[node] = 2;
            d[node] = dist;
            face[node] = static_cast<int>(f);
          }
        }
      }
    }
    for (long node : queue) {
      d[node] = tri.SignedTo(Position(node), face[node]);
      if (std::abs(d[node]) <= 0.5 * spacing) near->emplace_back(Position(node), face[node]);
    }
    *exact = static_cast<long>(queue.size());
    for (size_t head = 0; head < queue.size(); ++head) {
      const long node = queue[head];
      state[node] = 2;
      const int ijk[3] = {static_cast<int>(node % n_[0]), static_cast<int>((node / n_[0]) % n_[1]),
                          static_cast<int>(node / stride[2])};
      const double sign = d[node] >= 0.0 ? 1.0 : -1.0;
      for (int a = 0; a < 3; ++a) {
        for (int step : {-1, 1}) {
          if (ijk[a] + step < 0 || ijk[a] + step >= n_[a]) continue;
          const long next = node + step * stride[a];
          if (state[next] == 2 || (state[next] == 1 && face[next] == face[node])) continue;
          const double dist = tri.DistanceTo(Position(next), face[node]);
          if (state[next] == 0 || dist < std::abs(d[next])) {
            d[next] = sign * dist;
            face[next] = face[node];
          }
          if (state[next] == 0) {
            state[next] = 1;
            queue.push_back(next);
          }
        }
      }
    }
    // Coefficients: c = d - (sigma^2 / 2) Laplacian d, sigma^2 = 1/2 grid units squared.
    coef_.assign(total, 0.0f);
    for (int k = 1; k + 1 < n_[2]; ++k) {
      for (int j = 1; j + 1 < n_[1]; ++j) {
        for (int i = 1; i + 1 < n_[0]; ++i) {
          const long node = Index(i, j, k);
          double lap = -6.0 * d[node];
          for (int a = 0; a < 3; ++a) lap += d[node - stride[a]] + d[node + stride[a]];
          coef_[node] = static_cast<float>(d[node] - 0.25 * lap);
        }
      }
    }
    return true;
  }

  // The box where the spline is defined (every coefficient it needs is an interior node's).
  const Vec3& lo() const { return lo_; }
  const Vec3& hi() const { return hi_; }

  // g and its derivatives up to `order` (1 or 3) at x, which must lie in the valid box.
  void Evaluate(const Vec3& x, int order, Jet* jet) const {
    const Vec3 u = (x - origin_) * inv_;
    int base[3];
    double t[3];
    for (int a = 0; a < 3; ++a) {
      base[a] = static_cast<int>(u[a]);
      t[a] = u[a] - base[a];
      base[a] -= 2;
    }
    double bx[4][6], by[4][6], bz[4][6];
    QuinticBasis(t[0], order, inv_, bx);
    QuinticBasis(t[1], order, inv_, by);
    QuinticBasis(t[2], order, inv_, bz);
    // Contract x, then y, then z. X[kx][c][b]: sum over a of bx[kx][a] coef(a, b, c).
    double X[4][6][6];
    for (int c = 0; c < 6; ++c) {
      for (int b = 0; b < 6; ++b) {
        const float* row = &coef_[Index(base[0], base[1] + b, base[2] + c)];
        for (int k = 0; k <= order; ++k) {
          double s = 0.0;
          for (int a = 0; a < 6; ++a) s += bx[k][a] * row[a];
          X[k][c][b] = s;
        }
      }
    }
    // D[kx][ky][kz] for kx + ky + kz <= order.
    double D[4][4][4] = {};
    for (int kx = 0; kx <= order; ++kx) {
      for (int ky = 0; kx + ky <= order; ++ky) {
        double Y[6];
        for (int c = 0; c < 6; ++c) {
          double s = 0.0;
          for (int b = 0; b < 6; ++b) s += by[ky][b] * X[kx][c][b];
          Y[c] = s;
        }
        for (int kz = 0; kx + ky + kz <= order; ++kz) {
          double s = 0.0;
          for (int c = 0; c < 6; ++c) s += bz[kz][c] * Y[c];
          D[kx][ky][kz] = s;
        }
      }
    }
    jet->g = D[0][0][0];
    jet->G = Vec3(D[1][0][0], D[0][1][0], D[0][0][1]);
    if (order >= 3) {
      jet->H << D[2][0][0], D[1][1][0], D[1][0][1],  //
          D[1][1][0], D[0][2][0], D[0][1][1],        //
          D[1][0][1], D[0][1][1], D[0][0][2];
      // T_ijk G_k, with T_ijk = D at the multi-index counting i, j, k.
      for (int i = 0; i < 3; ++i) {
        for (int j = i; j < 3; ++j) {
          double s = 0.0;
          for (int k = 0; k < 3; ++k) {
            int e[3] = {0, 0, 0};
            ++e[i], ++e[j], ++e[k];
            s += D[e[0]][e[1]][e[2]] * jet->G[k];
          }
          jet->TG(i, j) = jet->TG(j, i) = s;
        }
      }
    }
  }

  double spacing() const { return spacing_; }

 private:
  long Index(int i, int j, int k) const {
    return (static_cast<long>(k) * n_[1] + j) * n_[0] + i;
  }
  Vec3 Position(long node) const {
    const long i = node % n_[0], j = (node / n_[0]) % n_[1], k = node / (static_cast<long>(n_[0]) * n_[1]);
    return origin_ + spacing_ * Vec3(static_cast<double>(i), static_cast<double>(j), static_cast<double>(k));
  }

  double spacing_ = 0.0, inv_ = 0.0;
  Vec3 origin_ = Vec3::Zero(), lo_ = Vec3::Zero(), hi_ = Vec3::Zero();
  int n_[3] = {0, 0, 0};
  std::vector<float> coef_;
};

// ---------------------------------------------------------------------------------------
// The surface.

class MeshSurface final : public Surface {
 public:
  MeshSurface(std::shared_ptr<const Triangles> tri, std::shared_ptr<const Grid> grid, bool inside,
              double error = 0.0)
      : tri_(std::move(tri)), grid_(std::move(grid)), sign_(inside ? 1.0 : -1.0), error_(error) {
    shell_width_ = kShell * grid_->spacing();
    shell_lo_ = grid_->lo() + Vec3::Constant(shell_width_);
    shell_hi_ = grid_->hi() - Vec3::Constant(shell_width_);
    center_ = tri_->box().center();
    far_radius_ = 0.5 * tri_->box().sizes().minCoeff();
  }

  SurfaceValue Evaluate(const Vec3& x) const override { return Eval(x, true); }
  double Value(const Vec3& x) const override { return Eval(x, false).h; }
  const char* kind() const override { return "mesh"; }
  double approximation_error() const override { return error_; }

  /// Measures the largest distance between the zero set and the triangles: mesh points
  /// (vertices, edge midpoints, centroids) to the zero set (the length of their Newton
  /// projection, an upper bound) and zero-set points (those projections, and the
  /// projections of the grid nodes within one spacing of the triangles) to the triangles
  /// (exact). False when a projection does not converge.
  /// `near`: grid nodes near the triangles with their nearest triangles (Grid::Build).
  bool MeasureError(const std::vector<std::pair<Vec3, int>>& near) {
    const TriangleMesh& m = tri_->mesh();
    // (point, a triangle it lies on or near): the CGAL query's hint.
    std::vector<std::pair<Vec3, int>> samples;
    samples.reserve(m.vertices.size() + 2 * m.faces.size() + tri_->edges().size() + near.size());
    std::vector<int> vertex_face(m.vertices.size(), -1), edge_face(tri_->edges().size(), -1);
    for (size_t f = 0; f < m.faces.size(); ++f) {
      const Vec3i& t = m.faces[f];
      samples.emplace_back((m.vertices[t[0]] + m.vertices[t[1]] + m.vertices[t[2]]) / 3.0, f);
      for (int c = 0; c < 3; ++c) {
        vertex_face[t[c]] = static_cast<int>(f);
        edge_face[tri_->FaceEdge(static_cast<int>(f), c)] = static_cast<int>(f);
      }
    }
    for (size_t v = 0; v < m.vertices.size(); ++v) {
      if (vertex_face[v] >= 0) samples.emplace_back(m.vertices[v], vertex_face[v]);
    }
    for (size_t e = 0; e < tri_->edges().size(); ++e) {
      const auto& ends = tri_->edges()[e];
      samples.emplace_back(0.5 * (m.vertices[ends[0]] + m.vertices[ends[1]]), edge_face[e]);
    }
    const size_t on_mesh = samples.size();
    samples.insert(samples.end(), near.begin(), near.end());
    double error = 0.0;
    for (size_t k = 0; k < samples.size(); ++k) {
      Vec3 q;
      if (!NewtonProject(samples[k].first, &q)) return false;
      if (k < on_mesh) error = std::max(error, (q - samples[k].first).norm());
      int hint = samples[k].second;
      error = std::max(error, std::abs(tri_->Signed(q, &hint)));
    }
    error_ = error;
    return true;
  }

 private:
  bool NewtonProject(const Vec3& x, Vec3* out) const {
    Vec3 p = x;
    for (int k = 0; k < 50; ++k) {
      const SurfaceValue v = Eval(p, false);
      if (std::abs(v.h) <= 1e-13) {
        *out = p;
        return true;
      }
      const double gg = v.grad.squaredNorm();
      if (!(gg > 0.0) || !std::isfinite(v.h)) return false;
      p -= v.grad * (v.h / gg);
    }
    return false;
  }

  // h, grad h and (when `second`) Hess h: h_n inside the spline's box, blended over the
  // box's outer kShell spacings into F = sign (|x - c| - r0) (c the mesh's box centre, r0 half
  // its smallest extent), which is all there is beyond. In the shell (at least 2 s outside
  // the mesh's box) both have the sign of the outside, so the blend has it too.
  SurfaceValue Eval(const Vec3& x, bool second) const {
    if (!x.allFinite()) {
      SurfaceValue nan;
      nan.h = std::numeric_limits<double>::quiet_NaN();
      nan.grad.setConstant(nan.h);
      return nan;
    }
    // w = 1 - prod_a (1 - W(t_a)), t_a the depth into the shell along axis a (0..1).
    double keep = 1.0;  // prod (1 - W)
    double W[3], dW[3], ddW[3];
    for (int a = 0; a < 3; ++a) {
      const double lo = (shell_lo_[a] - x[a]) / shell_width_, hi = (x[a] - shell_hi_[a]) / shell_width_;
      const double t = std::min(1.0, std::max({0.0, lo, hi}));
      const double dt = t <= 0.0 || t >= 1.0 ? 0.0 : (hi > lo ? 1.0 : -1.0) / shell_width_;
      W[a] = t * t * t * (10.0 + t * (-15.0 + 6.0 * t));
      dW[a] = 30.0 * t * t * (1.0 - t) * (1.0 - t) * dt;
      ddW[a] = 60.0 * t * (1.0 - t) * (1.0 - 2.0 * t) * dt * dt;
      keep *= 1.0 - W[a];
    }
    const SurfaceValue far = keep < 1.0 ? Far(x, second) : SurfaceValue();
    if (keep <= 0.0) return far;
    const SurfaceValue near = Core(x, second);
    if (keep >= 1.0) return near;
    const double w = 1.0 - keep;
    Vec3 Dw;
    Mat3 DDw;
    for (int a = 0; a < 3; ++a) {
      double others = 1.0;
      for (int b = 0; b < 3; ++b) others *= b == a ? 1.0 : 1.0 - W[b];
      Dw[a] = dW[a] * others;
      DDw(a, a) = ddW[a] * others;
      for (int b = 0; b < 3; ++b) {
        if (b == a) continue;
        const int c = 3 - a - b;
        DDw(a, b) = -dW[a] * dW[b] * (1.0 - W[c]);
      }
    }
    SurfaceValue v;
    const double diff = far.h - near.h;
    v.h = near.h + w * diff;
    const Vec3 dgrad = far.grad - near.grad;
    v.grad = near.grad + w * dgrad + diff * Dw;
    if (second) {
      v.hess = near.hess + w * (far.hess - near.hess) + Dw * dgrad.transpose() +
               dgrad * Dw.transpose() + diff * DDw;
    }
    return v;
  }

  SurfaceValue Far(const Vec3& x, bool second) const {
    SurfaceValue v;
    const Vec3 r = x - center_;
    const double rho = r.norm();
    v.h = sign_ * (rho - far_radius_);
    if (rho > 0.0) {
      const Vec3 u = r / rho;
      v.grad = sign_ * u;
      if (second) v.hess = sign_ * (Mat3::Identity() - u * u.transpose()) / rho;
    }
    return v;
  }

  // h_n = sign g / phi(s), s = |G|^2, inside the spline's box. Without `second`, grad is
  // G / phi only (exact where g = 0, enough for the Newton projection).
  SurfaceValue Core(const Vec3& x, bool second) const {
    Jet jet;
    grid_->Evaluate(x, second ? 3 : 1, &jet);
    const double s = jet.G.squaredNorm();
    double phi, dphi, ddphi;
    if (s >= kPhiKnee) {
      phi = std::sqrt(s);
      dphi = 0.5 / phi;
      ddphi = -0.25 / (phi * s);
    } else {
      const double r = std::sqrt(kPhiKnee), ds = s - kPhiKnee;
      const double c = -0.125 / (r * kPhiKnee);
      phi = r + 0.5 / r * ds + c * ds * ds;
      dphi = 0.5 / r + 2.0 * c * ds;
      ddphi = 2.0 * c;
    }
    SurfaceValue v;
    v.h = sign_ * jet.g / phi;
    if (!second) {
      v.grad = sign_ * jet.G / phi;
      return v;
    }
    const Vec3 Ds = 2.0 * jet.H * jet.G;
    const Mat3 DDs = 2.0 * (jet.H * jet.H + jet.TG);
    const Mat3 GDs = jet.G * Ds.transpose();
    const double a = dphi / (phi * phi);
    v.grad = sign_ * (jet.G / phi - jet.g * a * Ds);
    v.hess = sign_ * (jet.H / phi - a * (GDs + GDs.transpose()) -
                      jet.g * ((ddphi / (phi * phi) - 2.0 * dphi * a / phi) * Ds * Ds.transpose() +
                               a * DDs));
    return v;
  }

  std::shared_ptr<const Triangles> tri_;
  std::shared_ptr<const Grid> grid_;
  double sign_;
  double shell_width_ = 0.0;
  Vec3 shell_lo_ = Vec3::Zero(), shell_hi_ = Vec3::Zero();  // the shell lies outside these
  Vec3 center_ = Vec3::Zero();
  double far_radius_ = 0.0;
  double error_ = 0.0;
};

// The automatic grid spacing (README § Meshes): the error of the zero set grows as
// kErrorPerTurn x (largest dihedral turn) x spacing where the mesh bends at an edge; the
// spacing is chosen to keep that within smoothing, and no coarser than a twelfth of the
// mesh's smallest extent (to resolve its shape).
constexpr double kErrorPerTurn = 0.5;
constexpr double kMinTurn = 0.02;  // rad: meshes smoother than this are treated as this
constexpr int kRefinements = 3;    // halvings tried when the measured error is too large

double AutomaticSpacing(const Triangles& tri, double smoothing) {
  const double turn = std::max(tri.MaxDihedralTurn(), kMinTurn);
  return std::min(smoothing / (kErrorPerTurn * turn), tri.box().sizes().minCoeff() / 12.0);
}

// What a build made, shared by every surface built from the same mesh.
struct Built {
  std::shared_ptr<const Triangles> tri;
  std::shared_ptr<const Grid> grid;
  MeshSurfaceInfo info;
};

// The bytes a build depends on: the checked triangles, smoothing and the requested spacing
// (not `inside`, which only signs h).
std::string CacheKey(const TriangleMesh& m, double smoothing, double spacing) {
  std::string key;
  key.reserve(16 + 24 * m.vertices.size() + 12 * m.faces.size());
  key.append(reinterpret_cast<const char*>(&smoothing), sizeof smoothing);
  key.append(reinterpret_cast<const char*>(&spacing), sizeof spacing);
  for (const Vec3& v : m.vertices) key.append(reinterpret_cast<const char*>(v.data()), 3 * sizeof(double));
  for (const Vec3i& f : m.faces) key.append(reinterpret_cast<const char*>(f.data()), 3 * sizeof(int));
  return key;
}

// The last few builds, so that loading the same model again (a server's bundled chamber at
// every start, the same inline mesh in many requests) does not build it again. A build is
// deterministic, so a cached one is the one a new build would make.
class BuildCache {
 public:
  static BuildCache& Get() {
    static BuildCache cache;
    return cache;
  }
  std::shared_ptr<const Built> Find(const std::string& key) {
    std::lock_guard<std::mutex> lock(mu_);
    for (auto it = entries_.begin(); it != entries_.end(); ++it) {
      if (it->first == key) {
        entries_.splice(entries_.begin(), entries_, it);  // most recent first
        return entries_.front().second;
      }
    }
    return nullptr;
  }
  void Add(const std::string& key, std::shared_ptr<const Built> built) {
    std::lock_guard<std::mutex> lock(mu_);
    entries_.emplace_front(key, std::move(built));
    if (entries_.size() > kEntries) entries_.pop_back();
  }

 private:
  static constexpr size_t kEntries = 4;
  std::mutex mu_;
  std::list<std::pair<std::string, std::shared_ptr<const Built>>> entries_;
};

}  // namespace

bool MakeMeshSurface(const v1::Mesh& mesh, bool inside, bool allow_files,
                     const std::string& base_dir, std::unique_ptr<Surface>* out,
                     std::string* error) {
  return MakeMeshSurface(mesh, inside, allow_files, base_dir, MeshSurfaceOptions(), out, error);
}

bool MakeMeshSurface(const v1::Mesh& mesh, bool inside, bool allow_files,
                     const std::string& base_dir, const MeshSurfaceOptions& options,
                     std::unique_ptr<Surface>* out, std::string* error, MeshSurfaceInfo* info) {
  const Clock::time_point t0 = Clock::now();
  const bool has_inline = mesh.vertices_size() > 0 || mesh.faces_size() > 0;
  if (!mesh.file().empty() && has_inline) {
    return Fail(error, "surface.mesh must give either file or vertices and faces, not both");
  }
  if (mesh.file().empty() && !has_inline) {
    return Fail(error, "surface.mesh needs a file, or vertices and faces");
  }
  if (!std::isfinite(mesh.smoothing()) || !(mesh.smoothing() > 0.0)) {
    return Fail(error, "surface.mesh.smoothing must be a number > 0 (m): how far the smooth "
                       "surface may be from the triangles");
  }
  if (!(options.grid_spacing >= 0.0) || !std::isfinite(options.grid_spacing)) {
    return Fail(error, "the mesh's grid spacing must be >= 0 (0: from smoothing)");
  }
  TriangleMesh tm;
  Origin origin;
  if (!mesh.file().empty()) {
    origin.what = "surface.mesh.file '" + mesh.file().substr(0, 200) + "'";
    origin.from_file = true;
    if (!allow_files) {
      return Fail(error, "surface.mesh.file cannot be read here: a model sent to the server "
                         "must carry its mesh inline (send surface.mesh.vertices and "
                         "surface.mesh.faces instead of a file)");
    }
    if (!ReadMeshFile(mesh, base_dir, origin, options.max_triangles, &tm, error)) return false;
  } else {
    origin.what = "surface.mesh";
    if (!ReadInline(mesh, options.max_triangles, &tm, error)) return false;
  }
  Topology topo;
  if (!CheckMesh(tm, origin, &topo, error)) return false;

  // A mesh built before (the same triangles, smoothing and spacing) is taken from the cache.
  const std::string key = CacheKey(tm, mesh.smoothing(), options.grid_spacing);
  if (std::shared_ptr<const Built> built = options.use_cache ? BuildCache::Get().Find(key) : nullptr) {
    if (info) {
      *info = built->info;
      info->read_seconds = Seconds(t0);
      info->build_seconds = 0.0;
      info->cached = true;
    }
    *out = std::make_unique<MeshSurface>(built->tri, built->grid, inside, built->info.approximation_error);
    return true;
  }
  auto tri = std::make_shared<const Triangles>(std::move(tm), topo);
  const double read_seconds = Seconds(t0);

  // The grid: s from smoothing (or as told), halved until within smoothing.
  const double smoothing = mesh.smoothing();
  double spacing = options.grid_spacing > 0.0 ? options.grid_spacing
                                              : AutomaticSpacing(*tri, smoothing);
  const int attempts = options.grid_spacing > 0.0 ? 1 : kRefinements + 1;
  for (int attempt = 0; attempt < attempts; ++attempt, spacing *= 0.5) {
    auto grid = std::make_shared<Grid>();
    long nodes = 0, exact = 0;
    std::vector<std::pair<Vec3, int>> near;
    if (!grid->Build(*tri, spacing, &nodes, &exact, &near)) {
      return Fail(error, origin.what + ": smoothing = " + Number(smoothing) +
                             " m is too fine for a mesh " + Number(tri->box().sizes().maxCoeff()) +
                             " m across (a grid of spacing " + Number(spacing) + " m would need " +
                             std::to_string(nodes) + " nodes, more than " +
                             std::to_string(kMaxGridNodes) + "); use a larger surface.mesh.smoothing");
    }
    auto surface = std::make_unique<MeshSurface>(tri, grid, inside);
    if (!surface->MeasureError(near)) {
      return Fail(error, origin.what + ": the smooth surface could not be built (a point of the "
                                       "mesh does not project onto it: is the mesh "
                                       "self-intersecting, or thinner than " +
                             Number(2.0 * spacing) + " m?)");
    }
    const double measured = surface->approximation_error();
    if (measured <= smoothing) {
      auto built = std::make_shared<Built>();
      built->tri = tri;
      built->grid = grid;
      MeshSurfaceInfo& done = built->info;
      done.vertices = static_cast<int>(tri->mesh().vertices.size());
      done.triangles = static_cast<int>(tri->mesh().faces.size());
      done.max_dihedral_turn = tri->MaxDihedralTurn();
      done.grid_spacing = spacing;
      done.grid_nodes = nodes;
      done.exact_nodes = exact;
      done.approximation_error = measured;
      done.read_seconds = read_seconds;
      done.build_seconds = Seconds(t0) - read_seconds;
      if (info) *info = done;
      BuildCache::Get().Add(key, std::move(built));
      *out = std::move(surface);
      return true;
    }
    if (attempt + 1 == attempts) {
      return Fail(error, origin.what + ": the smooth surface is " + Number(measured) +
                             " m from the triangles on a grid of spacing " + Number(spacing) +
                             " m, more than smoothing = " + Number(smoothing) +
                             " m; use a larger surface.mesh.smoothing");
    }
  }
  return Fail(error, origin.what + ": no grid met the smoothing");  // not reached
}

}  // namespace cathplan
