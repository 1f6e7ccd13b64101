// The PRB model against continuum-rod theory: a uniform cantilever under a dead tip force
// (the elastica) and under a tip dipole in a perpendicular field (a circular arc).
#include <cstdio>

#include "kkt/solve.h"
#include "tests/fixtures.h"

namespace cathplan {
namespace {

constexpr double kL = 0.1, kEI = 2e-5;

// The elastica of a cantilever with a dead tip force F perpendicular to the clamp's axis:
// EI theta'' = -F cos(theta), theta(0) = 0, theta'(L) = 0, theta the tangent's angle from
// the axis. Shooting on theta'(0) with RK4 (error ~ h^4, h = L / 20000). Returns the tip
// (transverse, axial) / L. An independent truth: no PRB, no optimiser.
Eigen::Vector2d Elastica(double load /* F L^2 / EI */) {
  const int steps = 20000;
  const double ds = 1.0 / steps;  // unit length; k = load
  auto shoot = [&](double kappa0, Eigen::Vector2d* tip) {
    double th = 0.0, k = kappa0, x = 0.0, z = 0.0;
    auto f = [&](double t) { return -load * std::cos(t); };
    for (int i = 0; i < steps; ++i) {
      // State (theta, theta', x, z).
      const double k1t = k, k1k = f(th), k1x = std::sin(th), k1z = std::cos(th);
      const double t2 = th + 0.5 * ds * k1t, kk2 = k + 0.5 * ds * k1k;
      const double k2t = kk2, k2k = f(t2), k2x = std::sin(t2), k2z = std::cos(t2);
      const double t3 = th + 0.5 * ds * k2t, kk3 = k + 0.5 * ds * k2k;
      const double k3t = kk3, k3k = f(t3), k3x = std::sin(t3), k3z = std::cos(t3);
      const double t4 = th + ds * k3t, kk4 = k + ds * k3k;
      const double k4t = kk4, k4k = f(t4), k4x = std::sin(t4), k4z = std::cos(t4);
      th += ds / 6 * (k1t + 2 * k2t + 2 * k3t + k4t);
      k += ds / 6 * (k1k + 2 * k2k + 2 * k3k + k4k);
      x += ds / 6 * (k1x + 2 * k2x + 2 * k3x + k4x);
      z += ds / 6 * (k1z + 2 * k2z + 2 * k3z + k4z);
    }
    if (tip) *tip = {x, 1.0 - z};
    return k;  // theta'(L), to be zero
  };
  double lo = 0.0, hi = load;  // theta'(0) = F (L - ...) / EI lies in (0, load]
  for (int it = 0; it < 80; ++it) {
    const double mid = 0.5 * (lo + hi);
    (shoot(mid, nullptr) > 0.0 ? hi : lo) = mid;
  }
  Eigen::Vector2d tip;
  shoot(0.5 * (lo + hi), &tip);
  return tip;
}

Model RodWithTipForce(int n, double load) {
  v1::Model proto = testing::UniformRodProto(n, kL, kEI);
  auto* f = proto.add_forces();
  f->set_link(n);
  f->set_distance(proto.links(n).length());
  testing::SetVec(f->mutable_force(), {load * kEI / (kL * kL), 0, 0});
  return testing::Validated(proto);
}

double TipError(int n, double load, const Eigen::Vector2d& exact) {
  const Model model = RodWithTipForce(n, load);
  EquilibriumOptions options;
  options.check_stability = n <= 100;
  const EquilibriumResult r =
      SolveEquilibrium(model, VectorXd(), VectorXd::Zero(model.num_dofs()), options);
  EXPECT_TRUE(r.is_success()) << r.message;
  const Eigen::Vector2d tip(r.tip.x() / kL, 1.0 - r.tip.z() / kL);
  return (tip - exact).norm();
}

TEST(ElasticaTest, ShootingReproducesThePublishedElastica) {
  const Eigen::Vector2d e = Elastica(2.0);
  EXPECT_NEAR(e[0], 0.49346, 5e-6);
  EXPECT_NEAR(e[1], 0.16064, 5e-6);
}

TEST(ElasticaTest, TipForceConvergesAtSecondOrder) {
  const Eigen::Vector2d exact = Elastica(2.0);
  std::printf("   n   |tip - elastica| / L   order\n");
  double prev_err = 0.0;
  int prev_n = 0;
  std::vector<double> orders;
  for (int n : {5, 10, 20, 50, 100, 200}) {
    const double err = TipError(n, 2.0, exact);
    const double order = prev_n ? std::log(prev_err / err) / std::log(double(n) / prev_n) : 0.0;
    std::printf("%4d   %.3e            %s\n", n, err, prev_n ? std::to_string(order).c_str() : "");
    if (prev_n) orders.push_back(order);
    if (n == 100) {
      EXPECT_LT(err, 1e-4);
    }
    prev_err = err;
    prev_n = n;
  }
  for (double p : orders) EXPECT_NEAR(p, 2.0, 0.25);
}

TEST(ElasticaTest, TipDipoleBendsIntoACircularArc) {
  // A coil along the tip's axis (mu, A m^2) in a field B along x: a pure tip couple
  // mu B cos(psi), so the rod is an arc of curvature psi / L with EI psi / L = mu B cos psi.
  const double muBL_EI = 1.5;
  double psi = 1.0;
  for (int it = 0; it < 50; ++it) {
    psi -= (psi - muBL_EI * std::cos(psi)) / (1.0 + muBL_EI * std::sin(psi));
  }
  const double kappa = psi / kL;
  const Eigen::Vector2d exact((1 - std::cos(psi)) / kappa / kL, 1.0 - std::sin(psi) / kappa / kL);
  std::printf("   n   |tip - arc| / L   order   (psi = %.6f rad)\n", psi);
  double prev_err = 0.0;
  int prev_n = 0;
  for (int n : {5, 10, 20, 50, 100}) {
    v1::Model proto = testing::UniformRodProto(n, kL, kEI);
    auto* a = proto.add_actuators();
    a->set_link(n);
    testing::SetVec(a->mutable_coil_axes(), {1, 0, 0, 0, 1, 0, 0, 0, 1});
    testing::SetVec(a->mutable_turns_area(), {0, 0, 1e-3});
    testing::SetVec(proto.mutable_field(), {muBL_EI * kEI / kL / 1e-3, 0, 0});
    const Model model = testing::Validated(proto);
    VectorXd u(3);
    u << 0, 0, 1.0;
    const EquilibriumResult r = SolveEquilibrium(model, u, VectorXd::Zero(model.num_dofs()), {});
    ASSERT_TRUE(r.is_success()) << r.message;
    const Eigen::Vector2d tip(r.tip.x() / kL, 1.0 - r.tip.z() / kL);
    const double err = (tip - exact).norm();
    const double order = prev_n ? std::log(prev_err / err) / std::log(double(n) / prev_n) : 0.0;
    std::printf("%4d   %.3e        %s\n", n, err, prev_n ? std::to_string(order).c_str() : "");
    if (prev_n) {
      EXPECT_NEAR(order, 2.0, 0.25);
    }
    if (n == 100) {
      EXPECT_LT(err, 1e-4);
    }
    prev_err = err;
    prev_n = n;
  }
}

}  // namespace
}  // namespace cathplan
