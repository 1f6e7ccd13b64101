// The mesh surface (model/mesh_surface.h) against independent truth: its derivatives
// against central differences, |grad h| = 1 on the zero set, the zero set against a
// brute-force distance to the triangles, the far field, every bad input's message, the
// file formats against the same mesh inline, and the bundled chamber.
#include <sys/stat.h>
#include <unistd.h>

#include <cstdio>
#include <cstring>
#include <fstream>
#include <map>
#include <random>

#include "kkt/solve.h"
#include "model/mesh_surface.h"
#include "proto/json.h"
#include "tests/fixtures.h"
#include "tests/mesh_fixtures.h"

namespace cathplan {
namespace {

using testing::TriMesh;

::testing::AssertionResult Contains(const std::string& text, const std::string& part) {
  if (text.find(part) != std::string::npos) return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure() << "\"" << text << "\" does not contain \"" << part << "\"";
}
#define EXPECT_CONTAINS(text, part) EXPECT_TRUE(Contains((text), (part)))

// Central differences of grad and Hess with step kStep (m): truncation ~ kStep^2 |d^4 h|,
// with |d^4 h| ~ 1 / s^3 for a grid of spacing s >= 0.3 mm (about 4e10 / m^3): 4e-4 of |Hess|
// ~ 1/R ~ 50 / m at most; round-off ~ eps |grad h| / kStep ~ 2e-9. Both far below
// kDerivativeTolerance, the bound.
constexpr double kStep = 1e-7;
constexpr double kDerivativeTolerance = 1e-6;  // relative to the largest entry
// On the zero set (|h| <= 1e-13 m after a projection) |grad h| = 1 up to |h| |Hess h|.
constexpr double kUnitGradient = 1e-9;
// The grid's coefficients are floats (relative 6e-8 of values up to a few cm): the same
// triangles in another order or from a file may move h by about this (m).
constexpr double kSameMesh = 1e-9;
// assimp (Debian's build) reads coordinates as floats: a file's vertices move by up to
// 4e-9 m at 7 cm from the origin, and h with them, by about the spline's Lipschitz bound.
constexpr double kFloatFile = 1e-7;

// The distance from p to triangle (a, b, c), written apart from the library's (which uses
// Ericson's Voronoi regions): the plane's distance when p projects inside the triangle, else
// the nearest of the three edges.
double SegmentDistance(const Vec3& p, const Vec3& a, const Vec3& b) {
  const Vec3 ab = b - a;
  const double t = std::clamp((p - a).dot(ab) / ab.squaredNorm(), 0.0, 1.0);
  return (p - (a + t * ab)).norm();
}
double TriangleDistance(const Vec3& p, const Vec3& a, const Vec3& b, const Vec3& c) {
  const Vec3 n = (b - a).cross(c - a).normalized();
  const Vec3 q = p - n * n.dot(p - a);
  const bool inside = n.dot((b - a).cross(q - a)) >= 0 && n.dot((c - b).cross(q - b)) >= 0 &&
                      n.dot((a - c).cross(q - c)) >= 0;
  if (inside) return std::abs(n.dot(p - a));
  return std::min({SegmentDistance(p, a, b), SegmentDistance(p, b, c), SegmentDistance(p, c, a)});
}
double MeshDistance(const Vec3& p, const TriMesh& m) {
  double d = std::numeric_limits<double>::infinity();
  for (const auto& f : m.faces) {
    d = std::min(d, TriangleDistance(p, m.vertices[f[0]], m.vertices[f[1]], m.vertices[f[2]]));
  }
  return d;
}

TriMesh FromProto(const v1::Mesh& mesh) {
  TriMesh m;
  for (int v = 0; v < mesh.vertices_size() / 3; ++v) {
    m.vertices.emplace_back(mesh.vertices(3 * v), mesh.vertices(3 * v + 1), mesh.vertices(3 * v + 2));
  }
  for (int f = 0; f < mesh.faces_size() / 3; ++f) {
    m.faces.push_back({static_cast<int>(mesh.faces(3 * f)), static_cast<int>(mesh.faces(3 * f + 1)),
                       static_cast<int>(mesh.faces(3 * f + 2))});
  }
  return m;
}

v1::Model ChamberProto() {
  v1::Model proto;
  std::string error;
  EXPECT_TRUE(proto::ParseJson(BundledModelJson("chamber-catheter"), &proto, &error)) << error;
  return proto;
}

// ---------------------------------------------------------------------------------------
// Surfaces of several shapes, built once each.

struct MeshCase {
  const char* name;
  bool inside;
};

struct BuiltCase {
  TriMesh mesh;
  double smoothing = 0.0;
  std::unique_ptr<Surface> surface;
  MeshSurfaceInfo info;
};

const BuiltCase& Built(const std::string& name) {
  static std::map<std::string, BuiltCase> built;
  auto it = built.find(name);
  if (it != built.end()) return it->second;
  BuiltCase c;
  bool inside = true;
  const Mat3 R = Eigen::AngleAxisd(0.7, Vec3(1, -2, 0.5).normalized()).toRotationMatrix();
  if (name == "ellipsoid-inside" || name == "ellipsoid-outside") {
    c.mesh = testing::EllipsoidMesh(3, Vec3(0.020, 0.0175, 0.015), Vec3(0.01, -0.02, 0.03), R);
    c.smoothing = 1e-4;
    inside = name == "ellipsoid-inside";
  } else if (name == "box-outside") {
    c.mesh = testing::BoxMesh(Vec3(-0.015, -0.01, -0.005), Vec3(0.015, 0.01, 0.005));
    c.smoothing = 5e-4;  // the box's corners are sharp: they are rounded by about this
    inside = false;
  } else {
    const v1::Mesh mesh = ChamberProto().surface().mesh();
    c.mesh = FromProto(mesh);
    c.smoothing = mesh.smoothing();
  }
  std::string error;
  EXPECT_TRUE(MakeMeshSurface(c.mesh.ToProto(c.smoothing), inside, false, "", MeshSurfaceOptions(),
                              &c.surface, &error, &c.info))
      << name << ": " << error;
  return built.emplace(name, std::move(c)).first->second;
}

// A random point of the mesh: a random triangle, random barycentric coordinates; *normal
// receives the triangle's outward unit normal.
Vec3 RandomMeshPoint(const TriMesh& m, std::mt19937& rng, Vec3* normal = nullptr) {
  std::uniform_int_distribution<int> face(0, static_cast<int>(m.faces.size()) - 1);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  const auto& f = m.faces[face(rng)];
  double a = unit(rng), b = unit(rng);
  if (a + b > 1.0) a = 1.0 - a, b = 1.0 - b;
  const Vec3 &p0 = m.vertices[f[0]], &p1 = m.vertices[f[1]], &p2 = m.vertices[f[2]];
  if (normal) *normal = (p1 - p0).cross(p2 - p0).normalized();
  return p0 + a * (p1 - p0) + b * (p2 - p0);
}

class MeshSurfaceTest : public ::testing::TestWithParam<const char*> {
 protected:
  const BuiltCase& c() const { return Built(GetParam()); }
  const Surface& surface() const { return *c().surface; }
};

// Points on both sides of the mesh: within the band of 2 s (where h is the normalised
// spline), out to 8 s (the far field inside the grid), and beyond the grid's box.
std::vector<Vec3> SamplePoints(const BuiltCase& c, const std::vector<double>& offsets_in_spacings,
                               int per_offset, unsigned seed) {
  std::mt19937 rng(seed);
  std::vector<Vec3> points;
  for (double k : offsets_in_spacings) {
    for (int i = 0; i < per_offset; ++i) {
      Vec3 n;
      const Vec3 p = RandomMeshPoint(c.mesh, rng, &n);
      points.push_back(p + n * (k * c.info.grid_spacing));
    }
  }
  return points;
}

TEST_P(MeshSurfaceTest, GradientAndHessianMatchCentralDifferences) {
  ASSERT_TRUE(c().surface);
  const double s = c().info.grid_spacing;
  // Hessian entries are O(1/R); its floor is 1/(the mesh's size).
  Eigen::AlignedBox3d box;
  for (const Vec3& v : c().mesh.vertices) box.extend(v);
  const double hess_floor = 1.0 / box.diagonal().norm();
  int checked = 0;
  for (const Vec3& x : SamplePoints(c(), {-7.5, -4.5, -1.7, -0.6, -0.05, 0.0, 0.05, 0.6, 1.7, 4.5, 7.5}, 6, 11)) {
    const SurfaceValue v = surface().Evaluate(x);
    ASSERT_TRUE(std::isfinite(v.h));
    EXPECT_NEAR(surface().Value(x), v.h, 1e-15) << "Value and Evaluate disagree";
    Vec3 grad_fd;
    Mat3 hess_fd;
    for (int a = 0; a < 3; ++a) {
      Vec3 e = Vec3::Zero();
      e[a] = kStep;
      grad_fd[a] = (surface().Value(x + e) - surface().Value(x - e)) / (2 * kStep);
      hess_fd.col(a) = (surface().Evaluate(x + e).grad - surface().Evaluate(x - e).grad) / (2 * kStep);
    }
    EXPECT_LT(testing::RelativeError(v.grad, grad_fd, 1.0), kDerivativeTolerance) << "at h = " << v.h;
    EXPECT_LT(testing::RelativeError(v.hess, hess_fd, hess_floor), kDerivativeTolerance)
        << "at h = " << v.h << " (" << v.h / s << " spacings)";
    EXPECT_LT((v.hess - v.hess.transpose()).cwiseAbs().maxCoeff(), 1e-9 * v.hess.norm() + 1e-12);
    ++checked;
  }
  EXPECT_EQ(checked, 66);
}

TEST_P(MeshSurfaceTest, DerivativesHoldBeyondTheGridToo) {
  // Far outside the solid, past the grid's box: h(x) = h(p) + sign |x - p|.
  Eigen::AlignedBox3d box;
  for (const Vec3& v : c().mesh.vertices) box.extend(v);
  const double far = 0.8 * box.diagonal().norm();
  for (const Vec3& dir : {Vec3(1, 0.3, -0.2), Vec3(-0.2, -1, 0.4), Vec3(0.5, 0.5, 1)}) {
    const Vec3 x = box.center() + far * dir.normalized();
    const SurfaceValue v = surface().Evaluate(x);
    Vec3 grad_fd;
    Mat3 hess_fd;
    for (int a = 0; a < 3; ++a) {
      Vec3 e = Vec3::Zero();
      e[a] = kStep;
      grad_fd[a] = (surface().Value(x + e) - surface().Value(x - e)) / (2 * kStep);
      hess_fd.col(a) = (surface().Evaluate(x + e).grad - surface().Evaluate(x - e).grad) / (2 * kStep);
    }
    EXPECT_LT(testing::RelativeError(v.grad, grad_fd, 1.0), kDerivativeTolerance);
    EXPECT_LT(testing::RelativeError(v.hess, hess_fd, 1.0 / far), kDerivativeTolerance);
    // Outside the solid: forbidden for a chamber (inside), free around an obstacle.
    EXPECT_EQ(v.h > 0.0, GetParam() == std::string("chamber") ||
                             GetParam() == std::string("ellipsoid-inside"));
  }
}

TEST_P(MeshSurfaceTest, GradientIsUnitOnTheZeroSetAndPointsAwayFromTheFreeSide) {
  std::mt19937 rng(5);
  const bool inside = GetParam() == std::string("chamber") || GetParam() == std::string("ellipsoid-inside");
  for (int i = 0; i < 200; ++i) {
    Vec3 n;
    const Vec3 p = RandomMeshPoint(c().mesh, rng, &n);
    Vec3 q;
    ASSERT_TRUE(surface().Project(p + 0.5 * c().info.grid_spacing * n, &q));
    const SurfaceValue v = surface().Evaluate(q);
    EXPECT_LE(std::abs(v.h), 1e-13);
    EXPECT_NEAR(v.grad.norm(), 1.0, kUnitGradient);
    // grad h points out of the free side: outwards for a chamber, inwards for an obstacle.
    EXPECT_GT((inside ? 1.0 : -1.0) * v.grad.dot(n), 0.5);
  }
}

TEST_P(MeshSurfaceTest, ZeroSetLiesWithinTheReportedErrorOfTheTriangles) {
  const double reported = surface().approximation_error();
  EXPECT_GT(reported, 0.0);
  EXPECT_LE(reported, c().smoothing);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> offset(-2.0, 2.0);
  double zero_to_mesh = 0.0, mesh_to_zero = 0.0;
  for (int i = 0; i < 300; ++i) {
    Vec3 n;
    const Vec3 p = RandomMeshPoint(c().mesh, rng, &n);
    // A point of the zero set near p, its distance to the triangles by brute force.
    Vec3 q;
    ASSERT_TRUE(surface().Project(p + offset(rng) * c().info.grid_spacing * n, &q));
    ASSERT_LE(std::abs(surface().Value(q)), 1e-13);
    zero_to_mesh = std::max(zero_to_mesh, MeshDistance(q, c().mesh));
    // p's distance to the zero set is at most that of a zero-set point reached from p.
    ASSERT_TRUE(surface().Project(p, &q));
    mesh_to_zero = std::max(mesh_to_zero, (q - p).norm());
  }
  EXPECT_LE(zero_to_mesh, reported) << "zero set to triangles";
  EXPECT_LE(mesh_to_zero, reported) << "triangles to zero set";
  std::printf("[ measured ] %s: s = %.3g mm, reported %.2f um, sampled: zero set to mesh %.2f um, "
              "mesh to zero set %.2f um\n",
              GetParam(), 1e3 * c().info.grid_spacing, 1e6 * reported, 1e6 * zero_to_mesh,
              1e6 * mesh_to_zero);
}

TEST_P(MeshSurfaceTest, ProjectionConvergesFromAFewMillimetresAway) {
  std::mt19937 rng(9);
  for (double mm : {-3.0, -2.0, 2.0, 3.0, 5.0}) {
    for (int i = 0; i < 20; ++i) {
      Vec3 n;
      const Vec3 p = RandomMeshPoint(c().mesh, rng, &n);
      const Vec3 x = p + 1e-3 * mm * n;
      // Near an edge of the box another face may be nearer than p: such points are left out.
      if (MeshDistance(x, c().mesh) < 0.99e-3 * std::abs(mm)) continue;
      Vec3 q;
      ASSERT_TRUE(surface().Project(x, &q)) << mm << " mm";
      EXPECT_LE(MeshDistance(q, c().mesh), surface().approximation_error() + 1e-12);
      // The sign: outside the solid is forbidden for a chamber, free around an obstacle.
      const bool inside = GetParam() == std::string("chamber") || GetParam() == std::string("ellipsoid-inside");
      EXPECT_EQ(surface().Value(x) > 0.0, (mm > 0.0) == inside) << mm << " mm";
    }
  }
}

TEST_P(MeshSurfaceTest, ContinuousAcrossTheGridsEdge) {
  // Along a ray from the mesh out past the grid's box h changes by at most |grad h| times
  // the step, and grad h by at most |Hess h| times the step: no jump, no kink.
  Eigen::AlignedBox3d box;
  for (const Vec3& v : c().mesh.vertices) box.extend(v);
  const double step = 1e-5, length = box.diagonal().norm();
  for (const Vec3& d : {Vec3(0.3, -0.8, 0.52), Vec3(1, 0, 0), Vec3(-0.4, 0.6, -0.7)}) {
    const Vec3 dir = d.normalized();
    SurfaceValue prev = surface().Evaluate(box.center() + 0.5 * length * dir);
    for (double t = 0.5 * length + step; t < 1.5 * length; t += step) {
      const SurfaceValue v = surface().Evaluate(box.center() + t * dir);
      const double slope = std::max(v.grad.norm(), prev.grad.norm());
      const double bend = std::max(v.hess.norm(), prev.hess.norm());
      ASSERT_LE(std::abs(v.h - prev.h), 1.01 * slope * step + 1e-15) << "a jump at t = " << t;
      ASSERT_LE((v.grad - prev.grad).norm(), 1.01 * bend * step + 1e-12) << "a kink at t = " << t;
      ASSERT_GT(v.h * (GetParam() == std::string("chamber") || GetParam() == std::string("ellipsoid-inside") ? 1 : -1), 0.0)
          << "the wrong sign outside the solid at t = " << t;
      prev = v;
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Shapes, MeshSurfaceTest,
                         ::testing::Values("ellipsoid-inside", "ellipsoid-outside", "box-outside",
                                           "chamber"),
                         [](const ::testing::TestParamInfo<const char*>& p) {
                           std::string name = p.param;
                           for (char& ch : name) ch = ch == '-' ? '_' : ch;
                           return name;
                         });

TEST(MeshSurface, ErrorShrinksWithTheGridSpacingOnAFacetedEllipsoid) {
  // Where the mesh bends by a at an edge the zero set rounds it off by about a s / 2
  // (README § Meshes): halving s halves the error until it reaches the facets' own scale.
  const TriMesh m = testing::EllipsoidMesh(2, Vec3(0.02, 0.0175, 0.015));
  std::vector<double> errors;
  for (double s : {2e-3, 1e-3, 0.5e-3}) {
    MeshSurfaceOptions options;
    options.grid_spacing = s;
    std::unique_ptr<Surface> surface;
    std::string error;
    MeshSurfaceInfo info;
    ASSERT_TRUE(MakeMeshSurface(m.ToProto(1e-3), true, false, "", options, &surface, &error, &info))
        << error;
    errors.push_back(surface->approximation_error());
    EXPECT_LE(info.approximation_error, 0.5 * info.max_dihedral_turn * s * 1.1);
  }
  EXPECT_LT(errors[1], 0.7 * errors[0]);
  EXPECT_LT(errors[2], 0.7 * errors[1]);
}

TEST(MeshSurface, AutomaticSpacingMeetsTheSmoothing) {
  for (double smoothing : {3e-5, 1e-4, 3e-4}) {
    const TriMesh m = testing::EllipsoidMesh(3, Vec3(0.012, 0.01, 0.009));
    std::unique_ptr<Surface> surface;
    std::string error;
    MeshSurfaceInfo info;
    ASSERT_TRUE(MakeMeshSurface(m.ToProto(smoothing), false, false, "", MeshSurfaceOptions(), &surface,
                                &error, &info))
        << error;
    EXPECT_LE(surface->approximation_error(), smoothing);
    EXPECT_GT(info.grid_spacing, 0.0);
  }
}

TEST(MeshSurface, ASecondBuildOfTheSameMeshIsTheSameSurface) {
  const TriMesh m = testing::EllipsoidMesh(2, Vec3(0.011, 0.01, 0.009));
  std::unique_ptr<Surface> a, b, c;
  std::string error;
  MeshSurfaceInfo info_a, info_b;
  MeshSurfaceOptions fresh;
  fresh.use_cache = false;
  ASSERT_TRUE(MakeMeshSurface(m.ToProto(2e-4), true, false, "", fresh, &a, &error, &info_a)) << error;
  ASSERT_TRUE(MakeMeshSurface(m.ToProto(2e-4), true, false, "", MeshSurfaceOptions(), &b, &error, &info_b));
  ASSERT_TRUE(MakeMeshSurface(m.ToProto(2e-4), false, false, "", MeshSurfaceOptions(), &c, &error));
  std::mt19937 rng(3);
  for (int i = 0; i < 50; ++i) {
    const Vec3 x = testing::RandomVector(3, 0.015, rng);
    EXPECT_EQ(a->Value(x), b->Value(x));
    EXPECT_EQ(c->Value(x), -a->Value(x));  // `inside` flips the sign only
  }
  EXPECT_EQ(a->approximation_error(), b->approximation_error());
}

// ---------------------------------------------------------------------------------------
// Bad input: each with its clear error.

std::string BuildError(const v1::Mesh& mesh, bool allow_files = false, const std::string& dir = "",
                       MeshSurfaceOptions options = MeshSurfaceOptions()) {
  std::unique_ptr<Surface> surface;
  std::string error;
  EXPECT_FALSE(MakeMeshSurface(mesh, true, allow_files, dir, options, &surface, &error));
  EXPECT_FALSE(surface);
  return error;
}

TriMesh Box() { return testing::BoxMesh(Vec3(0, 0, 0), Vec3(0.02, 0.01, 0.01)); }

TEST(MeshSurfaceErrors, InlineNumbers) {
  v1::Mesh m = Box().ToProto(1e-3);
  m.add_vertices(0.5);
  EXPECT_CONTAINS(BuildError(m), "surface.mesh.vertices must have a multiple of 3 numbers (it has 25)");
  m = Box().ToProto(1e-3);
  m.set_vertices(7, std::nan(""));
  EXPECT_CONTAINS(BuildError(m), "surface.mesh.vertices[7] must be a finite number");
  m = Box().ToProto(1e-3);
  m.set_vertices(2, std::numeric_limits<double>::infinity());
  EXPECT_CONTAINS(BuildError(m), "surface.mesh.vertices[2] must be a finite number");
  m = Box().ToProto(1e-3);
  m.add_faces(1);
  EXPECT_CONTAINS(BuildError(m), "surface.mesh.faces must have a multiple of 3 indices (it has 37)");
  m = Box().ToProto(1e-3);
  m.set_faces(4, 8);
  EXPECT_CONTAINS(BuildError(m), "surface.mesh.faces[4] = 8 is out of range (the mesh has 8 vertices)");
  m = Box().ToProto(1e-3);
  m.set_smoothing(0.0);
  EXPECT_CONTAINS(BuildError(m), "surface.mesh.smoothing must be a number > 0");
  m.set_smoothing(std::nan(""));
  EXPECT_CONTAINS(BuildError(m), "surface.mesh.smoothing must be a number > 0");
  m.set_smoothing(-1e-3);
  EXPECT_CONTAINS(BuildError(m), "surface.mesh.smoothing must be a number > 0");
  m = Box().ToProto(1e-3);
  m.set_file("box.obj");
  EXPECT_CONTAINS(BuildError(m, true, "."), "either file or vertices and faces, not both");
  EXPECT_CONTAINS(BuildError(v1::Mesh()), "surface.mesh needs a file, or vertices and faces");
}

TEST(MeshSurfaceErrors, Topology) {
  TriMesh m = Box();
  m.faces.pop_back();
  EXPECT_CONTAINS(BuildError(m.ToProto(1e-3)),
                  "surface.mesh: 3 open edges (the mesh is not closed), e.g. between vertices 3 and 5");
  m = Box();
  m.faces.push_back(m.faces[0]);
  EXPECT_CONTAINS(BuildError(m.ToProto(1e-3)),
                  "surface.mesh: 3 non-manifold edges (shared by more than two triangles), e.g. "
                  "between vertices 0 and 1");
  m = Box();
  std::swap(m.faces[5][1], m.faces[5][2]);  // one face turned over
  EXPECT_CONTAINS(BuildError(m.ToProto(1e-3)), "surface.mesh: 3 edges where two triangles meet with "
                                               "opposite orientations");
  m = Box();
  for (auto& f : m.faces) std::swap(f[1], f[2]);  // every face turned over
  EXPECT_CONTAINS(BuildError(m.ToProto(1e-3)), "surface.mesh is inverted: its signed volume is -2e-06 m^3");
  m = Box();
  m.vertices[7] = 0.5 * (m.vertices[3] + m.vertices[5]) ;  // faces {3, 7, 5} lose their area
  EXPECT_CONTAINS(BuildError(m.ToProto(1e-3)), "surface.mesh: 1 degenerate (zero-area) triangles, "
                                               "e.g. face 11 (vertices 3, 7, 5)");
  m = Box();
  m.faces[2][1] = m.faces[2][0];
  EXPECT_CONTAINS(BuildError(m.ToProto(1e-3)), "degenerate (zero-area) triangles, e.g. face 2");
  m = Box();
  m.faces.resize(3);
  EXPECT_CONTAINS(BuildError(m.ToProto(1e-3)), "surface.mesh has 3 triangles; a closed mesh has at least 4");
}

TEST(MeshSurfaceErrors, Limits) {
  MeshSurfaceOptions options;
  options.max_triangles = 10;
  EXPECT_CONTAINS(BuildError(Box().ToProto(1e-3), false, "", options),
                  "surface.mesh.faces has 12 triangles, more than the limit of 10");
  // A grid too fine for the mesh's size.
  EXPECT_CONTAINS(BuildError(Box().ToProto(1e-6)), "surface.mesh: smoothing = 1e-06 m is too fine");
}

class MeshFiles : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/cathplan-mesh-test-XXXXXX";
    ASSERT_NE(mkdtemp(tmpl), nullptr);
    dir_ = tmpl;
    ASSERT_EQ(mkdir((dir_ + "/models").c_str(), 0755), 0);
  }
  void TearDown() override { std::system(("rm -rf '" + dir_ + "'").c_str()); }
  void Write(const std::string& name, const std::string& bytes) {
    std::ofstream(dir_ + "/" + name, std::ios::binary) << bytes;
  }
  static v1::Mesh File(const std::string& name, double smoothing = 2e-4) {
    v1::Mesh m;
    m.set_file(name);
    m.set_smoothing(smoothing);
    return m;
  }
  std::string models() const { return dir_ + "/models"; }
  std::string dir_;
};

std::string BinaryStl(const TriMesh& m) {
  std::string s(80, ' ');
  const uint32_t count = static_cast<uint32_t>(m.faces.size());
  s.append(reinterpret_cast<const char*>(&count), 4);
  for (const auto& f : m.faces) {
    float values[12] = {0, 0, 0};
    for (int c = 0; c < 3; ++c) {
      for (int k = 0; k < 3; ++k) values[3 + 3 * c + k] = static_cast<float>(m.vertices[f[c]][k]);
    }
    s.append(reinterpret_cast<const char*>(values), sizeof values);
    s.append(2, '\0');
  }
  return s;
}

std::string AsciiStl(const TriMesh& m) {
  std::string s = "solid test\n";
  char buf[160];
  for (const auto& f : m.faces) {
    s += " facet normal 0 0 0\n  outer loop\n";
    for (int c = 0; c < 3; ++c) {
      const Vec3& v = m.vertices[f[c]];
      std::snprintf(buf, sizeof buf, "   vertex %.9g %.9g %.9g\n", static_cast<float>(v.x()),
                    static_cast<float>(v.y()), static_cast<float>(v.z()));
      s += buf;
    }
    s += "  endloop\n endfacet\n";
  }
  return s + "endsolid test\n";
}

TEST_F(MeshFiles, ObjAndStlGiveTheSurfaceOfTheSameMeshInline) {
  // Float coordinates, so that an STL holds them exactly.
  TriMesh m = testing::EllipsoidMesh(2, Vec3(0.012, 0.01, 0.008));
  for (auto& v : m.vertices) v = v.cast<float>().cast<double>();
  std::string obj = "mtllib ../../../../etc/passwd\nusemtl none\n" + testing::ToObj(m);
  Write("models/e.obj", obj);
  Write("models/e.stl", BinaryStl(m));
  Write("models/e-ascii.STL", AsciiStl(m));
  std::unique_ptr<Surface> inline_surface;
  std::string error;
  ASSERT_TRUE(MakeMeshSurface(m.ToProto(2e-4), true, false, "", &inline_surface, &error)) << error;
  std::mt19937 rng(1);
  for (const char* name : {"e.obj", "e.stl", "e-ascii.STL"}) {
    std::unique_ptr<Surface> file_surface;
    MeshSurfaceInfo info;
    ASSERT_TRUE(MakeMeshSurface(File(name), true, true, models(), MeshSurfaceOptions(), &file_surface,
                                &error, &info))
        << name << ": " << error;
    EXPECT_EQ(info.triangles, static_cast<int>(m.faces.size())) << name;
    EXPECT_EQ(info.vertices, static_cast<int>(m.vertices.size())) << name << " (STL corners merged)";
    for (int i = 0; i < 30; ++i) {
      const Vec3 x = testing::RandomVector(3, 0.012, rng);
      EXPECT_NEAR(file_surface->Value(x), inline_surface->Value(x), kSameMesh) << name;
    }
  }
}

TEST_F(MeshFiles, ObjQuadsAreSplitKeepingTheirOrientation) {
  // The box as six quads, counter-clockwise seen from outside.
  Write("models/q.obj",
        "v 0 0 0\nv 0.02 0 0\nv 0 0.01 0\nv 0.02 0.01 0\nv 0 0 0.01\nv 0.02 0 0.01\nv 0 0.01 0.01\n"
        "v 0.02 0.01 0.01\nf 1 3 4 2\nf 5 6 8 7\nf 1 2 6 5\nf 3 7 8 4\nf 1 5 7 3\nf 2 4 8 6\n");
  std::unique_ptr<Surface> surface;
  std::string error;
  MeshSurfaceInfo info;
  ASSERT_TRUE(MakeMeshSurface(File("q.obj", 1e-3), true, true, models(), MeshSurfaceOptions(), &surface,
                              &error, &info))
      << error;
  EXPECT_EQ(info.triangles, 12);
  EXPECT_LT(surface->Value(Vec3(0.01, 0.005, 0.005)), 0.0);  // the free side is inside
}

TEST_F(MeshFiles, BadFilesEachHaveTheirError) {
  TriMesh m = Box();
  Write("models/box.obj", testing::ToObj(m));
  Write("outside.obj", testing::ToObj(m));
  ASSERT_EQ(symlink((dir_ + "/outside.obj").c_str(), (models() + "/link.obj").c_str()), 0);
  ASSERT_EQ(symlink("box.obj", (models() + "/inner-link.obj").c_str()), 0);
  m.faces.pop_back();
  Write("models/open.obj", testing::ToObj(m));
  Write("models/garbage.stl", "solid x\n this is not an STL file at all\n");
  Write("models/box.ply", "ply\n");
  Write("models/empty.obj", "");
  // A sparse file over the size limit: cheap to make, refused before it is read.
  {
    std::ofstream(models() + "/huge.stl");
    ASSERT_EQ(truncate((models() + "/huge.stl").c_str(), kMaxMeshFileBytes + 1), 0);
  }
  auto error = [&](const std::string& name, bool allow = true) {
    return BuildError(File(name), allow, models());
  };
  EXPECT_CONTAINS(error("missing.obj"), "surface.mesh.file 'missing.obj': cannot read it (No such file or directory)");
  EXPECT_CONTAINS(error(dir_ + "/outside.obj"), "must be a path relative to the model file's folder (not an absolute path)");
  EXPECT_CONTAINS(error("../outside.obj"), "surface.mesh.file '../outside.obj' must stay inside the model file's folder (no '..')");
  EXPECT_CONTAINS(error("sub/../../outside.obj"), "(no '..')");
  EXPECT_CONTAINS(error("link.obj"), "surface.mesh.file 'link.obj' leads outside the model file's folder");
  EXPECT_CONTAINS(error("open.obj"), "surface.mesh.file 'open.obj': 3 open edges (the mesh is not closed), e.g. between vertices");
  EXPECT_CONTAINS(error("garbage.stl"), "surface.mesh.file 'garbage.stl' is not a readable STL file");
  EXPECT_CONTAINS(error("box.ply"), "surface.mesh.file 'box.ply' must be an OBJ (.obj) or STL (.stl) file");
  EXPECT_CONTAINS(error("empty.obj"), "surface.mesh.file 'empty.obj' is empty");
  EXPECT_CONTAINS(error("huge.stl"), "surface.mesh.file 'huge.stl' has 67108865 bytes, more than the limit of 67108864");
  EXPECT_CONTAINS(error("box.obj", false), "surface.mesh.file cannot be read here: a model sent to the server "
                                           "must carry its mesh inline (send surface.mesh.vertices and "
                                           "surface.mesh.faces instead of a file)");
  MeshSurfaceOptions few;
  few.max_triangles = 11;
  EXPECT_CONTAINS(BuildError(File("box.obj"), true, models(), few),
                  "surface.mesh.file 'box.obj' has 12 triangles, more than the limit of 11");
  // A link that stays inside the folder is fine, as is the file itself.
  std::unique_ptr<Surface> surface;
  std::string why;
  EXPECT_TRUE(MakeMeshSurface(File("inner-link.obj", 1e-3), true, true, models(), &surface, &why)) << why;
  EXPECT_TRUE(MakeMeshSurface(File("box.obj", 1e-3), true, true, models(), &surface, &why)) << why;
}

TEST_F(MeshFiles, AModelFileReadsItsMeshBesideIt) {
  // LoadModel: the mesh is read relative to the model file; ModelFromProto without a source
  // (a model from the network) refuses the file and says to send the mesh inline.
  v1::Model proto = ChamberProto();
  const TriMesh chamber = FromProto(proto.surface().mesh());
  Write("models/chamber.obj", testing::ToObj(chamber));
  proto.mutable_surface()->mutable_mesh()->clear_vertices();
  proto.mutable_surface()->mutable_mesh()->clear_faces();
  proto.mutable_surface()->mutable_mesh()->set_file("chamber.obj");
  Write("models/m.json", proto::PrintJson(proto));
  v1::Model loaded;
  Model model;
  std::string error;
  ASSERT_TRUE(LoadModel(models() + "/m.json", &loaded, &model, &error)) << error;
  EXPECT_EQ(std::string(model.surface->kind()), "mesh");
  EXPECT_FALSE(ModelFromProto(proto, &model, &error));
  EXPECT_CONTAINS(error, "surface.mesh.file cannot be read here");
  EXPECT_CONTAINS(error, "send surface.mesh.vertices and surface.mesh.faces");
}

// ---------------------------------------------------------------------------------------
// The bundled chamber.

TEST(Chamber, IsLeftAtriumSizedAndItsFileIsTheSameMesh) {
  const BuiltCase& c = Built("chamber");
  Eigen::AlignedBox3d box;
  for (const Vec3& v : c.mesh.vertices) box.extend(v);
  const Vec3 size = 1e3 * box.sizes();  // mm
  EXPECT_NEAR(size.x(), 40.0, 2.0);
  EXPECT_NEAR(size.y(), 35.0, 2.0);
  EXPECT_NEAR(size.z(), 30.0, 2.0);
  EXPECT_GE(c.info.triangles, 2000);
  EXPECT_LE(c.info.triangles, 6000);
  EXPECT_LE(c.surface->approximation_error(), c.smoothing);
  // models/chamber.obj holds the same triangles (make_chamber.py writes both).
  v1::Mesh file;
  file.set_file("chamber.obj");
  file.set_smoothing(c.smoothing);
  std::unique_ptr<Surface> from_file;
  std::string error;
  ASSERT_TRUE(MakeMeshSurface(file, true, true, std::string(CATHPLAN_SOURCE_DIR) + "/models", &from_file,
                              &error))
      << error;
  // Near the wall (the file's float coordinates move the automatic spacing a little, and with
  // it the far field, but not the surface).
  std::mt19937 rng(2);
  for (int i = 0; i < 50; ++i) {
    Vec3 n;
    const Vec3 x = RandomMeshPoint(c.mesh, rng, &n) + n * (1e-3 * (i % 5 - 2));
    EXPECT_NEAR(from_file->Value(x), c.surface->Value(x), kFloatFile);
  }
}

TEST(Chamber, TheCatheterHangsInsideAboveItsChartOrigin) {
  v1::Model proto;
  Model model;
  std::string error;
  ASSERT_TRUE(LoadModel("chamber-catheter", &proto, &model, &error)) << error;
  ASSERT_TRUE(model.chart);
  // The chart's origin is on the floor: below the tip, normal pointing up into the chamber.
  EXPECT_LE(std::abs(model.surface->Value(model.chart->origin)), 1e-12);
  EXPECT_GT(model.chart->normal.z(), 0.9);
  // With no current the tip hangs inside, a few millimetres above the floor.
  const EquilibriumResult rest =
      SolveEquilibrium(model, VectorXd::Zero(6), VectorXd::Zero(model.num_dofs()), EquilibriumOptions());
  ASSERT_EQ(rest.status, Status::kOk) << rest.message;
  EXPECT_FALSE(rest.in_contact);
  EXPECT_LT(rest.contact_gap, -1e-3);
  EXPECT_GT(rest.contact_gap, -6e-3);
  std::printf("[ measured ] chamber-catheter at rest: tip %.1f mm from the wall, %.1f mm above the "
              "chart's origin\n", -1e3 * rest.contact_gap, 1e3 * model.chart->normal.dot(rest.tip - model.chart->origin));
}

}  // namespace
}  // namespace cathplan
