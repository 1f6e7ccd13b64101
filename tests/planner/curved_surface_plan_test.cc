// The planner on curved surfaces (contact.md § Surface coordinates on any surface): the
// paper's catheter on a spherical dome (outside free), in a spherical bowl (inside free),
// inside analytic ellipsoid chambers (upright and tilted), and in the bundled mesh chamber.
// Every path completes with rms path error < 0.3 mm, the tip on the surface at every step
// after the approach, and every step's currents re-solved with Ipopt from the previous
// step's equilibrium give the step's tip to 1e-6 m (an independent solver: the plan is a
// sequence of equilibria on one branch).
#include <gtest/gtest.h>

#include <cmath>

#include <Eigen/Geometry>

#include "planner/planner.h"
#include "solver/backends.h"
#include "tests/contact_fixtures.h"

namespace cathplan {
namespace {

constexpr double kRmsBound = 0.3e-3;   // m
constexpr double kMaxBound = 1e-3;     // m
constexpr double kReplayTip = 1e-6;    // m

v1::Model PaperProto() {
  v1::Model proto;
  Model m;
  std::string error;
  EXPECT_TRUE(ParseModelJson(BundledModelJson("paper-catheter"), &proto, &m, &error)) << error;
  proto.mutable_surface()->Clear();
  return proto;
}

// The paper's floor point under its default path (world), where every curved surface here
// touches it: the paths run around it.
const Vec3 kFloor(-0.025, 0.018, -0.09);

struct CurvedCase {
  const char* name;
  Model model;
  Eigen::Vector2d center;  // of the paths, chart coordinates (m)
  double size;             // of the paths (m)
};

Model Build(const v1::Model& proto) { return testing::Validated(proto); }

std::vector<CurvedCase> Cases() {
  std::vector<CurvedCase> out;
  const Vec3 up = Vec3::UnitZ();
  {  // A dome of radius 100 mm, its top at the floor point, the free side outside.
    v1::Model p = PaperProto();
    testing::SetSphere(&p, kFloor - 0.100 * up, 0.100, /*inside=*/false);
    testing::SetChart(&p, kFloor, Vec3::UnitX());
    out.push_back({"sphere-dome", Build(p), {0.0, 0.0}, 0.004});
  }
  {  // A bowl of radius 50 mm, its bottom at the floor point, the free side inside.
    v1::Model p = PaperProto();
    testing::SetSphere(&p, kFloor + 0.050 * up, 0.050, /*inside=*/true);
    testing::SetChart(&p, kFloor, Vec3::UnitX());
    out.push_back({"sphere-bowl", Build(p), {0.0, 0.0}, 0.008});
  }
  {  // An upright ellipsoid chamber 60 x 50 x 40 mm, its floor at the floor point.
    v1::Model p = PaperProto();
    testing::SetEllipsoid(&p, kFloor + 0.020 * up, Mat3::Identity(), Vec3(0.030, 0.025, 0.020), true);
    testing::SetChart(&p, kFloor, Vec3::UnitX());
    out.push_back({"ellipsoid-chamber", Build(p), {0.0, 0.0}, 0.006});
  }
  {  // The same chamber turned 25 deg about x and 15 deg about z, its floor at the floor
     // point: the floor is tilted against the clamp and out of the bending plane.
    v1::Model p = PaperProto();
    const Mat3 R = (Eigen::AngleAxisd(0.26, Vec3::UnitZ()) * Eigen::AngleAxisd(0.44, Vec3::UnitX())).toRotationMatrix();
    const Vec3 radii(0.030, 0.025, 0.020);
    // The lowest point of the turned ellipsoid lies along -R D^2 R^T z / |D R^T z| from the
    // centre; put it at the floor point.
    const Vec3 w = R.transpose() * up;
    const Vec3 lowest = -(R * radii.cwiseAbs2().asDiagonal() * w) / (radii.asDiagonal() * w).norm();
    testing::SetEllipsoid(&p, kFloor - lowest, R, radii, true);
    testing::SetChart(&p, kFloor, Vec3::UnitX());
    out.push_back({"ellipsoid-tilted", Build(p), {0.0, 0.0}, 0.006});
  }
  return out;
}

// Every step's currents re-solved with Ipopt from the previous step's theta and
// multipliers give the step's tip.
void ExpectIpoptReplay(const Model& model, const PlanResult& plan) {
  EquilibriumOptions options;
  options.solver = SolverKind::kIpopt;
  double worst = 0.0;
  for (size_t s = 1; s < plan.steps.size(); ++s) {
    const PlanStep& prev = plan.steps[s - 1];
    const WarmStart warm{prev.contact_forces.size() > 0 && prev.contact_forces.maxCoeff() > 0.0,
                         prev.contact_forces};
    const EquilibriumResult r = SolveWithIpopt(model, plan.steps[s].currents, prev.theta, options, warm);
    ASSERT_TRUE(r.is_success()) << "step " << s << ": " << r.message;
    worst = std::max(worst, (r.tip - plan.steps[s].tip).norm());
    EXPECT_LT((r.tip - plan.steps[s].tip).norm(), kReplayTip) << "step " << s;
  }
  std::printf("    Ipopt replay: worst tip difference %.2e m over %zu steps\n", worst, plan.steps.size() - 1);
}

void ExpectPlanOnSurface(const char* name, const Model& model, const std::vector<Eigen::Vector2d>& via,
                         const PlanOptions& options, const char* kind) {
  const PlanResult plan = PlanPath(model, VectorXd::Zero(model.num_currents()), via, options);
  ASSERT_EQ(plan.status, Status::kOk) << name << " " << kind << ": " << plan.message;
  double f_lo = 1.0, f_hi = 0.0;
  int first_contact = -1;
  for (size_t s = 0; s < plan.steps.size(); ++s) {
    if (first_contact < 0 && plan.steps[s].in_contact) first_contact = static_cast<int>(s);
    if (first_contact >= 0) {
      EXPECT_TRUE(plan.steps[s].in_contact) << "step " << s;
      EXPECT_GT(plan.steps[s].contact_force, 0.0) << "step " << s;
      f_lo = std::min(f_lo, plan.steps[s].contact_force);
      f_hi = std::max(f_hi, plan.steps[s].contact_force);
      // On the surface itself (not only near it in the chart): |h(tip)| small.
      EXPECT_LT(std::abs(model.surface->Value(plan.steps[s].tip)), 1e-8) << "step " << s;
    }
  }
  ASSERT_GE(first_contact, 0);
  // The path error measured here, independently of the plan's bookkeeping.
  double sum2 = 0.0, worst = 0.0;
  int count = 0;
  for (size_t s = plan.first_path_step; s < plan.steps.size(); ++s) {
    const double e = DistanceToPolyline(via, model.chart->Coordinates(plan.steps[s].tip));
    sum2 += e * e;
    worst = std::max(worst, e);
    ++count;
  }
  const double rms = std::sqrt(sum2 / count);
  std::printf("  %-18s %-12s %3zu steps, rms %.3f mm, max %.3f mm, force %.2f .. %.2f mN\n", name, kind,
              plan.steps.size(), 1e3 * rms, 1e3 * worst, 1e3 * f_lo, 1e3 * f_hi);
  EXPECT_NEAR(rms, plan.rms_error, 1e-12);
  EXPECT_LT(rms, kRmsBound);
  EXPECT_LT(worst, kMaxBound);
  ExpectIpoptReplay(model, plan);
}

class CurvedSurfacePlanTest : public ::testing::TestWithParam<std::tuple<int, const char*>> {};

TEST_P(CurvedSurfacePlanTest, CompletesOnTheSurfaceAndReplaysWithIpopt) {
  static const std::vector<CurvedCase> cases = Cases();
  const auto& [index, kind] = GetParam();
  const CurvedCase& c = cases[index];
  PlanOptions options;
  options.step = 2.0 * c.size >= 0.010 ? 0.002 : 0.001;
  const auto via = Trajectory(kind, c.center, c.size, 2.0 * options.step);
  ExpectPlanOnSurface(c.name, c.model, via, options, kind);
}

INSTANTIATE_TEST_SUITE_P(Curved, CurvedSurfacePlanTest,
                         ::testing::Combine(::testing::Range(0, 4),
                                            ::testing::Values("circle", "rhomboid", "star")));

TEST(CurvedSurfacePlanTest, TheBundledMeshChamberSaysItsFloorIsOutOfReach) {
  // models/chamber-catheter.json: with no current the straight catheter's tip hangs 2.9 mm
  // above the chamber's floor (models/README.md), so the floor below it is farther than the
  // inextensible catheter reaches: the approach ends UNREACHABLE with that reason, after
  // closing the gap no further than the straight catheter's length allows.
  v1::Model proto;
  Model model;
  std::string error;
  ASSERT_TRUE(ParseModelJson(BundledModelJson("chamber-catheter"), &proto, &model, &error)) << error;
  PlanOptions options;
  options.step = 0.001;
  const auto via = Trajectory("circle", Eigen::Vector2d(0.0, 0.0), 0.003, 2.0 * options.step);
  const PlanResult plan = PlanPath(model, VectorXd::Zero(model.num_currents()), via, options);
  EXPECT_EQ(plan.status, Status::kUnreachable) << plan.message;
  EXPECT_NE(plan.message.find("the surface cannot be reached"), std::string::npos) << plan.message;
  double lowest_gap = 1.0;
  for (const PlanStep& s : plan.steps) lowest_gap = std::min(lowest_gap, -model.surface->Value(s.tip));
  EXPECT_GT(lowest_gap, 1e-4);  // never on the floor
}

}  // namespace
}  // namespace cathplan
