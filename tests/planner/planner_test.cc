// The actuation update of eq. (12) and Algorithm 1's guarantees: bounded, limited, named.
#include "kkt/solve.h"
#include "planner/planner.h"
#include "tests/fixtures.h"

namespace cathplan {
namespace {

struct ContactPoint {
  Model model = testing::PaperCatheter();
  VectorXd u = (VectorXd(6) << 0.05, -0.05, 0, 0.05, -0.05, 0.02).finished();
  EquilibriumResult eq;
  Jacobians J;
  ContactPoint() {
    eq = SolveEquilibrium(model, u, VectorXd::Zero(27), {});
    Data data(model);
    KktSystem kkt(model);
    std::string why;
    EXPECT_TRUE(eq.in_contact);
    EXPECT_TRUE(ComputeJacobians(model, u, eq, data, kkt, &J, &why)) << why;
  }
};

TEST(ActuationUpdateTest, MeetsTheSurfaceMotionAndIsTheMinimiser) {
  ContactPoint c;
  PlanOptions options;
  options.gamma = 0.5;
  const Eigen::Vector2d dy(0.001, -0.0005);
  VectorXd du;
  double dv = 0.0;
  std::string why;
  ASSERT_TRUE(ActuationUpdate(c.J.J_surface_u, c.J, dy, c.u, options, &du, &dv, &why)) << why;
  EXPECT_LT((c.J.J_surface_u * du - dy).norm(), 1e-12 * dy.norm());
  // Optimality: any feasible perturbation (in the null space of A) raises the objective.
  const MatrixXd& Jq = c.J.dtheta_du;
  const MatrixXd Jk = c.J.J_tip_theta;
  const MatrixXd P = MatrixXd::Identity(27, 27) - Jk.transpose() * (Jk * Jk.transpose()).inverse() * Jk;
  auto objective = [&](const VectorXd& x) {
    return 0.5 * (x.squaredNorm() + options.gamma * (P * Jq * x).squaredNorm());
  };
  Eigen::FullPivLU<MatrixXd> lu(c.J.J_surface_u);
  const MatrixXd null = lu.kernel();
  ASSERT_EQ(null.cols(), 4);
  for (int k = 0; k < null.cols(); ++k) {
    for (double eps : {1e-4, -1e-4}) {
      EXPECT_GT(objective(du + eps * null.col(k)), objective(du));
    }
  }
  EXPECT_NEAR(dv, (P * Jq * du).norm(), 1e-12 + 1e-9 * dv);
}

TEST(ActuationUpdateTest, GammaDampsInternalMotion) {
  ContactPoint c;
  const Eigen::Vector2d dy(0.001, 0.001);
  double previous = std::numeric_limits<double>::infinity();
  for (double gamma : {0.0, 0.1, 1.0, 10.0, 100.0}) {
    PlanOptions options;
    options.gamma = gamma;
    VectorXd du;
    double dv = 0.0;
    std::string why;
    ASSERT_TRUE(ActuationUpdate(c.J.J_surface_u, c.J, dy, c.u, options, &du, &dv, &why)) << why;
    std::printf("  gamma %6.1f  |dv| = %.4e rad  |du| = %.4e A\n", gamma, dv, du.norm());
    EXPECT_LT(dv, previous);
    previous = dv;
  }
}

TEST(ActuationUpdateTest, CurrentLimitIsNeverExceeded) {
  ContactPoint c;
  PlanOptions options;
  options.max_current = 0.055;
  const Eigen::Vector2d dy(0.0005, 0.0002);
  VectorXd du;
  double dv = 0.0;
  std::string why;
  if (ActuationUpdate(c.J.J_surface_u, c.J, dy, c.u, options, &du, &dv, &why)) {
    EXPECT_LE((c.u + du).cwiseAbs().maxCoeff(), options.max_current * (1 + 1e-12));
    EXPECT_LT((c.J.J_surface_u * du - dy).norm(), 1e-10);
  } else {
    EXPECT_NE(why.find("current limit"), std::string::npos) << why;
  }
}

TEST(PlannerTest, ViaPointOffTheWorkspaceEndsUnreachableInBoundedTimeNamingIt) {
  const Model model = testing::PaperCatheter();
  PlanOptions options;
  options.max_steps = 400;
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), {Eigen::Vector2d(0.5, 0.5)}, options);
  EXPECT_EQ(plan.status, Status::kUnreachable) << plan.message;
  EXPECT_NE(plan.message.find("via point 0"), std::string::npos) << plan.message;
  EXPECT_LE(static_cast<int>(plan.steps.size()), options.max_steps + 1);
}

