// Contact stability (planner/stabilize.h) and the flow's drag (model/model.h Flow): the drag's
// energy, gradient, Hessian and Jacobians against a closed form and central differences;
// no drag at v = 0 exactly; stabilize lowers the contact ratio with the tip held (re-solved
// with friction) on the paper catheter and on rods and surfaces of our own; the survivable
// flow re-solved just below and just above.
#include "planner/stabilize.h"

#include <gtest/gtest.h>

#include <cstdio>
#include <random>

#include "kkt/jacobians.h"
#include "kkt/solve.h"
#include "model/kinematics.h"
#include "planner/planner.h"
#include "tests/contact_fixtures.h"

namespace cathplan::testing {
namespace {

// Central differences with h = 1e-6 (rad, A) carry ~1e-10 relative round-off and O(h^2)
// truncation: the 1e-6 bound leaves room for both.
constexpr double kTolerance = 1e-6;
constexpr double kStep = 1e-6;
// The bound on the re-solved tip's motion.
constexpr double kHoldBound = 1e-4;  // m

Model WithFriction(v1::Model proto, double mu_s, double mu_k) {
  proto.mutable_surface()->mutable_friction()->set_static_(mu_s);
  proto.mutable_surface()->mutable_friction()->set_kinetic(mu_k);
  return Validated(proto);
}

v1::Model RodBesidePlane() {
  v1::Model proto = SteerableRod(8);
  proto.set_name("rod-beside-plane");
  SetPlane(&proto, Vec3(0.006, 0, 0), Vec3(-1, 0, 0), Vec3(0, 1, 0));
  return proto;
}

// Models with a flow (3 mm catheter in blood at `speed` along `dir`) of several shapes.
struct FlowCase {
  std::string name;
  Model model;
};

std::vector<FlowCase> FlowCases(double speed) {
  std::vector<FlowCase> cases;
  auto add = [&](const std::string& name, Model m, const Vec3& dir) {
    m.flow.velocity = speed * dir.normalized();
    m.flow.diameter = 0.003;
    cases.push_back({name, m});
  };
  add("paper", PaperCatheter(), Vec3(1, 0.5, 0.2));
  add("rod-beside-sphere", Validated(RodBesideSphere()), Vec3(0, 1, -0.3));
  add("rod-in-tube", Validated(RodInTube()), Vec3(0.2, 0.1, 1));
  return cases;
}

TEST(FlowDrag, ZeroVelocityEqualsNoDragExactly) {
  // From the model file: a flow message with v = 0 (and v absent) is no drag at all.
  for (const char* velocity : {"[0, 0, 0]", "[]"}) {
    v1::Model proto;
    Model with, without;
    std::string error;
    std::string json = BundledModelJson("paper-catheter");
    ASSERT_TRUE(ParseModelJson(json, &proto, &without, &error)) << error;
    json.insert(json.rfind('}'), std::string(", \"flow\": {\"velocity\": ") + velocity + ", \"diameter\": 0.003}");
    ASSERT_TRUE(ParseModelJson(json, &proto, &with, &error)) << error;
    EXPECT_EQ(with.flow.diameter, 0.003);
    EXPECT_EQ(with.flow.density, 1060.0);  // blood's defaults
    EXPECT_EQ(with.flow.drag_coefficient, 1.2);
    std::mt19937 rng(7);
    const VectorXd theta = RandomVector(with.num_dofs(), 0.4, rng), u = RandomVector(6, 0.2, rng);
    Data a(with), b(without);
    ForwardKinematics(with, theta, a);
    ForwardKinematics(without, theta, b);
    ComputeLoads(with, u, Vec3::Zero(), a);
    ComputeLoads(without, u, Vec3::Zero(), b);
    EXPECT_EQ(Energy(with, u, a), Energy(without, u, b));
    VectorXd ga(with.num_dofs()), gb(with.num_dofs());
    Gradient(with, a, ga);
    Gradient(without, b, gb);
    EXPECT_EQ(ga, gb);
    MatrixXd Ha(with.num_dofs(), with.num_dofs()), Hb = Ha;
    Hessian(with, a, Ha);
    Hessian(without, b, Hb);
    EXPECT_EQ(Ha, Hb);
    const VectorXd uc = (VectorXd(6) << 0, 0.8, -0.9, 0, 0.5, -0.6).finished();
    const VectorXd straight = VectorXd::Zero(with.num_dofs());
    const EquilibriumResult ea = SolveEquilibrium(with, uc, straight, {}, 0.0);
    const EquilibriumResult eb = SolveEquilibrium(without, uc, straight, {}, 0.0);
    ASSERT_TRUE(eb.is_success()) << eb.message;
    EXPECT_EQ(ea.theta, eb.theta);
    EXPECT_EQ(ea.energy, eb.energy);
  }
}

TEST(FlowDrag, BadFlowFieldsAreNamed) {
  struct Bad {
    const char* flow;
    const char* names;
  } bad[] = {{"{\"velocity\": [0.1, 0, 0]}", "flow.diameter"},
             {"{\"velocity\": [0.1, 0], \"diameter\": 0.003}", "flow.velocity"},
             {"{\"density\": -1}", "flow.density"},
             {"{\"drag_coefficient\": -0.5}", "flow.drag_coefficient"}};
  for (const Bad& b : bad) {
    std::string json = BundledModelJson("paper-catheter");
    json.insert(json.rfind('}'), std::string(", \"flow\": ") + b.flow);
    v1::Model proto;
    Model m;
    std::string error;
    EXPECT_FALSE(ParseModelJson(json, &proto, &m, &error)) << b.flow;
    EXPECT_NE(error.find(b.names), std::string::npos) << error;
  }
}

// The drag's part of the energy is the dead loads' potential -sum_j f_j^T p_mid,j, computed
// here from the frames alone; its gradient and Hessian (with the flow minus without) against
// central differences of that part, relative to the drag part's own size.
TEST(FlowDrag, EnergyGradientHessianAgainstClosedFormAndDifferences) {
  for (const FlowCase& c : FlowCases(0.4)) {
    const Model& m = c.model;
    Model still = m;
    still.flow = Flow();
    std::mt19937 rng(11);
    const VectorXd theta = RandomVector(m.num_dofs(), 0.5, rng), u = RandomVector(m.num_currents(), 0.2, rng);
    const Vec3 per_length = 0.5 * 1060.0 * 1.2 * 0.003 * m.flow.velocity.norm() * m.flow.velocity;
    auto drag_energy = [&](const VectorXd& th) {
      Data a(m), b(still);
      ForwardKinematics(m, th, a);
      ForwardKinematics(still, th, b);
      return VectorXd::Constant(1, Energy(m, u, a) - Energy(still, u, b));
    };
    auto drag_gradient = [&](const VectorXd& th) {
      Data a(m), b(still);
      ForwardKinematics(m, th, a);
      ForwardKinematics(still, th, b);
      ComputeLoads(m, u, Vec3::Zero(), a);
      ComputeLoads(still, u, Vec3::Zero(), b);
      VectorXd ga(m.num_dofs()), gb(m.num_dofs());
      Gradient(m, a, ga);
      Gradient(still, b, gb);
      return VectorXd(ga - gb);
    };
    Data d(m);
    ForwardKinematics(m, theta, d);
    double closed = 0.0;
    for (int j = 0; j <= m.num_joints(); ++j) {
      const double l = m.link_length[j];
      closed -= (per_length * l).dot(d.p[j] + d.R[j].col(2) * (0.5 * l));
    }
    EXPECT_NEAR(drag_energy(theta)[0], closed, 1e-12 * std::abs(closed)) << c.name;
    const VectorXd g = drag_gradient(theta);
    const MatrixXd g_fd = CentralDifference(drag_energy, theta, kStep).transpose();
    EXPECT_GT(g.norm(), 0.0) << c.name;
    EXPECT_LT(RelativeError(g, g_fd), kTolerance) << c.name;
    Data a(m), b(still);
    ForwardKinematics(m, theta, a);
    ForwardKinematics(still, theta, b);
    ComputeLoads(m, u, Vec3::Zero(), a);
    ComputeLoads(still, u, Vec3::Zero(), b);
    MatrixXd Ha(m.num_dofs(), m.num_dofs()), Hb = Ha;
    Hessian(m, a, Ha);
    Hessian(still, b, Hb);
    const MatrixXd H_fd = CentralDifference(drag_gradient, theta, kStep);
    EXPECT_LT(RelativeError(Ha - Hb, H_fd), kTolerance) << c.name;
    EXPECT_LT(RelativeError(Ha - Hb, (Ha - Hb).transpose()), 1e-12) << c.name;  // conservative
  }
}

// J_q and the tip's Jacobian at an equilibrium with the flow against central differences of
// re-solved equilibria; the flow changes them (the test tells flow from no flow).
TEST(FlowDrag, JacobiansAgainstResolvedEquilibria) {
  const VectorXd paper_u = (VectorXd(6) << 0, 0.8, -0.9, 0, 0.5, -0.6).finished();
  for (const FlowCase& c : FlowCases(0.05)) {
    const Model& m = c.model;
    const VectorXd u = c.name == "paper" ? paper_u : VectorXd(VectorXd::Constant(m.num_currents(), 0.01));
    EquilibriumOptions opts;
    const VectorXd straight = VectorXd::Zero(m.num_dofs());
    const EquilibriumResult eq = SolveEquilibrium(m, u, straight, opts, 0.0);
    ASSERT_TRUE(eq.is_success()) << c.name << ": " << eq.message;
    Data data(m);
    KktSystem kkt(m);
    Jacobians J;
    std::string why;
    ASSERT_TRUE(ComputeJacobians(m, u, eq, data, kkt, &J, &why)) << why;
    NewtonWorkspace ws(m);
    auto tip = [&](const VectorXd& v) {
      const EquilibriumResult r = SolveWithNewton(m, v, eq.theta, eq.lambda(), opts, ws);
      EXPECT_TRUE(r.is_success()) << r.message;
      VectorXd out(3 + m.num_dofs());
      out << r.tip, r.theta;
      return out;
    };
    const MatrixXd fd = CentralDifference(tip, u, kStep);
    EXPECT_LT(RelativeError(J.J_tip_u, fd.topRows(3)), kTolerance) << c.name;
    EXPECT_LT(RelativeError(J.dtheta_du, fd.bottomRows(m.num_dofs())), kTolerance) << c.name;
    // Without the flow the Jacobian differs by far more than the tolerance.
    Model still = m;
    still.flow = Flow();
    const EquilibriumResult e0 = SolveEquilibrium(still, u, straight, opts, 0.0);
    ASSERT_TRUE(e0.is_success());
    Data d0(still);
    KktSystem k0(still);
    Jacobians J0;
    ASSERT_TRUE(ComputeJacobians(still, u, e0, d0, k0, &J0, &why)) << why;
    EXPECT_GT(RelativeError(J0.J_tip_u, fd.topRows(3)), 100 * kTolerance) << c.name;
    std::printf("[flow %s] in contact %d, tip moved by the flow %.3f mm\n", c.name.c_str(),
                eq.contacts.empty() ? 0 : int(eq.contacts[0].in_contact), 1e3 * (eq.tip - e0.tip).norm());
  }
}

TEST(BoxLeastSquares, MeetsTheOptimalityConditions) {
  std::mt19937 rng(3);
  for (int trial = 0; trial < 50; ++trial) {
    const int n = 2 + trial % 9;
    const MatrixXd A = RandomVector(n * n, 1.0, rng).reshaped(n, n);
    const MatrixXd H = A.transpose() * A + 1e-3 * MatrixXd::Identity(n, n);
    const VectorXd g = RandomVector(n, 2.0, rng);
    const VectorXd lo = -RandomVector(n, 1.0, rng).cwiseAbs(), hi = RandomVector(n, 1.0, rng).cwiseAbs();
    VectorXd x;
    BoxLeastSquares(H, g, lo, hi, &x);
    const VectorXd grad = H * x + g;
    const double scale = 1e-10 * (1.0 + grad.cwiseAbs().maxCoeff());
    for (int i = 0; i < n; ++i) {
      EXPECT_GE(x[i], lo[i] - 1e-15);
      EXPECT_LE(x[i], hi[i] + 1e-15);
      if (x[i] > lo[i] && x[i] < hi[i]) { EXPECT_NEAR(grad[i], 0.0, scale) << trial; }
      if (x[i] == lo[i]) { EXPECT_GE(grad[i], -scale) << trial; }
      if (x[i] == hi[i]) { EXPECT_LE(grad[i], scale) << trial; }
    }
    // No feasible random point does better (convexity: a sanity check beside the KKT one).
    const double best = 0.5 * x.dot(H * x) + g.dot(x);
    for (int k = 0; k < 200; ++k) {
      VectorXd y = RandomVector(n, 1.0, rng);
      y = y.cwiseMax(lo).cwiseMin(hi);
      EXPECT_GE(0.5 * y.dot(H * y) + g.dot(y), best - 1e-12);
    }
  }
}

// A stabilize case: the contact made at u_made, then the currents u0 that load it (it
// sticks with some ratio): the previous answer's state, as `--previous` gives it.
struct StabilizeCase {
  std::string name;
  Model model;
  VectorXd u_made, u0;
  Vec3 flow_direction;
};

EquilibriumResult Made(const StabilizeCase& c) {
  SequenceSolver seq(c.model);
  return seq.Start(c.u_made);
}

std::vector<StabilizeCase> StabilizeCases() {
  std::vector<StabilizeCase> cases;
  {
    const Model frictionless = PaperCatheter();
    const auto via = Trajectory("circle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
    const PlanResult plan = PlanPath(frictionless, VectorXd::Zero(6), via, {});
    EXPECT_TRUE(plan.is_success()) << plan.message;
    // The first step in contact, then a quarter of the way to the one 3 steps on: loaded.
    size_t k = 0;
    while (k + 3 < plan.steps.size() && !plan.steps[k].in_contact) ++k;
    k = std::min(k + 6, plan.steps.size() - 4);  // pressed a little harder than at first touch
    StabilizeCase c{"paper-catheter", frictionless, plan.steps[k].currents, {}, Vec3(1, 0, 0)};
    c.model.friction = Friction{0.3, 0.2};
    c.u0 = c.u_made + 0.02 * (plan.steps[k + 3].currents - c.u_made);
    cases.push_back(c);
  }
  {
    StabilizeCase c{"rod-beside-sphere", WithFriction(RodBesideSphere(), 0.3, 0.2), {}, {}, Vec3(0, 1, 0)};
    c.u_made = VectorXd::Zero(c.model.num_currents());
    c.u_made[0] = -0.02;
    c.u_made[3] = -0.03;
    c.u0 = c.u_made;
    c.u0[1] = 0.004;
    c.u0[4] = -0.003;
    cases.push_back(c);
  }
  {
    StabilizeCase c{"rod-beside-plane", WithFriction(RodBesidePlane(), 0.25, 0.15), {}, {}, Vec3(0, 0.6, 0.8)};
    c.u_made = VectorXd::Zero(c.model.num_currents());
    c.u_made[0] = -0.018;
    c.u_made[3] = -0.027;
    c.u0 = c.u_made;
    c.u0[1] = 0.004;
    c.u0[4] = 0.003;
    cases.push_back(c);
  }
  return cases;
}

TEST(Stabilize, LowersTheRatioWithTheTipHeld) {
  for (const StabilizeCase& c : StabilizeCases()) {
    const EquilibriumResult made = Made(c);
    ASSERT_TRUE(made.is_success()) << c.name << ": " << made.message;
    ASSERT_TRUE(made.contacts[0].in_contact) << c.name;
    StabilizeOptions o;
    const StabilizeResult r = Stabilize(c.model, c.u0, &made, o);
    ASSERT_TRUE(r.status == Status::kOk) << c.name << ": " << r.message;
    std::printf("[stabilize %s] ratio %.4f -> %.3g (%.1f%% lower), f_n %.4f -> %.4f N, |du| %.4f A, tip %.2e m, %d it, %d re-solves, %.1f ms\n",
                c.name.c_str(), r.start_ratio, r.ratio, 100 * (1 - r.ratio / r.start_ratio), r.start_force,
                r.force, (r.currents - r.start_currents).norm(), r.tip_displacement, r.iterations, r.resolves,
                1e3 * r.solve_seconds);
    // The start is loaded (it sticks with a ratio the case chose), and stabilize lowers it
    // to a small fraction.
    EXPECT_GT(r.start_ratio, 0.02) << c.name;
    EXPECT_LT(r.ratio, 0.1 * r.start_ratio) << c.name;
    EXPECT_LT(r.tip_displacement, kHoldBound) << c.name;
    EXPECT_TRUE(r.sticking) << c.name;
    // Independently: a fresh sequence from the same previous answer straight to u*
    // (one step) holds the tip at the hold point with the ratio reported.
    SequenceSolver seq(c.model);
    seq.set_state(SequenceSolver::StateFromResult(made));
    const EquilibriumResult at_u0 = seq.Step(c.u0);
    ASSERT_TRUE(at_u0.is_success());
    EXPECT_TRUE(at_u0.contacts[0].sticking) << c.name << ": the case should stick at u0";
    EXPECT_NEAR(at_u0.contacts[0].tangential.norm() / at_u0.contacts[0].force, r.start_ratio, 1e-9) << c.name;
    const EquilibriumResult at_star = seq.Step(r.currents);
    ASSERT_TRUE(at_star.is_success());
    EXPECT_TRUE(at_star.contacts[0].sticking) << c.name;
    EXPECT_LT((at_star.tip - r.hold_point).norm(), kHoldBound) << c.name;
    EXPECT_NEAR(at_star.contacts[0].tangential.norm() / at_star.contacts[0].force, r.ratio,
                1e-9 + 1e-6 * r.start_ratio) << c.name;
    // Frictionless the same currents bring the free tip back to the hold point (f_t ~ 0
    // means the frictionless equilibrium sits there): an independent solver's check.
    Model frictionless = c.model;
    frictionless.friction = Friction();
    const EquilibriumResult free = SolveEquilibrium(frictionless, r.currents, at_star.theta, {}, at_star.lambda());
    ASSERT_TRUE(free.is_success()) << free.message;
    EXPECT_LT((free.tip - r.hold_point).norm(), kHoldBound) << c.name;
  }
}

// The first-order model of every Gauss-Newton step: d(f_t / f_n)/du of the held tip against
// central differences of held re-solves, at the start and half way to the answer.
TEST(Stabilize, RatioJacobianAgainstResolvedDifferences) {
  for (const StabilizeCase& c : StabilizeCases()) {
    const EquilibriumResult made = Made(c);
    ASSERT_TRUE(made.is_success());
    SequenceSolver seq(c.model);
    seq.set_state(SequenceSolver::StateFromResult(made));
    ASSERT_TRUE(seq.Step(c.u0).is_success());
    const SequenceState hold = seq.state();
    const StabilizeResult r = Stabilize(c.model, c.u0, &made, {});
    for (const VectorXd& u : {c.u0, VectorXd(0.5 * (c.u0 + r.currents))}) {
      const HeldTip at = HoldTip(c.model, hold, u, {});
      ASSERT_TRUE(at.ok) << at.why;
      Vec3 rho;
      MatrixXd J;
      std::string why;
      ASSERT_TRUE(HeldRatioJacobian(c.model, hold, u, at, &rho, &J, &why)) << why;
      auto ratio = [&](const VectorXd& v) {
        const HeldTip h = HoldTip(c.model, hold, v, {});
        EXPECT_TRUE(h.ok) << h.why;
        return VectorXd(h.tangential / h.force);
      };
      EXPECT_LT((rho - ratio(u)).norm(), 1e-12 * (1 + rho.norm())) << c.name;
      const MatrixXd fd = CentralDifference(ratio, u, kStep);
      EXPECT_LT(RelativeError(J, fd), kTolerance) << c.name;
    }
  }
}

TEST(Stabilize, KeepsTheCurrentLimits) {
  for (const StabilizeCase& c : StabilizeCases()) {
    const EquilibriumResult made = Made(c);
    ASSERT_TRUE(made.is_success());
    StabilizeOptions o;
    const StabilizeResult free = Stabilize(c.model, c.u0, &made, o);
    // A limit that binds: half way between the largest start current and the largest
    // current of the unbounded answer (when that is larger; else the start's).
    const double start_max = c.u0.cwiseAbs().maxCoeff(), free_max = free.currents.cwiseAbs().maxCoeff();
    o.max_current = std::max(start_max, 0.5 * (start_max + free_max));
    const bool binds = free_max > o.max_current;
    const StabilizeResult r = Stabilize(c.model, c.u0, &made, o);
    ASSERT_NE(r.status, Status::kInvalidRequest) << r.message;
    EXPECT_LE(r.currents.cwiseAbs().maxCoeff(), o.max_current * (1 + 1e-12)) << c.name;
    EXPECT_LE(r.ratio, r.start_ratio) << c.name;
    EXPECT_LT(r.tip_displacement, kHoldBound) << c.name;
    std::printf("[stabilize %s, |u| <= %.4f A%s] ratio %.4f -> %.3g (unbounded: %.3g)\n", c.name.c_str(), o.max_current,
                binds ? ", binding" : "", r.start_ratio, r.ratio, free.ratio);
    if (binds) {
      EXPECT_GT((r.currents - free.currents).norm(), 0.0) << c.name;  // another answer
    }
    // Start currents beyond the limit are bad input.
    o.max_current = 0.5 * c.u0.cwiseAbs().maxCoeff();
    EXPECT_EQ(Stabilize(c.model, c.u0, &made, o).status, Status::kInvalidRequest);
  }
}

// The survivable flow at the start and the stabilized currents: just below it a re-solved
// step from the hold state sticks, just above it slips or lifts off; where it slips the
// held ratio crosses mu_s there.
TEST(Stabilize, SurvivableFlowReSolvedBelowAndAbove) {
  for (const StabilizeCase& c : StabilizeCases()) {
    Model model = c.model;
    model.flow.diameter = 0.003;
    const EquilibriumResult made = Made(c);
    ASSERT_TRUE(made.is_success());
    StabilizeOptions o;
    o.flow_direction = c.flow_direction;
    const StabilizeResult r = Stabilize(model, c.u0, &made, o);
    ASSERT_EQ(r.status, Status::kOk) << r.message;
    SequenceSolver seq(model);
    seq.set_state(SequenceSolver::StateFromResult(made));
    ASSERT_TRUE(seq.Step(c.u0).is_success());
    const SequenceState hold = seq.state();
    const Vec3 d = c.flow_direction.normalized();
    std::printf("[flow %s] survives %.4f m/s (%s) at the start currents, %.4f m/s (%s) stabilized\n", c.name.c_str(),
                r.start_flow.speed, r.start_flow.limit.c_str(), r.stabilized_flow.speed, r.stabilized_flow.limit.c_str());
    for (const auto& [u, f] : {std::pair{c.u0, r.start_flow}, std::pair{r.currents, r.stabilized_flow}}) {
      ASSERT_GT(f.speed, 0.0) << c.name;
      ASSERT_LT(f.speed, o.max_flow_speed) << c.name;
      for (double side : {-1.0, 1.0}) {
        const double s = f.speed * (1.0 + side * 1e-3);
        const Model flowing = WithFlow(model, d, s, 0.0);
        SequenceSolver probe(flowing);
        probe.set_state(hold);
        const EquilibriumResult e = probe.Step(u);
        const bool holds = e.is_success() && e.contacts[0].in_contact && e.contacts[0].sticking;
        EXPECT_EQ(holds, side < 0) << c.name << " at " << s << " m/s";
        if (f.limit == "slip") {
          const HeldTip held = HoldTip(flowing, hold, u, {});
          ASSERT_TRUE(held.ok) << held.why;
          if (side < 0) { EXPECT_LE(held.ratio(), model.friction.mu_s) << c.name; }
          if (side > 0) { EXPECT_GT(held.ratio(), model.friction.mu_s) << c.name; }
        }
      }
    }
  }
}

TEST(Stabilize, BadInputIsNamed) {
  const StabilizeCase c = StabilizeCases()[1];
  const EquilibriumResult made = Made(c);
  StabilizeOptions o;
  o.flow_direction = Vec3(1, 0, 0);  // the model has no flow diameter
  StabilizeResult r = Stabilize(c.model, c.u0, &made, o);
  EXPECT_EQ(r.status, Status::kInvalidRequest);
  EXPECT_NE(r.message.find("flow_diameter"), std::string::npos) << r.message;
  r = Stabilize(c.model, VectorXd::Zero(2), &made, {});
  EXPECT_EQ(r.status, Status::kInvalidRequest);
  EXPECT_NE(r.message.find("currents"), std::string::npos) << r.message;
  // Not in contact: nothing to hold.
  r = Stabilize(c.model, VectorXd::Zero(c.model.num_currents()), nullptr, {});
  EXPECT_EQ(r.status, Status::kUnreachable) << r.message;
}

}  // namespace
}  // namespace cathplan::testing
