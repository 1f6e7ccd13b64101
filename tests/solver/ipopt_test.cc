// Ipopt's two formulations, lifted ("ipopt", solver/lifted_nlp.h) and reduced
// ("ipopt-reduced"), against Newton on the KKT conditions (kkt/newton.h): the same
// equilibria, multipliers and active contacts on catheters of every kind; warm starts;
// concurrent solves under Ipopt's mutex; cancellation.
#include <atomic>
#include <thread>

#include "kkt/newton.h"
#include "kkt/solve.h"
#include "solver/backends.h"
#include "tests/fixtures.h"
#include "tests/contact_fixtures.h"
#include "tests/solver/agreement.h"

namespace cathplan {
namespace {

using testing::ExpectSameEquilibrium;
using testing::Load;
using testing::Loaded;

EquilibriumResult Solve(const Loaded& l, SolverKind solver, const VectorXd& start,
                        const VectorXd& lambda_start = VectorXd()) {
  EquilibriumOptions options;
  options.solver = solver;
  return SolveEquilibrium(l.model, l.u, start, options,
                          lambda_start.size() ? lambda_start : VectorXd::Zero(l.model.num_contacts()));
}

class IpoptAgreementTest : public ::testing::TestWithParam<int> {};

TEST_P(IpoptAgreementTest, LiftedReducedAndNewtonReachTheSameEquilibrium) {
  const Loaded l = Load(GetParam());
  const VectorXd straight = VectorXd::Zero(l.model.num_dofs());
  const EquilibriumResult newton = Solve(l, SolverKind::kNewton, straight);
  const EquilibriumResult lifted = Solve(l, SolverKind::kIpopt, straight);
  ASSERT_EQ(newton.status, Status::kOk) << newton.message;
  EXPECT_GE(static_cast<int>(newton.active_contacts().size()), l.c.min_active);
  EXPECT_EQ(lifted.solver, SolverKind::kIpopt);
  ExpectSameEquilibrium(l, lifted, newton);
  EXPECT_LT(lifted.kkt_residual, 1e-12);
  if (l.c.reduced_converges) {
    const EquilibriumResult reduced = Solve(l, SolverKind::kIpoptReduced, straight);
    EXPECT_EQ(reduced.solver, SolverKind::kIpoptReduced);
    ExpectSameEquilibrium(l, reduced, newton);
    ExpectSameEquilibrium(l, lifted, reduced);
  }
}

TEST_P(IpoptAgreementTest, WarmStartFromANearbyEquilibriumConvergesToTheSameOne) {
  const Loaded l = Load(GetParam());
  const VectorXd straight = VectorXd::Zero(l.model.num_dofs());
  // The nearby problem: currents 2% lower.
  Loaded nearby = l;
  nearby.u *= 0.98;
  const EquilibriumResult from = Solve(nearby, SolverKind::kNewton, straight);
  ASSERT_EQ(from.status, Status::kOk) << from.message;
  const EquilibriumResult newton = Solve(l, SolverKind::kNewton, straight);
  const EquilibriumResult cold = Solve(l, SolverKind::kIpopt, straight);
  const EquilibriumResult warm = Solve(l, SolverKind::kIpopt, from.theta, from.lambda());
  ExpectSameEquilibrium(l, warm, newton);
  // The start is close and every multiplier consistent: fewer iterations than from straight.
  EXPECT_LT(warm.iterations, cold.iterations);
}

INSTANTIATE_TEST_SUITE_P(Catheters, IpoptAgreementTest,
                         ::testing::Range(0, static_cast<int>(testing::CatheterCases().size())),
                         [](const ::testing::TestParamInfo<int>& param) {
                           return testing::CatheterCases()[param.param].name;
                         });

TEST(IpoptTest, LiftedSolvesRunConcurrentlyUnderTheMutex) {
  // Every case on four threads at once, each solve against its serial result.
  const int cases = static_cast<int>(testing::CatheterCases().size());
  std::vector<Loaded> loaded;
  std::vector<EquilibriumResult> serial;
  for (int i = 0; i < cases; ++i) {
    loaded.push_back(Load(i));
    serial.push_back(Solve(loaded.back(), SolverKind::kIpopt, VectorXd::Zero(loaded.back().model.num_dofs())));
  }
  std::atomic<int> mismatches{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t) {
    threads.emplace_back([&, t] {
      for (int round = 0; round < 3; ++round) {
        const int i = (t + round) % cases;
        const EquilibriumResult r =
            Solve(loaded[i], SolverKind::kIpopt, VectorXd::Zero(loaded[i].model.num_dofs()));
        if (r.status != serial[i].status || r.theta != serial[i].theta) ++mismatches;
      }
    });
  }
  for (std::thread& th : threads) th.join();
  EXPECT_EQ(mismatches.load(), 0);
}

TEST(IpoptTest, CancelledSolvesStopWithAStatusAndMessage) {
  const Loaded l = Load(1);  // a tip contact
  const std::atomic<bool> cancel{true};
  for (SolverKind kind : {SolverKind::kIpopt, SolverKind::kIpoptReduced}) {
    EquilibriumOptions options;
    options.solver = kind;
    const EquilibriumResult r =
        SolveWithIpopt(l.model, l.u, VectorXd::Zero(l.model.num_dofs()), options, {}, &cancel);
    EXPECT_EQ(r.status, Status::kNotConverged) << SolverName(kind);
    EXPECT_NE(r.message.find("cancelled"), std::string::npos) << r.message;
    EXPECT_LE(r.iterations, 1);
    EXPECT_TRUE(r.theta.allFinite());
  }
}

TEST(IpoptTest, CancellingFromAnotherThreadStopsALongSolve) {
  // The reduced formulation at n = 300 runs for seconds; a flag raised after its first
  // iterations stops it at the next one.
  EquilibriumOptions options;
  options.solver = SolverKind::kIpoptReduced;
  options.check_stability = false;
  // A tip force that needs several iterations.
  v1::Model proto = testing::UniformRodProto(300);
  auto* f = proto.add_forces();
  f->set_link(300);
  f->set_distance(proto.links(300).length());
  testing::SetVec(f->mutable_force(), {0.01, 0, 0});
  const Model loaded = testing::Validated(proto);
  std::atomic<bool> cancel{false};
  std::thread canceller([&] {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    cancel = true;
  });
  const VectorXd u(0);
  const EquilibriumResult r = SolveWithIpopt(loaded, u, VectorXd::Zero(loaded.num_dofs()), options, {}, &cancel);
  canceller.join();
  EXPECT_EQ(r.status, Status::kNotConverged);
  EXPECT_NE(r.message.find("cancelled"), std::string::npos) << r.message;
}

TEST(IpoptTest, SolverNamesRoundTrip) {
  for (SolverKind kind : {SolverKind::kIpopt, SolverKind::kIpoptReduced, SolverKind::kIpoptLbfgs}) {
    SolverKind parsed;
    ASSERT_TRUE(ParseSolverName(SolverName(kind), &parsed));
    EXPECT_EQ(parsed, kind);
  }
  EXPECT_STREQ(SolverName(SolverKind::kIpoptReduced), "ipopt-reduced");
}

}  // namespace
}  // namespace cathplan
