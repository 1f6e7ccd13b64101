// The Jacobians of a frictional step (kkt/friction_jacobian.h) against central differences
// of re-solved sequence steps (the same previous state, the currents perturbed), at stuck
// and sliding steps of the paper catheter and of catheters and surfaces of our own.
#include "kkt/friction_jacobian.h"

#include <gtest/gtest.h>

#include <cstdio>

#include "planner/planner.h"
#include "tests/contact_fixtures.h"

namespace cathplan::testing {
namespace {

// Named tolerances: the re-solves converge to 1e-12 of the length; with h = 1e-6 A and
// tips moving ~1 m/A the differences carry ~1e-7 relative round-off. A slip that has just
// begun (|d| small) curves the map strongly (its force turns by h / |d|): the O(h^2)
// truncation is removed by Richardson extrapolation of h and h / 2 (measured: the plain
// central difference's error fell 9x for h / 3, the extrapolated one is at round-off).
constexpr double kTolerance = 1e-6;
constexpr double kCurrentStep = 1e-6;  // A

struct Counts {
  int stuck = 0, slid = 0;
};

// Runs the sequence over `currents`; at every step with friction acting compares the
// Jacobians with central differences of Step() from the previous state.
Counts CheckSequence(const Model& model, const std::vector<VectorXd>& currents, const std::string& name) {
  Counts counts;
  SequenceSolver seq(model), probe(model);
  EquilibriumResult r = seq.Start(currents[0]);
  EXPECT_TRUE(r.is_success()) << name << ": " << r.message;
  for (size_t s = 1; s < currents.size(); ++s) {
    const SequenceState before = seq.state();
    r = seq.Step(currents[s]);
    EXPECT_TRUE(r.is_success()) << name << " step " << s << ": " << r.message;
    if (!r.is_success()) return counts;
    FrictionJacobians J;
    std::string why;
    EXPECT_TRUE(ComputeFrictionJacobians(model, currents[s], r, before, &J, &why)) << name << " " << why;
    if (J.frictional.empty()) continue;
    // Central differences of re-solved steps, while every contact keeps its mode.
    bool same_modes = true;
    auto resolve = [&](const VectorXd& u) {
      probe.set_state(before);
      const EquilibriumResult p = probe.Step(u);
      EXPECT_TRUE(p.is_success()) << name << " step " << s << ": " << p.message;
      VectorXd out(3 + 6 * J.frictional.size());
      out.head(3) = p.tip;
      for (size_t c = 0; c < J.frictional.size(); ++c) {
        const ContactState& pc = p.contacts[J.frictional[c]];
        same_modes = same_modes && pc.in_contact && pc.sticking == J.sticking[c];
        out.segment<3>(3 + 6 * c) = pc.position;
        out.segment<3>(6 + 6 * c) = pc.tangential;
      }
      return out;
    };
    const MatrixXd fd = (4.0 * CentralDifference(resolve, currents[s], 0.5 * kCurrentStep) -
                         CentralDifference(resolve, currents[s], kCurrentStep)) /
                        3.0;
    if (!same_modes) continue;  // at a kink of the map (a mode changes within h)
    // The frictionless Jacobian: the scale of the tip's motion (a stuck tip's is zero), and
    // different where friction acts (the test can tell them apart).
    Jacobians plain;
    Data data(model);
    KktSystem kkt(model);
    if (!ComputeJacobians(model, currents[s], r, data, kkt, &plain, &why)) {
      ADD_FAILURE() << why;
      continue;
    }
    const double scale = plain.J_tip_u.cwiseAbs().maxCoeff();
    EXPECT_GT(RelativeError(plain.J_tip_u, fd.topRows(3), scale), 100 * kTolerance) << name << " step " << s;
    MatrixXd analytic(fd.rows(), fd.cols());
    analytic.topRows(3) = J.J_tip_u;
    for (size_t c = 0; c < J.frictional.size(); ++c) {
      analytic.middleRows(3 + 6 * c, 3) = J.dpoint_du.middleRows(3 * c, 3);
      analytic.middleRows(6 + 6 * c, 3) = J.dtangential_du.middleRows(3 * c, 3);
      if (J.sticking[c]) {
        ++counts.stuck;
        // A stuck point does not move to first order.
        EXPECT_LE(J.dpoint_du.middleRows(3 * c, 3).cwiseAbs().maxCoeff(), 1e-9 * scale) << name << " step " << s;
      } else {
        ++counts.slid;
      }
    }
    EXPECT_LE(RelativeError(analytic.topRows(3), fd.topRows(3), 1e-3 * scale), kTolerance) << name << " step " << s;
    for (size_t c = 0; c < J.frictional.size(); ++c) {
      const auto rows = [&](const MatrixXd& X) { return MatrixXd(X.middleRows(6 + 6 * c, 3)); };
      EXPECT_LE(RelativeError(rows(analytic), rows(fd)), kTolerance) << name << " step " << s << " contact " << c;
      if (!J.sticking[c]) {
        EXPECT_LE(RelativeError(analytic.middleRows(3 + 6 * c, 3), fd.middleRows(3 + 6 * c, 3), 1e-3 * scale), kTolerance)
            << name << " step " << s << " contact " << c;
      }
    }
  }
  std::printf("%s: %d stuck and %d sliding contacts checked\n", name.c_str(), counts.stuck, counts.slid);
  return counts;
}

TEST(FrictionJacobian, PaperCatheterAlongAPlan) {
  const Model frictionless = PaperCatheter();
  const auto via = Trajectory("circle", DefaultTrajectoryCenter(), kDefaultTrajectorySize, 0.004);
  const PlanResult plan = PlanPath(frictionless, VectorXd::Zero(6), via, {});
  ASSERT_TRUE(plan.is_success()) << plan.message;
  Model model = frictionless;
  model.friction = Friction{0.3, 0.2};
  std::vector<VectorXd> currents;
  for (const PlanStep& p : plan.steps) currents.push_back(p.currents);
  const Counts n = CheckSequence(model, currents, "paper circle");
  EXPECT_GT(n.stuck, 3);
  EXPECT_GT(n.slid, 3);
}

// A rod pressed on a sphere by its coils (a curved surface: the basis turns with the
// point) and a shorter rod pressed on a plane, each driven by a current ramp that first
// loads the contact and then drags it.
TEST(FrictionJacobian, OwnCathetersAndSurfaces) {
  {
    v1::Model proto = RodBesideSphere();
    proto.mutable_surface()->mutable_friction()->set_static_(0.3);
    proto.mutable_surface()->mutable_friction()->set_kinetic(0.2);
    const Model model = Validated(proto);
    std::vector<VectorXd> currents;
    for (int s = 0; s <= 16; ++s) {
      VectorXd u = VectorXd::Zero(model.num_currents());
      u[0] = -0.005 * std::min(s, 8);
      u[3] = -0.0075 * std::min(s, 8);
      u[1] = 0.0015 * s;
      u[4] = -0.001 * s;
      currents.push_back(u);
    }
    const Counts n = CheckSequence(model, currents, "rod beside sphere");
    EXPECT_GT(n.stuck + n.slid, 3);
    EXPECT_GT(n.slid, 0);
  }
  {
    // The steerable rod beside a plane x = 6 mm (its chart along y): the x coils press the
    // tip on it, the y coils drag it along.
    v1::Model proto = SteerableRod(8);
    proto.set_name("rod-beside-plane");
    SetPlane(&proto, Vec3(0.006, 0, 0), Vec3(-1, 0, 0), Vec3(0, 1, 0));
    proto.mutable_surface()->mutable_friction()->set_static_(0.25);
    proto.mutable_surface()->mutable_friction()->set_kinetic(0.15);
    const Model model = Validated(proto);
    std::vector<VectorXd> currents;
    for (int s = 0; s <= 14; ++s) {
      VectorXd u = VectorXd::Zero(model.num_currents());
      u[0] = -0.006 * std::min(s, 6);
      u[3] = -0.009 * std::min(s, 6);
      u[1] = 0.002 * s;
      u[4] = 0.0015 * s;
      currents.push_back(u);
    }
    const Counts n = CheckSequence(model, currents, "rod beside plane");
    EXPECT_GT(n.stuck, 2);
    EXPECT_GT(n.slid, 2);
  }
}

}  // namespace
}  // namespace cathplan::testing
