// Timings of the model's derivatives, of one equilibrium per backend (cold and warm), and
// of the Newton warm re-solve and the quasistatic Jacobian versus n per KKT backend.
//
//   cathplan_bench_equilibrium --benchmark_repetitions=5 --benchmark_report_aggregates_only=true
//
// gives medians (and means, stddev, cv) of five repetitions. Every benchmark checks its
// result once before timing (and once after) and reports SkipWithError when the solve did
// not succeed, so that a failure is never timed silently.
//
// Models:
//  - n = 9: the bundled paper catheter (models/paper-catheter.json).
//  - other n: a uniform rod of length L = 0.1 m (as tests/fixtures.h UniformRodProto) with a
//    dead tip force perpendicular to it, P L^2 / EI = 2 (the elastica test's load).
//
// Rows:
//  - BM_ForwardKinematics, BM_Energy, BM_Gradient (ComputeLoads + Gradient), BM_Hessian
//    (ComputeLoads + dense Hessian) at a random configuration, /n; BM_StabilityCheck/n is
//    FinishEquilibrium's dense reduced-Hessian eigenvalue check (check_stability).
//  - BM_EquilibriumCold/<backend>/<case> from theta = 0 and BM_EquilibriumWarm/... from a
//    nearby equilibrium (the paper catheter at u - 1e-3 with its contact force; the rod
//    under a 1% smaller tip load). Cases: paper_contact, paper_free (n = 9), rod100.
//    ipopt warm passes WarmStart{true, lambda}; ipopt_primal warm passes only the start.
//  - BM_NewtonWarm/<kkt backend>/n and BM_Jacobians/<kkt backend>/n, with the KKT matrix's
//    non-zeros as the counter nnz (dense only up to n = 200).
//
// The program fixes glibc's malloc thresholds (see main(); CATHPLAN_BENCH_DEFAULT_MALLOC=1
// keeps the defaults).
#include <benchmark/benchmark.h>
#include <malloc.h>  // mallopt (glibc): see main()

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <initializer_list>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <tuple>
#include <vector>

#include "kkt/jacobians.h"
#include "kkt/kkt_system.h"
#include "kkt/newton.h"
#include "model/kinematics.h"
#include "model/model_io.h"
#include "solver/backends.h"
#include "solver/equilibrium.h"

