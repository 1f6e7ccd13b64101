// Timings of the mesh surface (model/mesh_surface.h): its construction, the bundled chamber's
// model file, one evaluation of h (and its derivatives) against the analytic ellipsoid's, and
// a pressed equilibrium on the chamber against the paper catheter's on its plane.
//
//   cathplan_bench_mesh --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
//
// Rows:
//  - BM_BuildEllipsoid/<level>: an icosphere of 20 * 4^level triangles on the 40 x 35 x 30 mm
//    ellipsoid, smoothing 0.1 mm, the build's cache off; counters: the grid spacing s (mm),
//    the measured approximation error (um), the grid's nodes.
//  - BM_BuildEllipsoidSpacing/<s in um>: the level-2 ellipsoid (320 triangles) on a given
//    grid spacing: the error against the spacing (README § Meshes).
//  - BM_BuildChamber: the bundled chamber's 5120 triangles (cache off); BM_LoadChamberModel:
//    the whole model file as `cathplan` loads it (JSON, validation, the mesh from the cache
//    after the first iteration, as in a server that loads it again); BM_ParseChamberJson: the
//    JSON alone.
//  - BM_Evaluate/<shape>/<where>: Surface::Evaluate (h, grad, Hess) on the chamber mesh and
//    on the analytic ellipsoid, at points within 1 mm of the surface (band) and 10 mm inside
//    (far); BM_Value/mesh/band: h alone.
//  - BM_EquilibriumPressed/<model>: Newton from theta = 0 at the currents that press the tip
//    (tests/solver/contact_test.cc's contact_c1) on chamber-catheter and paper-catheter.
#include <benchmark/benchmark.h>

#include <cstdio>
#include <random>

#include "kkt/solve.h"
#include "model/mesh_surface.h"
#include "model/model_io.h"
#include "proto/json.h"
#include "tests/mesh_fixtures.h"

