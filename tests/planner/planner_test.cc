// The actuation update of eq. (12) and Algorithm 1's guarantees: bounded, limited, named.
#include <limits>

#include <Eigen/SVD>

#include "kkt/solve.h"
#include "planner/planner.h"
#include "tests/fixtures.h"

namespace cathplan {
namespace {

// W = I + gamma (H_e J_q)^T (H_e J_q), with H_e's rows an orthonormal basis of the internal
// motions (the null space of J_k, from an SVD), as eq. (12) writes it: not the planner's
// projector formula.
MatrixXd PaperMetric(const Jacobians& J, double gamma) {
  const Eigen::JacobiSVD<MatrixXd> svd(J.J_tip_theta, Eigen::ComputeFullV);
  const int N = static_cast<int>(J.J_tip_theta.cols());
  const MatrixXd He = svd.matrixV().rightCols(N - 3).transpose();
  const MatrixXd HeJq = He * J.dtheta_du;
  return MatrixXd::Identity(J.dtheta_du.cols(), J.dtheta_du.cols()) + gamma * HeJq.transpose() * HeJq;
}

// |dv| = |H_e J_q du| (rad), from the same SVD.
double InternalMotion(const Jacobians& J, const VectorXd& du) {
  const Eigen::JacobiSVD<MatrixXd> svd(J.J_tip_theta, Eigen::ComputeFullV);
  const int N = static_cast<int>(J.J_tip_theta.cols());
  return (svd.matrixV().rightCols(N - 3).transpose() * (J.dtheta_du * du)).norm();
}

struct QpSolution {
  bool feasible = false;
  VectorXd du;
  double objective = std::numeric_limits<double>::infinity();
  int bounds_active = 0;
};

// min 1/2 du^T W du  s.t.  A du = b,  |u_k + du_k| <= u_max (u_max = 0: unbounded), by
// enumerating the active sets: every current free, at +u_max or at -u_max (3^m sets). Each
// equality-constrained QP is solved by the null-space method (an SVD of A's free columns);
// a set whose point breaks a bound or the constraint is dropped. W is positive definite,
// so the QP is strictly convex and the feasible point of least objective is its unique
// minimiser. Nothing here is shared with ActuationUpdate's active set.
QpSolution SolveBoundedQpByEnumeration(const MatrixXd& W, const MatrixXd& A, const VectorXd& b,
                                       const VectorXd& u, double u_max) {
  const int M = static_cast<int>(W.rows());
  const double kFeasible = 1e-10;  // relative: the constraint and the bounds
  int sets = 1;
  if (u_max > 0.0) {
    for (int k = 0; k < M; ++k) sets *= 3;
  }
  QpSolution best;
  std::vector<int> state(M, 0);  // 0 free, 1 at +u_max, 2 at -u_max
  for (int code = 0; code < sets; ++code) {
    std::vector<int> free_idx;
    VectorXd x = VectorXd::Zero(M);
    int c = code, active = 0;
    for (int k = 0; k < M; ++k) {
      state[k] = u_max > 0.0 ? c % 3 : 0;
      c /= 3;
      if (state[k] == 0) {
        free_idx.push_back(k);
      } else {
        x[k] = (state[k] == 1 ? u_max : -u_max) - u[k];
        ++active;
      }
    }
    const int F = static_cast<int>(free_idx.size());
    MatrixXd AF(A.rows(), F), WFF(F, F);
    for (int i = 0; i < F; ++i) {
      AF.col(i) = A.col(free_idx[i]);
      for (int j = 0; j < F; ++j) WFF(i, j) = W(free_idx[i], free_idx[j]);
    }
    const VectorXd r = b - A * x;
    VectorXd z = VectorXd::Zero(F);
    if (F > 0) {
      const Eigen::JacobiSVD<MatrixXd> svd(AF, Eigen::ComputeFullU | Eigen::ComputeFullV);
      const double s_max = svd.singularValues().size() ? svd.singularValues()[0] : 0.0;
      int rank = 0;
      for (int k = 0; k < svd.singularValues().size(); ++k) {
        if (svd.singularValues()[k] > 1e-12 * s_max) ++rank;
      }
      // The least-norm solution of A_F z = r, then the null-space correction.
      const MatrixXd& V = svd.matrixV();
      const MatrixXd& U = svd.matrixU();
      for (int k = 0; k < rank; ++k) {
        z += V.col(k) * (U.col(k).dot(r) / svd.singularValues()[k]);
      }
      if (rank < F) {
        const MatrixXd Z = V.rightCols(F - rank);
        VectorXd x0 = x;
        for (int i = 0; i < F; ++i) x0[free_idx[i]] = z[i];
        VectorXd g(F);
        const VectorXd Wx0 = W * x0;
        for (int i = 0; i < F; ++i) g[i] = Wx0[free_idx[i]];
        z += Z * (Z.transpose() * WFF * Z).llt().solve(-Z.transpose() * g);
      }
    }
    for (int i = 0; i < F; ++i) x[free_idx[i]] = z[i];
    if ((A * x - b).norm() > kFeasible * (b.norm() + A.norm() * x.norm())) continue;
    bool within = true;
    if (u_max > 0.0) {
      for (int k = 0; k < M; ++k) within = within && std::abs(u[k] + x[k]) <= u_max * (1 + kFeasible);
    }
    if (!within) continue;
    const double objective = 0.5 * x.dot(W * x);
    if (objective < best.objective) {
      best.feasible = true;
      best.du = x;
      best.objective = objective;
      best.bounds_active = active;
    }
  }
  return best;
}

struct QpSetUp {
  std::string name;
  Model model;
  VectorXd u;
  bool force_row = false;  // the planner's third row: dlambda/du du = target - lambda
  Eigen::Vector2d dy;
  Jacobians J;
  MatrixXd A;
  VectorXd b;
};

// A uniform rod with three actuators (9 currents) above a tilted plane: a catheter of our
// own making, not the bundled one.
Model ThreeActuatorRod() {
  v1::Model proto = testing::UniformRodProto(10, 0.08, 3e-5, 2e-5);
  const int links[3] = {4, 7, 10};
  for (int k = 0; k < 3; ++k) {
    auto* a = proto.add_actuators();
    a->set_link(links[k]);
    const double c = std::cos(0.5 * k), s = std::sin(0.5 * k);
    testing::SetVec(a->mutable_coil_axes(), {c, -s, 0, s, c, 0, 0, 0, 1});
    testing::SetVec(a->mutable_turns_area(), {1.2e-3, 1.0e-3, 0.8e-3});
  }
  testing::SetVec(proto.mutable_field(), {0.0, 0.3, 3.0});
  auto* pl = proto.mutable_surface()->mutable_plane();
  testing::SetVec(pl->mutable_point(), {0, 0, 0.07});
  const double cn = std::cos(0.3), sn = std::sin(0.3);
  testing::SetVec(pl->mutable_normal(), {sn, 0, -cn});
  testing::SetVec(pl->mutable_axis(), {cn, 0, sn});
  return testing::Validated(proto);
}

std::vector<QpSetUp> QpSetUps() {
  std::vector<QpSetUp> out;
  auto add = [&](const std::string& name, const Model& model, std::vector<double> u, bool force_row,
                 Eigen::Vector2d dy) {
    QpSetUp s{name, model, Eigen::Map<VectorXd>(u.data(), u.size()), force_row, dy, {}, {}, {}};
    const EquilibriumResult eq = SolveEquilibrium(s.model, s.u, VectorXd::Zero(s.model.num_dofs()), {});
    EXPECT_TRUE(eq.is_success()) << name << ": " << eq.message;
    Data data(s.model);
    KktSystem kkt(s.model);
    std::string why;
    EXPECT_TRUE(ComputeJacobians(s.model, s.u, eq, data, kkt, &s.J, &why)) << name << ": " << why;
    s.A = s.J.J_surface_u;
    s.b = dy;
    if (force_row) {
      EXPECT_TRUE(eq.in_contact) << name;
      s.A.conservativeResize(3, Eigen::NoChange);
      s.A.row(2) = s.J.dlambda_du.transpose() * (0.002 / 0.002);
      s.b.conservativeResize(3);
      s.b[2] = 0.0003;
    }
    out.push_back(std::move(s));
  };
  const Model paper = testing::PaperCatheter();
  add("paper_contact_mixed", paper, {0.05, -0.05, 0, 0.05, -0.05, 0.02}, false, {0.001, -0.0005});
  add("paper_contact_mixed_force_row", paper, {0.05, -0.05, 0, 0.05, -0.05, 0.02}, true, {-0.0007, 0.0012});
  add("paper_contact_c1_force_row", paper, {-0.036, 0.133, 0.017, 0.036, -0.149, -0.050}, true,
      {0.0015, 0.0004});
  add("paper_free", paper, {0.05, 0.02, 0, 0.05, 0.02, 0}, false, {0.002, 0.001});
  add("three_actuator_rod", ThreeActuatorRod(), {0.05, -0.03, 0.02, 0.04, 0.06, -0.02, -0.03, 0.05, 0.01},
      false, {0.001, 0.0008});
  return out;
}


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
  // Optimality against the closed form of eq. (12), du* = W^-1 A^T (A W^-1 A^T)^-1 dy,
  // with W built from an orthonormal basis of the internal motions (PaperMetric), not from
  // the planner's projector: a 1 % error in gamma moves du by far more than kAgreement.
  constexpr double kAgreement = 1e-9;  // relative: two exact solves of one linear system
  const MatrixXd W = PaperMetric(c.J, options.gamma);
  const MatrixXd& A = c.J.J_surface_u;
  const MatrixXd Winv_At = W.ldlt().solve(A.transpose());
  const VectorXd du_closed = Winv_At * (A * Winv_At).ldlt().solve(dy);
  EXPECT_LT((du - du_closed).norm(), kAgreement * du_closed.norm());
  // Any feasible perturbation (in the null space of A) raises the objective.
  auto objective = [&](const VectorXd& x) { return 0.5 * x.dot(W * x); };
  Eigen::FullPivLU<MatrixXd> lu(A);
  const MatrixXd null = lu.kernel();
  ASSERT_EQ(null.cols(), 4);
  for (int k = 0; k < null.cols(); ++k) {
    for (double eps : {1e-4, -1e-4}) {
      EXPECT_GT(objective(du + eps * null.col(k)), objective(du));
    }
  }
  EXPECT_NEAR(dv, InternalMotion(c.J, du), 1e-12 + kAgreement * dv);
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
  // A limit halfway between the largest current now and after the unbounded update: the
  // limit binds, the bounded update exists, meets dy and keeps every current within it.
  ContactPoint c;
  PlanOptions options;
  const Eigen::Vector2d dy(0.0005, 0.0002);
  VectorXd du;
  double dv = 0.0;
  std::string why;
  ASSERT_TRUE(ActuationUpdate(c.J.J_surface_u, c.J, dy, c.u, options, &du, &dv, &why)) << why;
  const double now = c.u.cwiseAbs().maxCoeff(), unbounded = (c.u + du).cwiseAbs().maxCoeff();
  ASSERT_GT(unbounded, now);
  options.max_current = 0.5 * (now + unbounded);
  ASSERT_TRUE(ActuationUpdate(c.J.J_surface_u, c.J, dy, c.u, options, &du, &dv, &why)) << why;
  EXPECT_LE((c.u + du).cwiseAbs().maxCoeff(), options.max_current * (1 + 1e-12));
  EXPECT_GE((c.u + du).cwiseAbs().maxCoeff(), options.max_current * (1 - 1e-12));  // it binds
  EXPECT_LT((c.J.J_surface_u * du - dy).norm(), 1e-12 * dy.norm());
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
  // Limits below the unbounded plans' largest current (0.26 to 0.29 A): every trajectory
  // still completes within its path error bounds, no current of any step exceeds the limit,
  // and the limit binds (some step has a current at it).
  const Model model = testing::PaperCatheter();
  for (const char* kind : {"circle", "rectangle", "rhomboid"}) {
    const auto via = Trajectory(kind, DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
    const PlanResult free = PlanPath(model, VectorXd::Zero(6), via, {});
    ASSERT_EQ(free.status, Status::kOk) << kind << ": " << free.message;
    double largest = 0.0;
    for (const PlanStep& s : free.steps) largest = std::max(largest, s.currents.cwiseAbs().maxCoeff());
    for (double limit : {0.225, 0.25}) {
      SCOPED_TRACE(std::string(kind) + " max_current " + std::to_string(limit));
      ASSERT_LT(limit, largest);
      PlanOptions options;
      options.max_current = limit;
      const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, options);
      ASSERT_EQ(plan.status, Status::kOk) << plan.message;
      EXPECT_LT(plan.rms_error, 0.3e-3);
      EXPECT_LT(plan.max_error, 1e-3);
      int at_limit = 0;
      for (const PlanStep& s : plan.steps) {
        const double peak = s.currents.cwiseAbs().maxCoeff();
        EXPECT_LE(peak, limit * (1 + 1e-12));
        if (peak >= limit * (1 - 1e-12)) ++at_limit;
      }
      std::printf("  %s, max_current %.3f A: %zu steps, %d at the limit, rms %.3f mm, max %.3f mm\n", kind,
                  limit, plan.steps.size(), at_limit, 1e3 * plan.rms_error, 1e3 * plan.max_error);
      EXPECT_GE(at_limit, 1);
    }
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

TEST(PlannerTest, TheApproachReachesTheSurfaceWithoutWandering) {
  // From the straight catheter above the plane the approach heads for the first via point
  // a little past the plane: the tip meets the plane on its way, in no more steps of sigma
  // than the straight line to that point takes (measured: after 6 to 7 of 22 to 29).
  const Model model = testing::PaperCatheter();
  for (const char* kind : {"circle", "rectangle", "rhomboid"}) {
    SCOPED_TRACE(kind);
    const auto via = Trajectory(kind, DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
    PlanOptions options;
    const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, options);
    ASSERT_EQ(plan.status, Status::kOk) << plan.message;
    ASSERT_FALSE(plan.steps[0].in_contact);
    size_t landing = 0;
    while (landing < plan.steps.size() && !plan.steps[landing].in_contact) ++landing;
    ASSERT_LT(landing, plan.steps.size());
    const Vec3 target = model.chart->origin + model.chart->e1 * via[0][0] + model.chart->e2 * via[0][1];
    const double straight = (target - plan.steps[0].tip).norm() / options.step;
    std::printf("  %s: on the surface at step %zu (the straight line: %.1f steps)\n", kind, landing, straight);
    EXPECT_LE(static_cast<double>(landing), std::ceil(straight));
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
  // Independent of the plan's own bookkeeping: every path step is in contact and near the
  // polyline, by the distance to points sampled along it every kSample (not the planner's
  // DistanceToPolyline), which also gives the plan's rms and max error to within kSample;
  // and the closed path ends where it began.
  constexpr double kSample = 1e-6;  // m
  std::vector<Eigen::Vector2d> samples;
  for (size_t i = 0; i + 1 < via.size(); ++i) {
    const int pieces = std::max(1, static_cast<int>(std::ceil((via[i + 1] - via[i]).norm() / kSample)));
    for (int k = 0; k <= pieces; ++k) samples.push_back(via[i] + (via[i + 1] - via[i]) * (double(k) / pieces));
  }
  ASSERT_GE(plan.first_path_step, 0);
  double sum2 = 0.0, worst = 0.0;
  for (size_t s = plan.first_path_step; s < plan.steps.size(); ++s) {
    EXPECT_TRUE(plan.steps[s].in_contact) << "step " << s;
    double d = std::numeric_limits<double>::infinity();
    for (const Eigen::Vector2d& q : samples) d = std::min(d, (plan.steps[s].surface - q).norm());
    EXPECT_LT(d, 1e-3) << "step " << s;
    sum2 += d * d;
    worst = std::max(worst, d);
  }
  EXPECT_NEAR(plan.max_error, worst, kSample);
  EXPECT_NEAR(plan.rms_error, std::sqrt(sum2 / (plan.steps.size() - plan.first_path_step)), kSample);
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
  NewtonWorkspace ws(model);
  int checked = 0;
  for (size_t s = plan.first_path_step + 1; s < plan.steps.size(); s += 3) {
    const PlanStep& prev = plan.steps[s - 1];
    const PlanStep& step = plan.steps[s];
    // The step before's equilibrium whole (its contacts and multipliers), re-solved from it.
    const EquilibriumResult eq =
        SolveWithNewton(model, prev.currents, prev.theta, prev.contact_forces, EquilibriumOptions{}, ws);
    ASSERT_TRUE(eq.is_success()) << eq.message;
    ASSERT_LT((eq.tip - prev.tip).norm(), 1e-9) << "step " << s;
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

TEST(PlannerTest, PredictedStepsAreFirstOrderAccurateOnCurvedPaths) {
  // The planner moves by its Jacobian's first-order prediction y + (dy/du) du and then
  // re-solves. Along the paper's three paths (curved, and with corners), at every path
  // step: the error of that prediction against the planner's own re-solved step must be of
  // second order in du, i.e. halving du (a re-solve at u + du/2) divides it by about 4. A
  // Jacobian that is wrong to first order (the Hessian without the contact term, a wrong
  // dlambda/du) gives a ratio near 2, and the plan still completes.
  constexpr double kMedianLow = 3.5, kMedianHigh = 4.5;  // 2^p for p within 1.8 .. 2.2
  constexpr double kEveryStep = 3.0;
  const Model model = testing::PaperCatheter();
  Data data(model);
  KktSystem kkt(model);
  NewtonWorkspace ws(model);
  EquilibriumOptions tight;
  tight.tolerance = 1e-14;
  for (const char* kind : {"circle", "rectangle", "rhomboid"}) {
    SCOPED_TRACE(kind);
    const auto via = Trajectory(kind, DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
    PlanOptions options;
    const PlanResult plan = PlanPath(model, VectorXd::Zero(6), via, options);
    ASSERT_EQ(plan.status, Status::kOk) << plan.message;
    std::vector<double> ratios;
    double force_low = 1.0, force_high = 0.0;
    for (size_t s = plan.first_path_step; s + 1 < plan.steps.size(); ++s) {
      const PlanStep& from = plan.steps[s];
      const PlanStep& to = plan.steps[s + 1];
      // The step's equilibrium, whole (its contacts and multipliers), by a re-solve from it.
      const EquilibriumResult eq =
          SolveWithNewton(model, from.currents, from.theta, from.contact_force, tight, ws);
      ASSERT_TRUE(eq.is_success() && eq.in_contact) << "step " << s << ": " << eq.message;
      ASSERT_LT((eq.tip - from.tip).norm(), 1e-9) << "step " << s;
      Jacobians J;
      std::string why;
      ASSERT_TRUE(ComputeJacobians(model, from.currents, eq, data, kkt, &J, &why)) << why;
      const VectorXd du = to.currents - from.currents;
      const double e_full = (to.surface - from.surface - J.J_surface_u * du).norm();
      const EquilibriumResult half =
          SolveWithNewton(model, from.currents + 0.5 * du, from.theta, from.contact_force, tight, ws);
      ASSERT_TRUE(half.is_success() && half.in_contact) << "step " << s << ": " << half.message;
      const double e_half = (half.surface_coords - from.surface - J.J_surface_u * (0.5 * du)).norm();
      ratios.push_back(e_full / e_half);
      EXPECT_GT(ratios.back(), kEveryStep) << "step " << s;
      force_low = std::min(force_low, to.contact_force);
      force_high = std::max(force_high, to.contact_force);
    }
    ASSERT_GE(ratios.size(), 20u);
    std::vector<double> sorted = ratios;
    std::sort(sorted.begin(), sorted.end());
    const double median = sorted[sorted.size() / 2];
    std::printf("  %s: %zu steps, error ratio per halving min %.2f, median %.2f, max %.2f; force %.3f .. %.3f mN\n",
                kind, ratios.size(), sorted.front(), median, sorted.back(), 1e3 * force_low, 1e3 * force_high);
    EXPECT_GT(median, kMedianLow);
    EXPECT_LT(median, kMedianHigh);
    // The default policy (floor) keeps the tip pressed on the surface at every path step.
    EXPECT_GT(force_low, 0.0);
  }
}

TEST(ActuationUpdateTest, IsTheMinimiserOfTheBoundedQpOnEverySetUp) {
  // On catheters and tasks of several kinds, for several gamma and limits from unbounded
  // to tight: ActuationUpdate's du equals the enumerated minimiser to 1e-9 relative, or, if
  // it reports that the limits cannot be met, no feasible point exists.
  constexpr double kAgreement = 1e-9;  // relative: two exact solves of the same QP
  int binding = 0, multiple = 0, infeasible = 0;
  for (const QpSetUp& s : QpSetUps()) {
    for (double gamma : {0.0, 1.0, 10.0}) {
      PlanOptions options;
      options.gamma = gamma;
      const MatrixXd W = PaperMetric(s.J, gamma);
      const QpSolution free = SolveBoundedQpByEnumeration(W, s.A, s.b, s.u, 0.0);
      ASSERT_TRUE(free.feasible) << s.name;
      const double reach = (s.u + free.du).cwiseAbs().maxCoeff();
      for (double fraction : {0.0, 0.99, 0.95, 0.9, 0.8, 0.7, 0.5}) {
        SCOPED_TRACE(s.name + " gamma " + std::to_string(gamma) + " limit fraction " +
                     std::to_string(fraction));
        options.max_current = fraction * reach;
        const QpSolution truth = SolveBoundedQpByEnumeration(W, s.A, s.b, s.u, options.max_current);
        VectorXd du;
        double dv = 0.0;
        std::string why;
        const bool ok = ActuationUpdate(s.A, s.J, s.b, s.u, options, &du, &dv, &why);
        if (!ok) {
          EXPECT_FALSE(truth.feasible) << why << "; yet the QP has a minimiser";
          EXPECT_NE(why.find("current limit"), std::string::npos) << why;
          ++infeasible;
          continue;
        }
        ASSERT_TRUE(truth.feasible) << "ActuationUpdate found a point the enumeration did not";
        EXPECT_LT((du - truth.du).norm(), kAgreement * truth.du.norm());
        EXPECT_NEAR(0.5 * du.dot(W * du), truth.objective, kAgreement * truth.objective);
        EXPECT_NEAR(dv, InternalMotion(s.J, du), kAgreement * (dv + du.norm()));
        if (options.max_current > 0.0) {
          EXPECT_LE((s.u + du).cwiseAbs().maxCoeff(), options.max_current * (1 + 1e-12));
        }
        if (truth.bounds_active > 0) ++binding;
        if (truth.bounds_active > 1) ++multiple;
      }
    }
  }
  std::printf("  %d bounded minimisers with a bound active (%d with more than one), %d infeasible\n",
              binding, multiple, infeasible);
  EXPECT_GE(binding, 20);
  EXPECT_GE(multiple, 5);
}

}  // namespace
}  // namespace cathplan