namespace cathplan {
namespace {

// ----------------------------------------------------------------------------- models

[[noreturn]] void Die(const std::string& what) {
  std::fprintf(stderr, "cathplan_bench_equilibrium: %s\n", what.c_str());
  std::abort();
}

void SetVec(google::protobuf::RepeatedField<double>* f, std::initializer_list<double> v) {
  f->Clear();
  for (double x : v) f->Add(x);
}

constexpr double kRodLength = 0.1;  // m
constexpr double kRodEI = 2e-5;     // N m^2
constexpr double kRodGJ = 1.5e-5;   // N m^2
constexpr double kRodLoad = 2.0;    // P L^2 / EI of the tip force
constexpr double kWarmLoad = 0.99 * kRodLoad;  // the nearby problem a rod's warm start comes from

/// tests/fixtures.h UniformRodProto(n) plus a tip force P L^2 / EI = `load` along +x (the
/// rod runs along +z). `tip_coil`: also a coil triple on the tip link in a field along y;
/// at u = 0 it changes nothing, but it gives the quasistatic Jacobian 3 columns.
Model UniformRod(int n, double load, bool tip_coil) {
  v1::Model m;
  m.set_name("uniform-rod-" + std::to_string(n));
  SetVec(m.mutable_base()->mutable_position(), {0, 0, 0});
  SetVec(m.mutable_base()->mutable_rotation(), {1, 0, 0, 0, 1, 0, 0, 0, 1});
  const double seg = kRodLength / n;
  for (int j = 0; j <= n; ++j) m.add_links()->set_length(j == 0 || j == n ? 0.5 * seg : seg);
  for (int i = 0; i < n; ++i) {
    SetVec(m.add_joints()->mutable_stiffness(), {kRodEI / seg, kRodEI / seg, kRodGJ / seg});
  }
  auto* f = m.add_forces();
  f->set_link(n);
  f->set_distance(m.links(n).length());
  SetVec(f->mutable_force(), {load * kRodEI / (kRodLength * kRodLength), 0, 0});
  if (tip_coil) {
    auto* a = m.add_actuators();
    a->set_link(n);
    SetVec(a->mutable_coil_axes(), {1, 0, 0, 0, 1, 0, 0, 0, 1});
    SetVec(a->mutable_turns_area(), {1.4e-3, 1.4e-3, 1.1e-3});
    SetVec(m.mutable_field(), {0, 3.0, 0});
  }
  Model model;
  std::string error;
  if (!ModelFromProto(m, &model, &error)) Die("uniform rod n = " + std::to_string(n) + ": " + error);
  return model;
}

const Model& PaperCatheter() {
  static const Model model = [] {
    v1::Model proto;
    Model m;
    std::string error;
    if (!ParseModelJson(BundledModelJson("paper-catheter"), &proto, &m, &error)) {
      Die("paper-catheter: " + error);
    }
    return m;
  }();
  return model;
}

const Model& Rod(int n, double load = kRodLoad, bool tip_coil = false) {
  static std::map<std::tuple<int, double, bool>, std::unique_ptr<Model>> cache;
  auto& slot = cache[{n, load, tip_coil}];
  if (!slot) slot = std::make_unique<Model>(UniformRod(n, load, tip_coil));
  return *slot;
}

/// n = 9: the paper catheter; otherwise a uniform rod with its tip load.
const Model& ModelForN(int n) { return n == 9 ? PaperCatheter() : Rod(n); }

VectorXd Currents(std::initializer_list<double> v) {
  VectorXd u(static_cast<Eigen::Index>(v.size()));
  int i = 0;
  for (double x : v) u[i++] = x;
  return u;
}

const VectorXd kPaperContactU = Currents({-0.036, 0.133, 0.017, 0.036, -0.149, -0.050});  // the tip on the plane
const VectorXd kPaperFreeU = Currents({0, 0.1, 0, 0, 0.1, 0});     // free space
constexpr double kWarmDu = 1e-3;  // paper catheter: warm start from the equilibrium at u - du

std::string Describe(const EquilibriumResult& r) {
  return std::string(SolverName(r.solver)) + ": " + StatusName(r.status) +
         (r.message.empty() ? "" : " (" + r.message + ")") + ", " + std::to_string(r.iterations) +
         " iterations, kkt residual " + std::to_string(r.kkt_residual);
}

// ------------------------------------------------------- 1. derivatives of the energy

struct KinematicsCase {
  const Model* model;
  VectorXd u;      // 0.1 A on every coil (paper catheter); none (rods)
  VectorXd theta;  // random, fixed seed
};

KinematicsCase MakeKinematicsCase(int n) {
  KinematicsCase c;
  c.model = &ModelForN(n);
  c.u = VectorXd::Constant(c.model->num_currents(), 0.1);
  std::mt19937 rng(20240611u);
  std::uniform_real_distribution<double> dist(-0.2, 0.2);
  c.theta.resize(c.model->num_dofs());
  for (Eigen::Index i = 0; i < c.theta.size(); ++i) c.theta[i] = dist(rng);
  return c;
}

void BM_ForwardKinematics(benchmark::State& state) {
  const KinematicsCase c = MakeKinematicsCase(static_cast<int>(state.range(0)));
  Data data(*c.model);
  ForwardKinematics(*c.model, c.theta, data);
  if (!data.tip.allFinite() || (data.tip - c.model->p_base).norm() > c.model->length() * (1 + 1e-12)) {
    state.SkipWithError("ForwardKinematics: tip not finite or farther than the chain's length");
    return;
  }
  for (auto _ : state) {
    ForwardKinematics(*c.model, c.theta, data);
    benchmark::DoNotOptimize(data.tip.data());
    benchmark::ClobberMemory();
  }
  state.counters["dofs"] = c.model->num_dofs();
}

void BM_Energy(benchmark::State& state) {
  const KinematicsCase c = MakeKinematicsCase(static_cast<int>(state.range(0)));
  Data data(*c.model);
  ForwardKinematics(*c.model, c.theta, data);
  if (!std::isfinite(Energy(*c.model, c.u, data))) {
    state.SkipWithError("Energy is not finite");
    return;
  }
  for (auto _ : state) {
    double e = Energy(*c.model, c.u, data);
    benchmark::DoNotOptimize(e);
  }
  state.counters["dofs"] = c.model->num_dofs();
}

void BM_Gradient(benchmark::State& state) {
  const KinematicsCase c = MakeKinematicsCase(static_cast<int>(state.range(0)));
  Data data(*c.model);
  ForwardKinematics(*c.model, c.theta, data);
  VectorXd grad(c.model->num_dofs());
  ComputeLoads(*c.model, c.u, Vec3::Zero(), data);
  Gradient(*c.model, data, grad);
  if (!grad.allFinite() || grad.norm() == 0.0) {
    state.SkipWithError("Gradient is not finite or zero at a random configuration");
    return;
  }
  for (auto _ : state) {
    ComputeLoads(*c.model, c.u, Vec3::Zero(), data);
    Gradient(*c.model, data, grad);
    benchmark::DoNotOptimize(grad.data());
    benchmark::ClobberMemory();
  }
  state.counters["dofs"] = c.model->num_dofs();
}

void BM_Hessian(benchmark::State& state) {
  const KinematicsCase c = MakeKinematicsCase(static_cast<int>(state.range(0)));
  Data data(*c.model);
  ForwardKinematics(*c.model, c.theta, data);
  const int N = c.model->num_dofs();
  MatrixXd hess(N, N);
  ComputeLoads(*c.model, c.u, Vec3::Zero(), data);
  Hessian(*c.model, data, hess);
  if (!hess.allFinite() ||
      (hess - hess.transpose()).cwiseAbs().maxCoeff() > 1e-10 * hess.cwiseAbs().maxCoeff()) {
    state.SkipWithError("Hessian is not finite or not symmetric");
    return;
  }
  for (auto _ : state) {
    ComputeLoads(*c.model, c.u, Vec3::Zero(), data);
    Hessian(*c.model, data, hess);
    benchmark::DoNotOptimize(hess.data());
    benchmark::ClobberMemory();
  }
  state.counters["dofs"] = N;
}

/// What FinishEquilibrium's check_stability costs (ReducedHessianMinEigenvalue: the dense
/// Hessian and a dense symmetric eigensolve, O(n^3)), at the same random configuration.
/// Ipopt and NLopt pay it in every BM_Equilibrium* row; Newton's dense path does not.
void BM_StabilityCheck(benchmark::State& state) {
  const KinematicsCase c = MakeKinematicsCase(static_cast<int>(state.range(0)));
  Data data(*c.model);
  ForwardKinematics(*c.model, c.theta, data);
  ComputeLoads(*c.model, c.u, Vec3::Zero(), data);
  const std::vector<int> active = c.model->has_surface() ? std::vector<int>{0} : std::vector<int>{};
  if (!std::isfinite(ReducedHessianMinEigenvalue(*c.model, data, active))) {
    state.SkipWithError("ReducedHessianMinEigenvalue is not finite");
    return;
  }
  for (auto _ : state) {
    double e = ReducedHessianMinEigenvalue(*c.model, data, active);
    benchmark::DoNotOptimize(e);
  }
  state.counters["dofs"] = c.model->num_dofs();
}

// ------------------------------------------------------------- reference equilibria

/// A tight equilibrium from theta = 0 with Newton (KKT backend kAuto), cached: the start
/// of every warm benchmark and the point of every Jacobian benchmark. The sparse path
/// cannot prove stability, so the O(n^3) dense check is skipped for n >= 100.
const EquilibriumResult& Reference(const Model& model, const VectorXd& u) {
  static std::map<std::pair<const Model*, std::vector<double>>, EquilibriumResult> cache;
  const std::pair<const Model*, std::vector<double>> key{&model,
                                                         std::vector<double>(u.data(), u.data() + u.size())};
  auto it = cache.find(key);
  if (it != cache.end()) return it->second;
  EquilibriumOptions options;
  options.solver = SolverKind::kNewton;
  options.check_stability = model.num_joints() < 100;
  NewtonWorkspace ws(model);
  EquilibriumResult r = SolveWithNewton(model, u, VectorXd::Zero(model.num_dofs()), 0.0, options, ws);
  return cache.emplace(key, std::move(r)).first->second;
}

// ----------------------------------------------------- 2. one equilibrium per backend

// kIpoptPrimal: Ipopt from the warm theta without WarmStart (what SolveEquilibrium does
// when lambda_start = 0); the same as kIpopt when cold.
enum class Backend { kIpopt, kIpoptPrimal, kNlopt, kNewton };

const char* BackendName(Backend b) {
  switch (b) {
    case Backend::kIpopt: return "ipopt";
    case Backend::kIpoptPrimal: return "ipopt_primal";
    case Backend::kNlopt: return "nlopt";
    case Backend::kNewton: return "newton";
  }
  return "?";
}

/// One timed problem: solve `model` at `u` from `start` (warm: with multiplier `lambda`).
struct SolveProblem {
  const Model* model = nullptr;
  VectorXd u;
  VectorXd start;
  double lambda = 0.0;
  bool warm = false;
  int expect_contact = -1;  // 1 / 0: the result must (not) be in contact; -1: no check
  std::string error;        // set when the warm start's reference solve failed
};

/// Cases: "paper_contact", "paper_free" (paper catheter, n = 9), "rod100" (n = 100).
/// Cold: from theta = 0. Warm: paper catheter at u + du from the equilibrium at u with its
/// contact force; rod from the equilibrium under a 1% smaller tip load.
SolveProblem MakeSolveProblem(const std::string& name, bool warm) {
  SolveProblem p;
  p.warm = warm;
  if (name == "rod100") {
    p.model = &Rod(100);
    p.u = VectorXd(0);
    p.expect_contact = 0;
    if (warm) {
      const EquilibriumResult& ref = Reference(Rod(100, kWarmLoad), p.u);
      if (!ref.is_success()) p.error = "reference solve failed: " + Describe(ref);
      p.start = ref.theta;
      p.lambda = ref.contact_force;
    }
  } else {
    const bool contact = name == "paper_contact";
    p.model = &PaperCatheter();
    const VectorXd& u0 = contact ? kPaperContactU : kPaperFreeU;
    p.expect_contact = contact ? 1 : 0;
    p.u = u0;
    if (warm) {
      const EquilibriumResult& ref = Reference(*p.model, u0);
      if (!ref.is_success()) p.error = "reference solve failed: " + Describe(ref);
      p.start = ref.theta;
      p.lambda = ref.contact_force;
      p.u = u0 + VectorXd::Constant(u0.size(), kWarmDu);
    }
  }
  if (!warm) p.start = VectorXd::Zero(p.model->num_dofs());
  return p;
}

EquilibriumResult Solve(Backend backend, const SolveProblem& p, const EquilibriumOptions& options,
                        NewtonWorkspace* ws) {
  switch (backend) {
    case Backend::kIpopt: {
      WarmStart warm;
      if (p.warm) warm = WarmStart{true, VectorXd::Constant(p.model->num_contacts(), p.lambda)};
      return SolveWithIpopt(*p.model, p.u, p.start, options, warm);
    }
    case Backend::kIpoptPrimal:
      return SolveWithIpopt(*p.model, p.u, p.start, options);
    case Backend::kNlopt:
      return SolveWithNlopt(*p.model, p.u, p.start, options);
    case Backend::kNewton:
      return SolveWithNewton(*p.model, p.u, p.start, p.warm ? p.lambda : 0.0, options, *ws);
  }
  return {};
}

/// Empty when r is a successful equilibrium of the expected kind; else what is wrong.
std::string CheckResult(const EquilibriumResult& r, int expect_contact) {
  if (!r.is_success()) return Describe(r);
  if (expect_contact >= 0 && r.in_contact != (expect_contact == 1)) {
    return Describe(r) + (r.in_contact ? ": in contact, expected free" : ": free, expected contact");
  }
  return {};
}

void BM_Equilibrium(benchmark::State& state, Backend backend, std::string case_name, bool warm) {
  const SolveProblem p = MakeSolveProblem(case_name, warm);
  if (!p.error.empty()) {
    state.SkipWithError(p.error.c_str());
    return;
  }
  EquilibriumOptions options;
  options.solver = backend == Backend::kNlopt    ? SolverKind::kNlopt
                   : backend == Backend::kNewton ? SolverKind::kNewton
                                                 : SolverKind::kIpopt;
  // n >= 100 Newton takes the sparse KKT path, which proves nothing about stability: the
  // dense eigenvalue check FinishEquilibrium would then run is O(n^3) and not part of the
  // solve, so it is off. (Ipopt and NLopt keep the default and pay for it: BM_StabilityCheck.)
  if (backend == Backend::kNewton && p.model->num_joints() >= 100) options.check_stability = false;
  // A workspace reused across iterations (Newton only), as a planner would hold one.
  std::unique_ptr<NewtonWorkspace> ws;
  if (backend == Backend::kNewton) ws = std::make_unique<NewtonWorkspace>(*p.model);

  EquilibriumResult r = Solve(backend, p, options, ws.get());
  std::string why = CheckResult(r, p.expect_contact);
  if (!why.empty()) {
    state.SkipWithError(why.c_str());
    return;
  }
  for (auto _ : state) {
    r = Solve(backend, p, options, ws.get());
    benchmark::DoNotOptimize(r.theta.data());
  }
  why = CheckResult(r, p.expect_contact);
  if (!why.empty()) {
    state.SkipWithError(why.c_str());
    return;
  }
  // The same equilibrium as Newton's (tolerance 1e-11) from theta = 0: max |dtheta| (rad).
  const EquilibriumResult& ref = Reference(*p.model, p.u);
  const double dtheta = ref.is_success() ? (r.theta - ref.theta).cwiseAbs().maxCoeff() : NAN;
  if (!(dtheta < 1e-4)) {
    state.SkipWithError(("not the reference equilibrium: max |theta - theta_ref| = " +
                         std::to_string(dtheta) + " rad; " + Describe(r)).c_str());
    return;
  }
  // NLopt's "iters" counts objective evaluations; Ipopt's and Newton's, iterations.
  state.counters["iters"] = r.iterations;
  state.counters["residual"] = r.kkt_residual;
  state.counters["lambda"] = r.contact_force;
  state.counters["dtheta"] = dtheta;
}

// ---------------------------------------- 3. Newton warm re-solve and Jacobian vs n

const char* KktName(KktBackend b) { return KktBackendName(b); }

void BM_NewtonWarm(benchmark::State& state, KktBackend kkt_backend) {
  const int n = static_cast<int>(state.range(0));
  // n = 9: the paper catheter in contact, at u + du from the equilibrium at u.
  // Rods: the full tip load from the equilibrium under a 1% smaller one.
  SolveProblem p;
  p.warm = true;
  if (n == 9) {
    p = MakeSolveProblem("paper_contact", true);
  } else {
    p.model = &Rod(n);
    p.u = VectorXd(0);
    p.expect_contact = 0;
    const EquilibriumResult& ref = Reference(Rod(n, kWarmLoad), p.u);
    if (!ref.is_success()) p.error = "reference solve failed: " + Describe(ref);
    p.start = ref.theta;
    p.lambda = ref.contact_force;
  }
  if (!p.error.empty()) {
    state.SkipWithError(p.error.c_str());
    return;
  }
  EquilibriumOptions options;
  options.solver = SolverKind::kNewton;
  // The sparse path cannot prove stability, so FinishEquilibrium would run its dense
  // O(n^3) eigenvalue check (BM_StabilityCheck): off for the sparse rows at every n, so
  // that they time the KKT backend and not that check (at n = 50 it is ~1.3 ms, more than
  // the whole solve). The dense path proves stability with its own Cholesky
  // factorisation, which is included in its time.
  if (kkt_backend == KktBackend::kSparse) options.check_stability = false;  // dense and structured prove it
  NewtonOptions newton;
  newton.backend = kkt_backend;
  NewtonWorkspace ws(*p.model, kkt_backend);

  EquilibriumResult r = SolveWithNewton(*p.model, p.u, p.start, p.lambda, options, ws, newton);
  std::string why = CheckResult(r, p.expect_contact);
  if (!why.empty()) {
    state.SkipWithError(why.c_str());
    return;
  }
  for (auto _ : state) {
    r = SolveWithNewton(*p.model, p.u, p.start, p.lambda, options, ws, newton);
    benchmark::DoNotOptimize(r.theta.data());
  }
  why = CheckResult(r, p.expect_contact);
  if (!why.empty()) state.SkipWithError(why.c_str());
  state.counters["nnz"] = static_cast<double>(ws.kkt.nonzeros());
  state.counters["iters"] = r.iterations;
}

void BM_Jacobians(benchmark::State& state, KktBackend kkt_backend) {
  const int n = static_cast<int>(state.range(0));
  // n = 9: the paper catheter in contact. Rods: with a coil triple on the tip link at
  // u = 0 (the same equilibrium as without it) so that J_q has 3 columns.
  const Model& model = n == 9 ? PaperCatheter() : Rod(n, kRodLoad, /*tip_coil=*/true);
  const VectorXd u = n == 9 ? kPaperContactU : VectorXd::Zero(3);
  const EquilibriumResult& eq = Reference(model, u);
  std::string why = CheckResult(eq, n == 9 ? 1 : 0);
  if (!why.empty()) {
    state.SkipWithError(("reference solve failed: " + why).c_str());
    return;
  }
  Data data(model);
  KktSystem kkt(model, kkt_backend);
  Jacobians jac;
  if (!ComputeJacobians(model, u, eq, data, kkt, &jac, &why)) {
    state.SkipWithError(why.c_str());
    return;
  }
  if (!jac.J_tip_u.allFinite() || jac.J_tip_u.norm() == 0.0) {
    state.SkipWithError("the tip Jacobian is zero or not finite");
    return;
  }
  // Both backends solve the same system: check against the dense one where it is cheap.
  if (kkt_backend != KktBackend::kDense && n <= 200) {
    Data data2(model);
    KktSystem dense(model, KktBackend::kDense);
    Jacobians ref;
    std::string why2;
    if (!ComputeJacobians(model, u, eq, data2, dense, &ref, &why2)) {
      state.SkipWithError(("dense reference Jacobian failed: " + why2).c_str());
      return;
    }
    const double err = (jac.J_tip_u - ref.J_tip_u).cwiseAbs().maxCoeff() /
                       ref.J_tip_u.cwiseAbs().maxCoeff();
    if (!(err < 1e-6)) {
      state.SkipWithError(("sparse and dense tip Jacobians differ, rel. err " + std::to_string(err)).c_str());
      return;
    }
  }
  for (auto _ : state) {
    ComputeJacobians(model, u, eq, data, kkt, &jac, &why);
    benchmark::DoNotOptimize(jac.J_tip_u.data());
  }
  state.counters["nnz"] = static_cast<double>(kkt.nonzeros());
}

// ------------------------------------------------------------------------ register

void RegisterAll() {
  const std::vector<int> sizes = {9, 25, 50, 100, 200, 1000};
  for (auto [name, fn] : std::vector<std::pair<const char*, void (*)(benchmark::State&)>>{
           {"BM_ForwardKinematics", BM_ForwardKinematics},
           {"BM_Energy", BM_Energy},
           {"BM_Gradient", BM_Gradient},
           {"BM_Hessian", BM_Hessian}}) {
    auto* b = benchmark::RegisterBenchmark(name, fn)->Unit(benchmark::kMicrosecond);
    for (int n : sizes) b->Arg(n);
  }
  auto* stability = benchmark::RegisterBenchmark("BM_StabilityCheck", BM_StabilityCheck)
                        ->Unit(benchmark::kMicrosecond);
  for (int n : {9, 50, 100, 200}) stability->Arg(n);

  for (const char* case_name : {"paper_contact", "paper_free", "rod100"}) {
    for (Backend backend :
         {Backend::kIpopt, Backend::kIpoptPrimal, Backend::kNlopt, Backend::kNewton}) {
      for (bool warm : {false, true}) {
        if (backend == Backend::kIpoptPrimal && !warm) continue;  // = ipopt cold
        const bool rod = std::string(case_name) == "rod100";
        // NLopt at n = 100: cold only, and only a few iterations.
        if (backend == Backend::kNlopt && rod && warm) continue;
        const std::string name = std::string(warm ? "BM_EquilibriumWarm/" : "BM_EquilibriumCold/") +
                                 BackendName(backend) + "/" + case_name;
        auto* b = benchmark::RegisterBenchmark(name.c_str(), BM_Equilibrium, backend,
                                               std::string(case_name), warm)
                      ->Unit(benchmark::kMicrosecond);
        if (backend == Backend::kNlopt && rod) b->Iterations(3);
      }
    }
  }

  for (KktBackend kkt : {KktBackend::kDense, KktBackend::kSparse, KktBackend::kStructured}) {
    for (auto [prefix, fn] :
         std::vector<std::pair<const char*, void (*)(benchmark::State&, KktBackend)>>{
             {"BM_NewtonWarm/", BM_NewtonWarm}, {"BM_Jacobians/", BM_Jacobians}}) {
      auto* b = benchmark::RegisterBenchmark((std::string(prefix) + KktName(kkt)).c_str(), fn, kkt)
                    ->Unit(benchmark::kMicrosecond);
      // Dense at n = 1000 factorises 3000 x 3000 matrices: dense stops at n = 200.
      for (int n : {9, 50, 100, 200, 1000}) {
        if (kkt == KktBackend::kDense && n > 200) continue;
        b->Arg(n);
      }
    }
  }
}

}  // namespace
}  // namespace cathplan

int main(int argc, char** argv) {
  // glibc's malloc adapts its mmap and trim thresholds to the allocations it has seen, and
  // UMFPACK allocates and frees its numeric factorisation and solve workspace on every
  // call: with the default, adaptive thresholds the sparse rows ran up to 6x slower when
  // they ran alone (filtered) than after the dense rows had raised the thresholds. Fixed
  // thresholds make every row independent of what ran before it. Set
  // CATHPLAN_BENCH_DEFAULT_MALLOC=1 to keep glibc's adaptive behaviour instead.
  const char* default_malloc = std::getenv("CATHPLAN_BENCH_DEFAULT_MALLOC");
  if (default_malloc == nullptr || std::string(default_malloc) != "1") {
    mallopt(M_MMAP_THRESHOLD, 64 << 20);
    mallopt(M_TRIM_THRESHOLD, 256 << 20);
  }
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  cathplan::RegisterAll();
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