namespace cathplan {
namespace {

[[noreturn]] void Die(const std::string& what) {
  std::fprintf(stderr, "cathplan_bench_mesh: %s\n", what.c_str());
  std::abort();
}

const Vec3 kRadii(0.020, 0.0175, 0.015);

void Build(benchmark::State& state, const v1::Mesh& mesh, double spacing) {
  MeshSurfaceOptions options;
  options.use_cache = false;
  options.grid_spacing = spacing;
  MeshSurfaceInfo info;
  for (auto _ : state) {
    std::unique_ptr<Surface> surface;
    std::string error;
    if (!MakeMeshSurface(mesh, true, false, "", options, &surface, &error, &info)) {
      state.SkipWithError(error.c_str());
      return;
    }
    benchmark::DoNotOptimize(surface);
  }
  state.counters["s_mm"] = 1e3 * info.grid_spacing;
  state.counters["error_um"] = 1e6 * info.approximation_error;
  state.counters["nodes"] = static_cast<double>(info.grid_nodes);
  state.counters["triangles"] = info.triangles;
}

void BM_BuildEllipsoid(benchmark::State& state) {
  Build(state, testing::EllipsoidMesh(static_cast<int>(state.range(0)), kRadii).ToProto(1e-4), 0.0);
}
BENCHMARK(BM_BuildEllipsoid)->DenseRange(2, 5)->Unit(benchmark::kMillisecond);

void BM_BuildEllipsoidSpacing(benchmark::State& state) {
  Build(state, testing::EllipsoidMesh(2, kRadii).ToProto(1e-3), 1e-6 * static_cast<double>(state.range(0)));
}
BENCHMARK(BM_BuildEllipsoidSpacing)->Arg(500)->Arg(1000)->Arg(2000)->Unit(benchmark::kMillisecond);

v1::Model ChamberProto() {
  v1::Model proto;
  std::string error;
  if (!proto::ParseJson(BundledModelJson("chamber-catheter"), &proto, &error)) Die(error);
  return proto;
}

void BM_BuildChamber(benchmark::State& state) { Build(state, ChamberProto().surface().mesh(), 0.0); }
BENCHMARK(BM_BuildChamber)->Unit(benchmark::kMillisecond);

void BM_LoadChamberModel(benchmark::State& state) {
  for (auto _ : state) {
    v1::Model proto;
    Model model;
    std::string error;
    if (!LoadModel("chamber-catheter", &proto, &model, &error)) Die(error);
    benchmark::DoNotOptimize(model);
  }
}
BENCHMARK(BM_LoadChamberModel)->Unit(benchmark::kMillisecond);

void BM_ParseChamberJson(benchmark::State& state) {
  const std::string json = BundledModelJson("chamber-catheter");
  for (auto _ : state) {
    v1::Model proto;
    std::string error;
    if (!proto::ParseJson(json, &proto, &error)) Die(error);
    benchmark::DoNotOptimize(proto);
  }
}
BENCHMARK(BM_ParseChamberJson)->Unit(benchmark::kMillisecond);

// Points at `depth` (m) inside the surface along its normal from random surface points.
std::vector<Vec3> Points(const Surface& surface, double depth) {
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> unit(-1.0, 1.0);
  std::vector<Vec3> points;
  while (points.size() < 256) {
    const Vec3 x(unit(rng) * 0.02, 0.055 + unit(rng) * 0.0175, -0.075 + unit(rng) * 0.015);
    Vec3 on;
    if (!surface.Project(x, &on)) continue;
    points.push_back(on + surface.FreeNormal(on) * depth * (0.5 + 0.5 * std::abs(unit(rng))));
  }
  return points;
}

std::shared_ptr<const Surface> ChamberSurface(bool mesh) {
  if (!mesh) return MakeEllipsoid(Vec3(0, 0.055, -0.075), Mat3::Identity(), kRadii, true);
  v1::Model proto;
  Model model;
  std::string error;
  if (!LoadModel("chamber-catheter", &proto, &model, &error)) Die(error);
  return model.surface;
}

void BM_Evaluate(benchmark::State& state, bool mesh, double depth) {
  const std::shared_ptr<const Surface> surface = ChamberSurface(mesh);
  const std::vector<Vec3> points = Points(*surface, depth);
  size_t k = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(surface->Evaluate(points[k++ % points.size()]));
  }
}
BENCHMARK_CAPTURE(BM_Evaluate, mesh/band, true, 1e-3);
BENCHMARK_CAPTURE(BM_Evaluate, mesh/far, true, 1e-2);
BENCHMARK_CAPTURE(BM_Evaluate, ellipsoid/band, false, 1e-3);

void BM_Value(benchmark::State& state) {
  const std::shared_ptr<const Surface> surface = ChamberSurface(true);
  const std::vector<Vec3> points = Points(*surface, 1e-3);
  size_t k = 0;
  for (auto _ : state) benchmark::DoNotOptimize(surface->Value(points[k++ % points.size()]));
}
BENCHMARK(BM_Value)->Name("BM_Value/mesh/band");

void BM_EquilibriumPressed(benchmark::State& state, const char* name) {
  v1::Model proto;
  Model model;
  std::string error;
  if (!LoadModel(name, &proto, &model, &error)) Die(error);
  VectorXd u(6);
  u << -0.036, 0.133, 0.017, 0.036, -0.149, -0.050;
  EquilibriumOptions options;
  options.solver = SolverKind::kNewton;
  for (auto _ : state) {
    const EquilibriumResult r = SolveEquilibrium(model, u, VectorXd::Zero(model.num_dofs()), options);
    if (!r.is_success() || !r.in_contact) {
      state.SkipWithError(("not a pressed equilibrium: " + r.message).c_str());
      return;
    }
    benchmark::DoNotOptimize(r);
  }
}
BENCHMARK_CAPTURE(BM_EquilibriumPressed, chamber_catheter, "chamber-catheter")->Unit(benchmark::kMicrosecond);
BENCHMARK_CAPTURE(BM_EquilibriumPressed, paper_catheter, "paper-catheter")->Unit(benchmark::kMicrosecond);

}  // namespace
}  // namespace cathplan

BENCHMARK_MAIN();