TEST(PlannerTest, EveryStepStaysWithinTheCurrentLimit) {
  const Model model = testing::PaperCatheter();
  PlanOptions options;
  options.max_current = 0.08;
  const auto via = Trajectory("circle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, options);
  ASSERT_GT(plan.steps.size(), 3u) << plan.message;
  for (const PlanStep& s : plan.steps) {
    EXPECT_LE(s.currents.cwiseAbs().maxCoeff(), options.max_current * (1 + 1e-12));
  }
  if (!plan.is_success()) {
    EXPECT_FALSE(plan.message.empty());
  }
}

TEST(PlannerTest, ReplayedStepsReproduceThePlannedTip) {
  // Every step's currents, re-solved with Ipopt from the previous step's equilibrium,
  // give the step's tip: the plan is a sequence of true equilibria on one branch.
  const Model model = testing::PaperCatheter();
  const auto via = Trajectory("circle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, {});
  ASSERT_GT(plan.steps.size(), 5u) << plan.message;
  EquilibriumOptions options;
  options.solver = SolverKind::kIpopt;
  for (size_t s = 1; s < plan.steps.size(); ++s) {
    const PlanStep& prev = plan.steps[s - 1];
    const EquilibriumResult r =
        SolveEquilibrium(model, plan.steps[s].currents, prev.theta, options, prev.contact_force);
    ASSERT_TRUE(r.is_success()) << "step " << s << ": " << r.message;
    EXPECT_LT((r.tip - plan.steps[s].tip).norm(), 1e-6) << "step " << s;
  }
}

TEST(PlannerTest, BadRequestsNameTheField) {
  const Model model = testing::PaperCatheter();
  PlanOptions options;
  EXPECT_EQ(PlanPath(model, VectorXd::Zero(6), {}, options).status, Status::kInvalidRequest);
  options.alpha = 1.5;
  const PlanResult r = PlanPath(model, VectorXd::Zero(6), {Eigen::Vector2d(0, 0)}, options);
  EXPECT_EQ(r.status, Status::kInvalidRequest);
  EXPECT_NE(r.message.find("alpha"), std::string::npos);
  EXPECT_EQ(PlanPath(model, VectorXd::Zero(5), {Eigen::Vector2d(0, 0)}, {}).status,
            Status::kInvalidRequest);
}

}  // namespace
}  // namespace cathplan

namespace cathplan {
namespace {

class PaperTrajectoryTest : public ::testing::TestWithParam<const char*> {};

TEST_P(PaperTrajectoryTest, CompletesWithinThePathErrorBounds) {
  // sigma = 2 mm, alpha = 0.5 (the paper's), the default trajectory of the bundled catheter.
  const Model model = testing::PaperCatheter();
  const auto via = Trajectory(GetParam(), DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  PlanOptions options;
  options.step = 0.002;
  options.alpha = 0.5;
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, options);
  ASSERT_EQ(plan.status, Status::kOk) << plan.message;
  std::printf("  %s: %zu steps, rms %.3f mm, max %.3f mm\n", GetParam(), plan.steps.size(),
              1e3 * plan.rms_error, 1e3 * plan.max_error);
  EXPECT_LT(plan.rms_error, 0.3e-3);
  EXPECT_LT(plan.max_error, 1e-3);
  // Independent of the plan's own bookkeeping: every path step is in contact, near the
  // polyline, and the closed path ends where it began.
  ASSERT_GE(plan.first_path_step, 0);
  for (size_t s = plan.first_path_step; s < plan.steps.size(); ++s) {
    EXPECT_TRUE(plan.steps[s].in_contact) << "step " << s;
    EXPECT_LT(DistanceToPolyline(via, plan.steps[s].surface), 1e-3) << "step " << s;
  }
  EXPECT_LT((plan.steps.back().surface - via.front()).norm(), options.alpha * options.step + 1e-12);
}

INSTANTIATE_TEST_SUITE_P(Paper, PaperTrajectoryTest,
                         ::testing::Values("circle", "rectangle", "rhomboid"));

}  // namespace
}  // namespace cathplan

