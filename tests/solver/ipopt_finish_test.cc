// Ipopt's Newton finish (solver/backends.h: IpoptFinish::kNewton, PolishInteriorPoint)
// against two answers that do not use it: Newton from the straight catheter, and Ipopt
// finished by its own polish rounds (IpoptFinish::kIpoptPolish, no KKT module); on every
// catheter of tests/contact_fixtures.h and both formulations. And a wrong active set handed
// to the finish, a contact that does not touch at the equilibrium given a force, which its
// step QP must drop.
#include <algorithm>
#include <limits>

#include "kkt/newton.h"
#include "solver/backends.h"
#include "tests/contact_fixtures.h"
#include "tests/solver/agreement.h"

namespace cathplan {
namespace {

using testing::ExpectSameEquilibrium;
using testing::Load;
using testing::Loaded;

// Newton's start takes a contact with a force into its active set when it lies this close
// to the surface (m; kWarmContactGap of kkt/newton.cc).
constexpr double kWarmContactGap = 1e-4;

EquilibriumOptions Options(SolverKind kind) {
  EquilibriumOptions options;
  options.solver = kind;
  return options;
}

EquilibriumResult NewtonFromStraight(const Loaded& l) {
  NewtonWorkspace ws(l.model);
  return SolveWithNewton(l.model, l.u, VectorXd::Zero(l.model.num_dofs()), 0.0,
                         Options(SolverKind::kNewton), ws);
}

class IpoptFinishTest : public ::testing::TestWithParam<int> {};

TEST_P(IpoptFinishTest, NewtonFinishAgreesWithNewtonAndWithIpoptsOwnPolish) {
  const Loaded l = Load(GetParam());
  const VectorXd straight = VectorXd::Zero(l.model.num_dofs());
  const EquilibriumResult newton = NewtonFromStraight(l);
  ASSERT_EQ(newton.status, Status::kOk) << newton.message;
  EXPECT_GE(static_cast<int>(newton.active_contacts().size()), l.c.min_active);
  for (SolverKind kind : {SolverKind::kIpopt, SolverKind::kIpoptReduced}) {
    if (kind == SolverKind::kIpoptReduced && !l.c.reduced_converges) continue;
    SCOPED_TRACE(SolverName(kind));
    const EquilibriumResult finished = SolveWithIpopt(l.model, l.u, straight, Options(kind));
    const EquilibriumResult own = SolveWithIpopt(l.model, l.u, straight, Options(kind), {}, nullptr,
                                                 IpoptFinish::kIpoptPolish);
    EXPECT_EQ(finished.solver, kind);
    EXPECT_EQ(own.solver, kind);
    ExpectSameEquilibrium(l, finished, newton);
    ExpectSameEquilibrium(l, finished, own);
    ExpectSameEquilibrium(l, own, newton);
    EXPECT_LT(finished.kkt_residual, 1e-12);
    // Free space has nothing to finish: the same solve either way.
    if (!l.model.has_surface()) {
      EXPECT_EQ(finished.theta, own.theta);
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Catheters, IpoptFinishTest,
                         ::testing::Range(0, static_cast<int>(testing::CatheterCases().size())),
                         [](const ::testing::TestParamInfo<int>& param) {
                           return testing::CatheterCases()[param.param].name;
                         });

// The equilibrium with a contact that does not touch handed over as active (a force above
// its gap: PolishInteriorPoint's rule): Newton's start projects it onto the surface, where
// the step's multiplier is negative; the finish must drop it and come back to the
// equilibrium. On every body-contact case with a non-touching point within Newton's warm
// gap of the surface.
TEST(IpoptFinishTest, DropsAContactHandedOverWithAForceItDoesNotCarry) {
  int exercised = 0;
  for (int index = 0; index < static_cast<int>(testing::CatheterCases().size()); ++index) {
    const Loaded l = Load(index);
    if (l.model.num_contacts() < 2) continue;
    SCOPED_TRACE(l.c.name);
    const EquilibriumResult newton = NewtonFromStraight(l);
    ASSERT_EQ(newton.status, Status::kOk) << newton.message;
    // The non-touching point nearest the surface.
    int nearest = -1;
    double nearest_gap = std::numeric_limits<double>::infinity();
    for (int k = 0; k < l.model.num_contacts(); ++k) {
      const double gap = -newton.contacts[k].gap;
      if (!newton.contacts[k].in_contact && l.model.contacts[k].link > 0 && gap < nearest_gap) {
        nearest = k;
        nearest_gap = gap;
      }
    }
    if (nearest < 0 || nearest_gap >= kWarmContactGap) continue;
    ++exercised;
    VectorXd lambda = newton.lambda();
    ASSERT_GT(lambda.maxCoeff(), 0.0);
    lambda[nearest] = std::max(lambda.maxCoeff(), 2.0 * nearest_gap);
    const EquilibriumResult polished =
        PolishInteriorPoint(l.model, l.u, newton.theta, lambda, Options(SolverKind::kNewton));
    EXPECT_FALSE(polished.contacts[nearest].in_contact) << "contact " << nearest;
    EXPECT_GE(polished.iterations, 1);  // it started away from the equilibrium
    ExpectSameEquilibrium(l, polished, newton);
  }
  RecordProperty("cases_exercised", exercised);
  EXPECT_GE(exercised, 2);
}

}  // namespace
}  // namespace cathplan
