// Newton's active set with many contacts entering at once (kkt/newton.h): a rod released
// from straight falls onto a wall, its free step pushing most joints through the surface at
// once; the step QP picks the contacts that hold it. Checked against an independent solver
// (Ipopt, lifted and reduced) on several catheters and surfaces of our own: the same active
// contacts, the same angles to 1e-9 rad, the same forces; and every KKT backend gives the
// same equilibrium.
#include <gtest/gtest.h>

#include "kkt/newton.h"
#include "kkt/solve.h"
#include "solver/backends.h"
#include "tests/contact_fixtures.h"

namespace cathplan {
namespace {

struct Fall {
  std::string name;
  int n;
  std::function<void(v1::Model*)> surface;  // given the rod clamped along +z at the origin
  int min_active;
  double mass = 2e-3;  // kg, the rod's
  // Whether the reduced formulation is compared too. Not in the ellipsoid: from the straight
  // rod, ipopt-reduced does not converge there (iteration limit, also at 3000).
  bool reduced = true;
};

// A uniform rod of n links, 0.1 m long along +z, 2 g in all, under gravity -x: free, it
// would sag far past every surface below, on which its distal part comes to lie.
v1::Model FallingRod(const Fall& f) {
  v1::Model m = testing::UniformRodProto(f.n, 0.1, 2e-5, 1.5e-5);
  m.set_name("falling-rod-" + f.name);
  for (int j = 0; j < m.links_size(); ++j) m.mutable_links(j)->set_mass(f.mass / f.n);
  testing::SetVec(m.mutable_gravity(), {-9.81, 0, 0});
  f.surface(&m);
  m.mutable_surface()->set_contacts("body");
  return m;
}

std::vector<Fall> Falls() {
  return {
      // A wall 1.5 mm below the rod: the distal part lies on it.
      {"wall30", 30, [](v1::Model* m) { testing::SetPlane(m, Vec3(-0.0015, 0, 0), Vec3(1, 0, 0), Vec3(0, 0, 1)); }, 4},
      // The same with a tilted wall (normal off x), 60 links.
      {"tilted_wall60", 60,
       [](v1::Model* m) {
         testing::SetPlane(m, Vec3(-0.002, 0, 0), Vec3(1, 0.3, -0.05).normalized(), Vec3(0.05, 0, 1).normalized());
       },
       4},
      // Inside a tube of radius 6 mm whose axis is 4.5 mm off the rod's (curved, inside).
      {"tube40", 40, [](v1::Model* m) { testing::SetCylinder(m, Vec3(0.0045, 0, 0), Vec3(0, 0, 1), 0.006, true); }, 3},
      // Inside a long ellipsoid (5.5 x 20 x 100 mm semi-axes) 4 mm off the rod's axis, its
      // wall 0.8 mm from the base and 1.5 mm from the rod's middle (curved both ways, inside).
      {"ellipsoid25", 25,
       [](v1::Model* m) {
         testing::SetEllipsoid(m, Vec3(0.004, 0, 0.05), Mat3::Identity(), Vec3(0.0055, 0.02, 0.1), true);
       },
       3, 2e-3, false},
      // Draped over a ball of radius 2 cm whose top lies 1.5 mm below the rod at z = 7 cm
      // (curved, outside: a convex obstacle).
      // (0.2 g: it sags ~1 cm free.)
      {"ball50", 50, [](v1::Model* m) { testing::SetSphere(m, Vec3(-0.0215, 0, 0.07), 0.02, false); }, 1, 2e-4},
  };
}

void PrintTo(const Fall& f, std::ostream* os) { *os << f.name; }

class BodyContactFall : public ::testing::TestWithParam<Fall> {};

TEST_P(BodyContactFall, NewtonFromStraightAgreesWithIpoptOnEveryContact) {
  const Model m = testing::Validated(FallingRod(GetParam()));
  const VectorXd u = VectorXd::Zero(m.num_currents()), start = VectorXd::Zero(m.num_dofs());
  // The free step pushes many joints through: the set-up is the case it is meant to be.
  {
    EquilibriumOptions free;
    free.solver = SolverKind::kNewton;
    v1::Model proto = FallingRod(GetParam());
    proto.clear_surface();
    const Model free_model = testing::Validated(proto);
    const EquilibriumResult sag = SolveEquilibrium(free_model, u, start, free);
    ASSERT_TRUE(sag.is_success()) << sag.message;
    Data data(m);
    ForwardKinematics(m, sag.theta, data);
    int through = 0;
    for (int k = 0; k < m.num_contacts(); ++k) through += ContactFunction(m, data, k) > 0.0;
    EXPECT_GE(through, 2 * GetParam().min_active) << "the free rod should cross the surface widely";
  }
  EquilibriumOptions newton_opts;
  newton_opts.solver = SolverKind::kNewton;
  const EquilibriumResult newton = SolveEquilibrium(m, u, start, newton_opts);
  ASSERT_TRUE(newton.is_success()) << newton.message;
  const std::vector<int> active = newton.active_contacts();
  EXPECT_GE(static_cast<int>(active.size()), GetParam().min_active);
  const double largest = newton.lambda().maxCoeff();
  ASSERT_GT(largest, 0.0);
  for (SolverKind solver : {SolverKind::kIpopt, SolverKind::kIpoptReduced}) {
    SCOPED_TRACE(SolverName(solver));
    if (solver == SolverKind::kIpoptReduced && !GetParam().reduced) continue;
    EquilibriumOptions o;
    o.solver = solver;
    o.tolerance = 1e-14;
    const EquilibriumResult ipopt = SolveEquilibrium(m, u, start, o);
    ASSERT_TRUE(ipopt.is_success()) << ipopt.message;
    EXPECT_EQ(active, ipopt.active_contacts());
    EXPECT_LT((newton.theta - ipopt.theta).cwiseAbs().maxCoeff(), 1e-9);
    for (int k : active) {
      EXPECT_NEAR(newton.contacts[k].force, ipopt.contacts[k].force, 1e-7 * largest) << m.contacts[k].name;
    }
  }
  // Every KKT backend's Newton reaches the same point, and a re-solve from it stays there.
  for (KktBackend backend : {KktBackend::kDense, KktBackend::kStructured, KktBackend::kSparse}) {
    SCOPED_TRACE(KktBackendName(backend));
    NewtonWorkspace ws(m, backend);
    NewtonOptions no;
    no.backend = backend;
    const EquilibriumResult r = SolveWithNewton(m, u, start, VectorXd(), newton_opts, ws, no);
    ASSERT_TRUE(r.is_success()) << r.message;
    EXPECT_EQ(r.active_contacts(), active);
    EXPECT_LT((r.theta - newton.theta).cwiseAbs().maxCoeff(), 1e-10);
    const EquilibriumResult again = SolveWithNewton(m, u, r.theta, r.lambda(), newton_opts, ws, no);
    ASSERT_TRUE(again.is_success()) << again.message;
    EXPECT_LE(again.iterations, 1);
    EXPECT_LT((again.theta - r.theta).cwiseAbs().maxCoeff(), 1e-12);
  }
}

INSTANTIATE_TEST_SUITE_P(Surfaces, BodyContactFall, ::testing::ValuesIn(Falls()),
                         [](const ::testing::TestParamInfo<Fall>& p) { return p.param.name; });

}  // namespace
}  // namespace cathplan
