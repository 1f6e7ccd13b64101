#include "planner/stabilize.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include <Eigen/Cholesky>

#include "kkt/friction_jacobian.h"
#include "planner/replay.h"
#include "solver/proto_conversions.h"

namespace cathplan {
namespace {

using Clock = std::chrono::steady_clock;

// The held problem's static coefficient: far above any ratio a contact can carry, so that
// the stick test always holds the point (the cone removed) and reports the reaction.
constexpr double kHeldMu = 1e6;

Model HeldModel(const Model& model) {
  Model held = model;
  held.friction.mu_s = kHeldMu;
  held.friction.mu_k = std::min(model.friction.mu_k, kHeldMu);
  return held;
}

}  // namespace

bool StabilizeOptions::IsValid(const Model& model, std::string* why) const {
  auto fail = [&](const std::string& w) {
    *why = w;
    return false;
  };
  if (!std::isfinite(max_current) || max_current < 0.0) return fail("max_current must be >= 0 (0: unbounded)");
  if (max_iterations < 0 || max_iterations > 1000) return fail("max_iterations must be 0..1000");
  if (!flow_direction.allFinite()) return fail("flow_direction must be finite numbers");
  if (!std::isfinite(flow_diameter) || flow_diameter < 0.0) return fail("flow_diameter must be >= 0 (m)");
  if (!std::isfinite(max_flow_speed) || max_flow_speed <= 0.0 || max_flow_speed > 1e3) {
    return fail("max_flow_speed must be in (0, 1000] m/s");
  }
  if (!flow_direction.isZero(0.0) && flow_diameter == 0.0 && model.flow.diameter <= 0.0) {
    return fail("flow_diameter must be > 0 (the catheter's outer diameter, m): the model has no flow.diameter");
  }
  if (!model.has_surface()) return fail("model has no surface: there is no contact to stabilize");
  return sequence.equilibrium.IsValid(why);
}

int BoxLeastSquares(const MatrixXd& H, const VectorXd& g, const VectorXd& lo, const VectorXd& hi,
                    VectorXd* x_out) {
  const int n = static_cast<int>(g.size());
  // 0: free, -1: at lo, +1: at hi. The start x = 0 is feasible (lo <= 0 <= hi).
  std::vector<int> bound(n, 0);
  VectorXd x = VectorXd::Zero(n);
  int changes = 0;
  for (int round = 0; round < 4 * n + 10; ++round) {
    std::vector<int> free;
    for (int i = 0; i < n; ++i) {
      if (bound[i] == 0) free.push_back(i);
    }
    const int f = static_cast<int>(free.size());
    // The minimiser over the free variables, the bound ones held.
    VectorXd target = x;
    if (f > 0) {
      MatrixXd Hf(f, f);
      VectorXd rhs(f);
      for (int a = 0; a < f; ++a) {
        rhs[a] = -g[free[a]];
        for (int i = 0; i < n; ++i) {
          if (bound[i] != 0) rhs[a] -= H(free[a], i) * x[i];
        }
        for (int b = 0; b < f; ++b) Hf(a, b) = H(free[a], free[b]);
      }
      const VectorXd xf = Hf.llt().solve(rhs);
      for (int a = 0; a < f; ++a) target[free[a]] = xf[a];
    }
    // Walk towards it as far as the bounds allow.
    double alpha = 1.0;
    int blocking = -1;
    for (int i : free) {
      const double d = target[i] - x[i];
      if (d > 0.0 && target[i] > hi[i]) {
        const double a = (hi[i] - x[i]) / d;
        if (a < alpha) alpha = a, blocking = i;
      } else if (d < 0.0 && target[i] < lo[i]) {
        const double a = (lo[i] - x[i]) / d;
        if (a < alpha) alpha = a, blocking = i;
      }
    }
    x += alpha * (target - x);
    if (blocking >= 0) {
      bound[blocking] = target[blocking] > hi[blocking] ? 1 : -1;
      x[blocking] = bound[blocking] > 0 ? hi[blocking] : lo[blocking];
      ++changes;
      continue;
    }
    // Optimal over the free set: release the bound with the most wrong-signed multiplier.
    const VectorXd grad = H * x + g;
    int release = -1;
    double worst = 0.0;
    for (int i = 0; i < n; ++i) {
      const double wrong = bound[i] < 0 ? -grad[i] : bound[i] > 0 ? grad[i] : 0.0;
      if (wrong > worst) worst = wrong, release = i;
    }
    if (release < 0 || worst <= 1e-14 * (1.0 + grad.cwiseAbs().maxCoeff())) break;
    bound[release] = 0;
    ++changes;
  }
  *x_out = x;
  return changes;
}

HeldTip HoldTip(const Model& model, const SequenceState& hold, const VectorXd& u,
                const SequenceOptions& options) {
  HeldTip out;
  const Model held = HeldModel(model);
  SequenceSolver seq(held, options);
  seq.set_state(hold);
  out.eq = seq.Step(u);
  if (!out.eq.is_success()) {
    out.why = "the held equilibrium does not converge: " + out.eq.message;
    return out;
  }
  if (out.eq.contacts.empty() || !out.eq.contacts[0].in_contact || out.eq.contacts[0].force <= 0.0) {
    out.why = "the tip lifts off the surface";
    return out;
  }
  out.ok = true;
  out.force = out.eq.contacts[0].force;
  out.tangential = out.eq.contacts[0].tangential;
  return out;
}

bool HeldRatioJacobian(const Model& model, const SequenceState& hold, const VectorXd& u, const HeldTip& at,
                       Vec3* rho, MatrixXd* Jr, std::string* why) {
  FrictionJacobians J;
  if (!ComputeFrictionJacobians(HeldModel(model), u, at.eq, hold, &J, why)) return false;
  const auto tip = std::find(J.frictional.begin(), J.frictional.end(), 0);
  if (tip == J.frictional.end()) {
    *why = "the tip is not held";
    return false;
  }
  const int c = static_cast<int>(tip - J.frictional.begin());
  *rho = at.tangential / at.force;
  *Jr = (J.dtangential_du.middleRows(3 * c, 3) - *rho * J.dlambda_du.transpose()) / at.force;
  return true;
}

Model WithFlow(const Model& model, const Vec3& direction, double speed, double diameter) {
  Model m = model;
  m.flow.velocity = speed * direction;
  if (diameter > 0.0) m.flow.diameter = diameter;
  return m;
}

bool SurvivesFlow(const Model& model, const SequenceState& hold, const VectorXd& u, const Vec3& direction,
                  double speed, const StabilizeOptions& options, std::string* limit) {
  if (!model.friction.enabled()) {
    *limit = "frictionless";
    return false;
  }
  const Model m = WithFlow(model, direction, speed, options.flow_diameter);
  SequenceSolver seq(m, options.sequence);
  seq.set_state(hold);
  const EquilibriumResult r = seq.Step(u);
  if (!r.is_success()) {
    *limit = "no equilibrium";
    return false;
  }
  if (r.contacts.empty() || !r.contacts[0].in_contact || r.contacts[0].force <= 0.0) {
    *limit = "lift-off";
    return false;
  }
  if (!r.contacts[0].sticking) {
    *limit = "slip";
    return false;
  }
  return true;
}

FlowSurvival SurvivableFlow(const Model& model, const SequenceState& hold, const VectorXd& u,
                            const Vec3& direction, const StabilizeOptions& options) {
  FlowSurvival out;
  std::string limit;
  if (!SurvivesFlow(model, hold, u, direction, 0.0, options, &limit)) {
    out.limit = limit;
    return out;
  }
  // Doubling from the ceiling / 2^16 up (drag grows as s^2: 16 doublings span 1e9 in
  // force), then bisection between the last speed survived and the first not.
  const double top = options.max_flow_speed;
  double ok = 0.0, bad = -1.0;
  auto cancelled = [&] { return options.cancel && options.cancel->load(); };
  for (double s = top / 65536.0; !cancelled(); s = std::min(2.0 * s, top)) {
    if (SurvivesFlow(model, hold, u, direction, s, options, &limit)) {
      ok = s;
      if (s >= top) break;
    } else {
      bad = s;
      out.limit = limit;
      break;
    }
  }
  if (cancelled()) return {0.0, "cancelled"};
  if (bad < 0.0) {
    out.speed = top;
    out.limit = "none";
    return out;
  }
  while (bad - ok > options.flow_tolerance * bad && !cancelled()) {
    const double mid = 0.5 * (ok + bad);
    if (SurvivesFlow(model, hold, u, direction, mid, options, &limit)) {
      ok = mid;
    } else {
      bad = mid;
      out.limit = limit;
    }
  }
  out.speed = ok;
  return out;
}

StabilizeResult Stabilize(const Model& model, const VectorXd& u0, const EquilibriumResult* previous,
                          const StabilizeOptions& options) {
  const auto t0 = Clock::now();
  StabilizeResult res;
  res.start_currents = u0;
  res.currents = u0;
  auto finish = [&](Status status, const std::string& message) {
    res.status = status;
    res.message = message;
    res.solve_seconds = std::chrono::duration<double>(Clock::now() - t0).count();
    return res;
  };
  std::string why;
  if (!options.IsValid(model, &why)) return finish(Status::kInvalidRequest, why);
  const int M = model.num_currents();
  if (u0.size() != M || !u0.allFinite()) {
    return finish(Status::kInvalidRequest, "currents must be " + std::to_string(M) + " finite numbers");
  }
  const double umax = options.max_current > 0.0 ? options.max_current : std::numeric_limits<double>::infinity();
  for (int i = 0; i < M; ++i) {
    if (std::abs(u0[i]) > umax) {
      return finish(Status::kInvalidRequest, "currents[" + std::to_string(i) + "] = " + std::to_string(u0[i]) +
                                                 " A exceeds max_current " + std::to_string(umax) + " A");
    }
  }

  // The hold state: the contact as it is at u0.
  SequenceSolver seq(model, options.sequence);
  EquilibriumResult start;
  if (previous) {
    seq.set_state(SequenceSolver::StateFromResult(*previous));
    start = seq.Step(u0);
  } else {
    start = seq.Start(u0);
  }
  ++res.resolves;
  if (start.status == Status::kInvalidRequest) return finish(Status::kInvalidRequest, start.message);
  if (!start.is_success()) return finish(start.status, "the start equilibrium: " + start.message);
  if (start.contacts.empty() || !start.contacts[0].in_contact || start.contacts[0].force <= 0.0) {
    return finish(Status::kUnreachable, "the tip is not in contact at the start currents: nothing to hold");
  }
  const SequenceState hold = seq.state();
  res.hold_point = start.contacts[0].position;

  HeldTip at = HoldTip(model, hold, u0, options.sequence);
  ++res.resolves;
  if (!at.ok) return finish(Status::kNotConverged, "the tip held at the start currents: " + at.why);
  res.start_ratio = at.ratio();
  res.start_force = at.force;

  // Levenberg-Marquardt on rho = f_t / f_n with the current limits as a box.
  VectorXd u = u0;
  std::vector<VectorXd> path{u0};
  double mu = -1.0;
  bool stalled = false;
  auto cancelled = [&] { return options.cancel && options.cancel->load(); };
  for (int it = 0; it < options.max_iterations && at.ratio() > options.ratio_tolerance; ++it) {
    if (cancelled()) return finish(Status::kNotConverged, "cancelled after " + std::to_string(it) + " iterations");
    Vec3 rho;
    MatrixXd Jr;
    if (!HeldRatioJacobian(model, hold, u, at, &rho, &Jr, &why)) {
      return finish(Status::kNotConverged, "the held tip's Jacobians at iteration " + std::to_string(it) + ": " + why);
    }
    const MatrixXd JtJ = Jr.transpose() * Jr;
    const VectorXd g = Jr.transpose() * rho;
    if (mu < 0.0) mu = 1e-6 * std::max(JtJ.trace() / M, std::numeric_limits<double>::min());
    VectorXd lo(M), hi(M);
    for (int i = 0; i < M; ++i) lo[i] = -umax - u[i], hi[i] = umax - u[i];
    bool accepted = false;
    for (int tries = 0; tries < 12 && !accepted; ++tries) {
      VectorXd du;
      BoxLeastSquares(JtJ + mu * MatrixXd::Identity(M, M), g, lo, hi, &du);
      const double predicted = rho.squaredNorm() - (rho + Jr * du).squaredNorm();
      if (!(predicted > 0.0)) {
        mu *= 10.0;
        continue;
      }
      const VectorXd trial = u + du;
      HeldTip next = HoldTip(model, hold, trial, options.sequence);
      ++res.resolves;
      const double actual = next.ok ? rho.squaredNorm() - next.ratio() * next.ratio() : -1.0;
      if (next.ok && actual > 0.0) {
        accepted = true;
        u = trial;
        at = std::move(next);
        path.push_back(u);
        mu *= actual >= 0.25 * predicted ? 0.3 : 2.0;
      } else {
        mu *= 10.0;
      }
    }
    ++res.iterations;
    if (!accepted) {
      stalled = true;
      break;
    }
  }
  res.currents = u;

  // The re-solve with the model's own friction: the accepted currents in order from the
  // hold state (each step a small change, as an experiment would apply them).
  SequenceSolver check(model, options.sequence);
  check.set_state(hold);
  EquilibriumResult r;
  for (size_t k = 1; k < path.size(); ++k) {
    r = check.Step(path[k]);
    ++res.resolves;
    if (!r.is_success()) return finish(Status::kNotConverged, "the re-solve at the stabilized currents: " + r.message);
  }
  if (path.size() == 1) r = start;
  res.equilibrium = r;
  res.tip_displacement = (r.tip - res.hold_point).norm();
  res.sticking = !r.contacts.empty() && r.contacts[0].sticking;
  const bool in_contact = !r.contacts.empty() && r.contacts[0].in_contact;
  res.force = in_contact ? r.contacts[0].force : 0.0;
  // The ratio at u*: the re-solve's when it sticks (the same point held), else the held one's.
  res.ratio = res.sticking && res.force > 0.0 ? r.contacts[0].tangential.norm() / res.force : at.ratio();

  if (!options.flow_direction.isZero(0.0)) {
    res.flow_searched = true;
    res.flow_direction = options.flow_direction.normalized();
    res.max_flow_speed = options.max_flow_speed;
    res.start_flow = SurvivableFlow(model, hold, u0, res.flow_direction, options);
    res.stabilized_flow = SurvivableFlow(model, hold, u, res.flow_direction, options);
    if (cancelled()) return finish(Status::kNotConverged, "cancelled in the survivable-flow search");
  }

  char buf[256];
  std::snprintf(buf, sizeof buf, "ratio %.6g -> %.6g in %d iterations (%d re-solves), tip %.3g mm from the hold point%s",
                res.start_ratio, res.ratio, res.iterations, res.resolves, 1e3 * res.tip_displacement,
                stalled ? "; stopped: no step lowers the ratio further (limits or a minimum)" : "");
  if (!in_contact) return finish(Status::kNotConverged, std::string(buf) + "; the re-solved tip lost contact");
  if (res.tip_displacement > options.hold_tolerance) {
    return finish(Status::kNotConverged, std::string(buf) + "; the re-solved tip did not stay at the hold point");
  }
  return finish(Status::kOk, buf);
}

bool StabilizeInputFromProto(const Model& model, const v1::StabilizeRequest& q, VectorXd* u0,
                             StabilizeOptions* o, std::string* why) {
  std::vector<std::string> bad;
  const int M = model.num_currents();
  *u0 = VectorXd::Zero(M);
  if (q.currents_size() != 0 && q.currents_size() != M) {
    bad.push_back("currents must have " + std::to_string(M) + " numbers (3 per actuator), not " +
                  std::to_string(q.currents_size()));
  } else if (q.currents_size() == M) {
    *u0 = ToVector(q.currents());
    if (!u0->allFinite()) bad.push_back("currents must be finite numbers");
  }
  *o = StabilizeOptions();
  o->sequence = SequenceOptionsFor(FromProto(q.solver()));
  if (!v1::Solver_IsValid(q.solver())) bad.push_back("solver is not a Solver value");
  o->max_current = q.max_current();
  if (q.max_iterations() > 0) o->max_iterations = static_cast<int>(std::min<uint32_t>(q.max_iterations(), 100000));
  if (q.flow_direction_size() != 0) {
    if (q.flow_direction_size() != 3) {
      bad.push_back("flow_direction must have 3 numbers");
    } else {
      o->flow_direction = Vec3(q.flow_direction(0), q.flow_direction(1), q.flow_direction(2));
      if (!o->flow_direction.allFinite() || o->flow_direction.isZero(0.0)) {
        bad.push_back("flow_direction must be a finite, non-zero vector");
        o->flow_direction.setZero();
      }
    }
  }
  o->flow_diameter = q.flow_diameter();
  if (q.max_flow_speed() != 0.0) o->max_flow_speed = q.max_flow_speed();
  std::string w;
  if (!o->IsValid(model, &w)) bad.push_back(w);
  if (bad.empty()) return true;
  *why = bad[0];
  for (size_t i = 1; i < bad.size(); ++i) *why += "; " + bad[i];
  return false;
}

void ToProto(const Model& model, const StabilizeResult& r, v1::StabilizeResponse* out) {
  out->Clear();
  out->set_status(ToProto(r.status));
  out->set_message(r.message);
  for (int i = 0; i < r.start_currents.size(); ++i) out->add_start_currents(r.start_currents[i]);
  for (int i = 0; i < r.currents.size(); ++i) out->add_currents(r.currents[i]);
  out->set_start_ratio(r.start_ratio);
  out->set_ratio(r.ratio);
  out->set_start_force(r.start_force);
  out->set_force(r.force);
  if (r.status != Status::kInvalidRequest) {
    for (int i = 0; i < 3; ++i) out->add_hold_point(r.hold_point[i]);
  }
  out->set_tip_displacement(r.tip_displacement);
  out->set_sticking(r.sticking);
  out->set_iterations(r.iterations);
  out->set_resolves(r.resolves);
  if (r.equilibrium.theta.size() > 0) ToProto(model, r.equilibrium, out->mutable_equilibrium());
  if (r.flow_searched) {
    v1::StabilizeFlow* f = out->mutable_flow();
    for (int i = 0; i < 3; ++i) f->add_direction(r.flow_direction[i]);
    f->set_start_speed(r.start_flow.speed);
    f->set_start_limit(r.start_flow.limit);
    f->set_stabilized_speed(r.stabilized_flow.speed);
    f->set_stabilized_limit(r.stabilized_flow.limit);
    f->set_max_speed(r.max_flow_speed);
  }
  out->set_solve_seconds(r.solve_seconds);
}

}  // namespace cathplan