namespace cathplan {
namespace {

// The bounded update against an exhaustive search: every subset of the inequalities held
// as equalities, the best feasible one is the QP's minimiser (strictly convex: unique).
TEST(SolveUpdateTest, IsTheBoundedMinimiserOfEq12) {
  ContactPoint c;
  PlanOptions options;
  options.gamma = 0.7;
  options.max_current = 0.058;
  UpdateWorkspace ws;
  PrepareUpdate(c.J, options.gamma, &ws);
  const MatrixXd& A = c.J.J_surface_u;
  const VectorXd& g = c.J.dlambda_du;
  const int M = static_cast<int>(c.u.size());
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> U(-1.0, 1.0);
  int binding = 0;
  for (int trial = 0; trial < 40; ++trial) {
    const Eigen::Vector2d dy = 0.0008 * Eigen::Vector2d(U(rng), U(rng));
    UpdateTerms terms;
    const double scale = 2e-4;
    terms.dlambda_min = scale * (U(rng) - 0.2);
    terms.dlambda_max = terms.dlambda_min + scale * (0.1 + std::abs(U(rng)));
    VectorXd du;
    std::string why;
    const bool ok = SolveUpdate(A, c.J, dy, c.u, options, terms, ws, &du, &why);
    // Exhaustive: rows q du = b of the 2 force and 2M current bounds, at most M - 2 held.
    std::vector<std::pair<VectorXd, double>> rows;
    rows.push_back({g, terms.dlambda_max});
    rows.push_back({-g, -terms.dlambda_min});
    for (int k = 0; k < M; ++k) {
      VectorXd e = VectorXd::Zero(M);
      e[k] = 1.0;
      rows.push_back({e, options.max_current - c.u[k]});
      rows.push_back({-e, options.max_current + c.u[k]});
    }
    const int R = static_cast<int>(rows.size());
    double best = std::numeric_limits<double>::infinity();
    VectorXd best_du;
    for (int mask = 0; mask < (1 << R); ++mask) {
      if (__builtin_popcount(mask) > M - 2) continue;
      std::vector<int> held;
      for (int r = 0; r < R; ++r) if (mask & (1 << r)) held.push_back(r);
      const int n = 2 + static_cast<int>(held.size());
      MatrixXd K = MatrixXd::Zero(M + n, M + n);
      VectorXd rhs = VectorXd::Zero(M + n);
      K.topLeftCorner(M, M) = ws.W;
      MatrixXd C(n, M);
      VectorXd d(n);
      C.topRows(2) = A;
      d.head(2) = dy;
      for (int h = 0; h < n - 2; ++h) {
        C.row(2 + h) = rows[held[h]].first.transpose();
        d[2 + h] = rows[held[h]].second;
      }
      K.topRightCorner(M, n) = C.transpose();
      K.bottomLeftCorner(n, M) = C;
      rhs.tail(n) = d;
      Eigen::FullPivLU<MatrixXd> lu(K);
      if (!lu.isInvertible()) continue;
      const VectorXd x = lu.solve(rhs).head(M);
      bool feasible = true;
      for (const auto& [q, b] : rows) feasible = feasible && q.dot(x) <= b + 1e-12;
      const double f = 0.5 * x.dot(ws.W * x);
      if (feasible && f < best) {
        best = f;
        best_du = x;
      }
    }
    ASSERT_EQ(ok, std::isfinite(best)) << "trial " << trial << ": " << why;
    if (!ok) continue;
    EXPECT_LT((du - best_du).norm(), 1e-9 * (1.0 + best_du.norm())) << "trial " << trial;
    EXPECT_LT((A * du - dy).norm(), 1e-12 + 1e-10 * dy.norm());
    const double dl = g.dot(du);
    EXPECT_GE(dl, terms.dlambda_min - 1e-12);
    EXPECT_LE(dl, terms.dlambda_max + 1e-12);
    EXPECT_LE((c.u + du).cwiseAbs().maxCoeff(), options.max_current * (1 + 1e-12));
    if (!ws.working.empty()) ++binding;
  }
  EXPECT_GT(binding, 5) << "the bounds should bind in some trials";
}

TEST(SolveUpdateTest, AForceEqualityRowIsMetAndDependentRowsAreNamed) {
  ContactPoint c;
  PlanOptions options;
  UpdateWorkspace ws;
  PrepareUpdate(c.J, options.gamma, &ws);
  const Eigen::Vector2d dy(0.0005, 0.0003);
  UpdateTerms terms;
  terms.dlambda_min = terms.dlambda_max = 1e-4;
  VectorXd du;
  std::string why;
  ASSERT_TRUE(SolveUpdate(c.J.J_surface_u, c.J, dy, c.u, options, terms, ws, &du, &why)) << why;
  EXPECT_NEAR(c.J.dlambda_du.dot(du), 1e-4, 1e-15);
  EXPECT_LT((c.J.J_surface_u * du - dy).norm(), 1e-12);
  // A task with a row twice over is rank-deficient.
  MatrixXd twice(2, c.J.J_surface_u.cols());
  twice.row(0) = c.J.J_surface_u.row(0);
  twice.row(1) = 2.0 * c.J.J_surface_u.row(0);
  EXPECT_FALSE(SolveUpdate(twice, c.J, dy, c.u, options, UpdateTerms{}, ws, &du, &why));
  EXPECT_NE(why.find("rank-deficient"), std::string::npos) << why;
}

TEST(PlannerTest, Eq12AsPrintedLosesTheBundledCircleTheDefaultDoesNot) {
  // Eq. (12) lets the force climb from the landing as the tip slides towards the circle,
  // until the catheter snaps; the default bounds it and completes.
  const Model model = testing::PaperCatheter();
  const auto via = Trajectory("circle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  PlanOptions printed;
  printed.force_policy = ForcePolicy::kNone;
  printed.relaxation = 0.0;
  const PlanResult eq12 = PlanPath(model, VectorXd::Zero(6), via, printed);
  EXPECT_NE(eq12.status, Status::kOk);
  double climbed = 0.0;
  for (const PlanStep& s : eq12.steps) climbed = std::max(climbed, s.contact_force);
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, PlanOptions{});
  ASSERT_EQ(plan.status, Status::kOk) << plan.message;
  double most = 0.0;
  for (const PlanStep& s : plan.steps) most = std::max(most, s.contact_force);
  std::printf("  eq. (12) as printed: %s, force up to %.2f mN; default: force up to %.2f mN\n",
              StatusName(eq12.status), 1e3 * climbed, 1e3 * most);
  EXPECT_GT(climbed, 2.0 * most);
}

TEST(PlannerTest, EveryStepSaysWhatHappened) {
  // in_contact and contact_force are the step's equilibrium; desired is where the step
  // aimed (within sigma of the step before, the tip landing near it); internal_motion is
  // |P J_q du| with the Jacobians at the step before, recomputed here with the explicit
  // projector P = I - J_k^T (J_k J_k^T)^-1 J_k.
  const Model model = testing::PaperCatheter();
  const auto via = Trajectory("rhomboid", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  PlanOptions options;
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, options);
  ASSERT_EQ(plan.status, Status::kOk) << plan.message;
  EXPECT_EQ(plan.steps[0].desired, plan.steps[0].surface);
  EXPECT_EQ(plan.steps[0].internal_motion, 0.0);
  Data data(model);
  KktSystem kkt(model);
  int checked = 0;
  for (size_t s = plan.first_path_step + 1; s < plan.steps.size(); s += 3) {
    const PlanStep& prev = plan.steps[s - 1];
    const PlanStep& step = plan.steps[s];
    EquilibriumResult eq;
    eq.theta = prev.theta;
    eq.in_contact = prev.in_contact;
    eq.contact_force = prev.contact_force;
    Jacobians J;
    std::string why;
    ASSERT_TRUE(ComputeJacobians(model, prev.currents, eq, data, kkt, &J, &why)) << why;
    const MatrixXd& Jk = J.J_tip_theta;
    const MatrixXd P = MatrixXd::Identity(27, 27) - Jk.transpose() * (Jk * Jk.transpose()).inverse() * Jk;
    const VectorXd du = step.currents - prev.currents;
    EXPECT_NEAR(step.internal_motion, (P * J.dtheta_du * du).norm(), 1e-9 + 1e-6 * step.internal_motion)
        << "step " << s;
    EXPECT_LE((step.desired - prev.surface).norm(), options.step * (1 + 1e-9)) << "step " << s;
    EXPECT_LT((step.desired - (prev.surface + J.J_surface_u * du)).norm(), 1e-9) << "step " << s;
    EXPECT_LE((step.surface - step.desired).norm(), 0.5 * (step.desired - prev.surface).norm() + 1e-6);
    EXPECT_TRUE(step.in_contact);
    EXPECT_GT(step.contact_force, 0.0);
    ++checked;
  }
  EXPECT_GT(checked, 5);
}

TEST(PlannerTest, GammaZeroPlans) {
  const Model model = testing::PaperCatheter();
  PlanOptions options;
  options.gamma = 0.0;
  const auto via = Trajectory("circle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, options);
  ASSERT_EQ(plan.status, Status::kOk) << plan.message;
  EXPECT_LT(plan.rms_error, 0.3e-3);
}

// Laps of the paper's circle at a small step: eq. (12)'s minimum-norm update does not
// return the currents to where they were when the tip comes back, so they drift lap by lap
// until the catheter folds. The revisit relaxation pulls them back to the first lap's.
std::vector<Eigen::Vector2d> Laps(int laps, double step, std::vector<int>* lap_start) {
  const auto lap = Trajectory("circle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 2.0 * step);
  std::vector<Eigen::Vector2d> via;
  for (int k = 0; k < laps; ++k) {
    lap_start->push_back(static_cast<int>(via.size()));
    via.insert(via.end(), lap.begin(), lap.end() - 1);
  }
  via.push_back(lap.front());
  return via;
}

VectorXd CurrentsAtVia(const PlanResult& plan, int via_index) {
  for (const PlanStep& s : plan.steps) {
    if (s.via_index == via_index) return s.currents;
  }
  return VectorXd();
}

TEST(PlannerTest, AThousandViaPointsOfLapsCompleteTheCurrentsComingBack) {
  // Without the relaxation (the cause of the long-path failure) the currents at the same via
  // point grow apart lap after lap and the plan ends at a fold: a true reason, the branch
  // ends, not a singular Jacobian. With it (the default) the 1,000 via points complete and
  // the currents come back: between lap 10 and the last lap they move less than one lap
  // drifts them without it.
  const Model model = testing::PaperCatheter();
  std::vector<int> lap_start;
  PlanOptions options;
  options.step = 0.0005;
  options.max_steps = 20000;
  const auto via = Laps(20, options.step, &lap_start);
  ASSERT_GE(via.size(), 1000u);
  PlanOptions unrelaxed = options;
  unrelaxed.relaxation = 0.0;
  const PlanResult drift = PlanPath(model, VectorXd::Zero(6), via, unrelaxed);
  EXPECT_EQ(drift.status, Status::kUnreachable);
  EXPECT_NE(drift.message.find("branch ends"), std::string::npos) << drift.message;
  const VectorXd d2 = CurrentsAtVia(drift, lap_start[1]), d3 = CurrentsAtVia(drift, lap_start[2]),
                 d6 = CurrentsAtVia(drift, lap_start[5]);
  ASSERT_GT(d6.size(), 0);
  const double one_lap = (d3 - d2).norm(), four_laps = (d6 - d2).norm();
  EXPECT_GT(four_laps, 3.0 * one_lap);  // it accumulates

  const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, options);
  ASSERT_EQ(plan.status, Status::kOk) << plan.message;
  EXPECT_LT(plan.rms_error, 0.3e-3);
  EXPECT_LT(plan.max_error, 1e-3);
  const VectorXd lap10 = CurrentsAtVia(plan, lap_start[9]), last = CurrentsAtVia(plan, lap_start.back());
  std::printf("  relaxation 0: drift %.4f A a lap, %.4f A after four, ended at step %zu (%s)\n"
              "  relaxation %.1f: %zu via points, %zu steps, OK; lap 10 to lap %zu: %.4f A\n",
              one_lap, four_laps, drift.steps.size(), drift.message.c_str(), options.relaxation, via.size(),
              plan.steps.size(), lap_start.size(), (last - lap10).norm());
  EXPECT_LT((last - lap10).norm(), one_lap);
}

}  // namespace
}  // namespace cathplan
