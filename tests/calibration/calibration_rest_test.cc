// The per-joint rest group (issue #12): an initial deflection at rest, recovered on synthetic
// truth on several catheters within the reported standard errors where the data determine
// it; what they cannot determine named by the rank test and held; held-out tips predicted
// within 1.5x the noise.
#include <gtest/gtest.h>

#include <cmath>

#include "tests/calibration/calibration_fixtures.h"

namespace cathplan {
namespace {

constexpr double kNoise = 1e-4;

struct RestCase {
  const char* name;
  v1::Model nominal;
  std::vector<std::string> groups;
  std::vector<std::pair<std::string, double>> moves;  // the other groups' true values
  double amplitude;                                   // (rad) of the rest shape
  double random_part, sweep_max;
};

// A smooth initial deflection: a bend in x that peaks mid-length, one in y that grows along
// the catheter, and a small twist; neighbouring joints differ by well under the prior's
// scale (rest_smoothness), as a real catheter's set does.
VectorXd TrueRest(int n, double a) {
  VectorXd r(3 * n);
  for (int i = 0; i < n; ++i) {
    const double s = (i + 0.5) / n;
    r[3 * i] = a * std::sin(M_PI * s);
    r[3 * i + 1] = a * (-0.7 + s);
    r[3 * i + 2] = 0.3 * a * s;
  }
  return r;
}

void ExpectRestRecovered(const RestCase& c) {
  SCOPED_TRACE(c.name);
  const Model nominal = testing::Validated(c.nominal);
  testing::Truth t{c.name, c.nominal, c.groups, c.moves, c.random_part, c.sweep_max};
  CalibrationParameters params;
  VectorXd p_true;
  testing::TrueModel(t, &params, &p_true);
  const int n = nominal.num_joints();
  ASSERT_EQ(params.info()[0].name, "rest[1].x");
  p_true.head(3 * n) = TrueRest(n, c.amplitude);
  const v1::Model truth = params.ApplyToProto(p_true);
  std::mt19937 rng(23);
  const auto obs = testing::Observe(truth, testing::Sweep(nominal, 50, c.random_part, rng, c.sweep_max), kNoise, rng);
  const auto held_out = testing::Observe(truth, testing::Sweep(nominal, 20, c.random_part, rng, c.sweep_max), kNoise, rng);
  CalibrationOptions options;
  options.groups = c.groups;
  const CalibrationResult r = Calibrate(c.nominal, nominal, obs, options);
  ASSERT_EQ(r.status, Status::kOk) << r.message;
  int held = 0, within = 0;
  double worst = 0.0;
  for (int j = 0; j < params.size(); ++j) {
    if (!r.identifiable[j]) {
      ++held;
      EXPECT_EQ(r.info[j].group, "rest") << "only rest directions are undetermined here: " << r.info[j].name;
      EXPECT_EQ(r.value[j], r.initial[j]) << "held, not fitted: " << r.info[j].name;
      EXPECT_EQ(r.standard_error[j], 0.0) << r.info[j].name;
      continue;
    }
    ASSERT_GT(r.standard_error[j], 0.0) << r.info[j].name;
    const double z = std::abs(r.value[j] - p_true[j]) / r.standard_error[j];
    worst = std::max(worst, z);
    within += z <= 3.0;
    EXPECT_LE(z, 3.0) << r.info[j].name << ": fitted " << r.value[j] << " +- " << r.standard_error[j] << ", true "
                      << p_true[j];
  }
  // The rest shape is determined, not merely left alone: the fitted shape is nearer the
  // truth than the nominal (straight) one by far.
  const VectorXd rest_fit = r.value.head(3 * n), rest_true = p_true.head(3 * n);
  EXPECT_LT((rest_fit - rest_true).norm(), 0.5 * rest_true.norm());
  // Every direction reported is named by rest parameters, and as many parameters are held
  // as the last rank test found directions (or more, when a parameter on its edge was held
  // in an earlier round).
  for (const auto& d : r.unidentifiable) {
    ASSERT_GT(d.parameters_size(), 0);
    EXPECT_EQ(d.parameters(0).rfind("rest[", 0), 0u) << d.description();
  }
  EXPECT_GE(held, static_cast<int>(r.unidentifiable.size()));
  const double nominal_rms = testing::PredictionRms(c.nominal, held_out);
  const double fitted_rms = testing::PredictionRms(r.fitted, held_out);
  std::printf("[ %s ] %d rest parameters, %d held (%zu directions named), %d within 3 SE (worst %.2f SE); "
              "held-out rms nominal %.3f mm, fitted %.4f mm; %d ms\n",
              c.name, 3 * n, held, r.unidentifiable.size(), within, worst, 1e3 * nominal_rms, 1e3 * fitted_rms,
              static_cast<int>(1e3 * r.solve_seconds));
  for (const auto& d : r.unidentifiable) std::printf("    undetermined: %s\n", d.description().c_str());
  EXPECT_GT(nominal_rms, 1e-3) << "the nominal model should miss by millimetres";
  EXPECT_LT(fitted_rms, 1.5 * kNoise);
}

TEST(CalibrationRest, PerJointRestRecoveredBesideAPlane) {
  ExpectRestRecovered({"9 joints beside a tilted plane", testing::RodBesidePlane(),
                       {"rest", "surface", "stiffness"},
                       {{"surface.offset", 0.002}, {"surface.slope1", std::tan(3.0 * M_PI / 180.0)},
                        {"stiffness.bending", 0.85}},
                       0.03, 0.006, 1.4});
}

TEST(CalibrationRest, PerJointRestRecoveredBesideASphere) {
  ExpectRestRecovered({"10 joints beside a sphere", testing::Weighted(testing::RodBesideSphere()),
                       {"rest", "surface", "stiffness", "moment"},
                       {{"surface.center.x", -0.002}, {"stiffness.bending", 0.85}, {"moment[0]", 0.9}},
                       0.025, 0.009, 1.6});
}

TEST(CalibrationRest, PerJointRestRecoveredInFreeSpace) {
  ExpectRestRecovered({"6 joints in free space", testing::Weighted(testing::SteerableRod(6)),
                       {"rest", "stiffness"},
                       {{"stiffness.bending", 0.85}},
                       0.04, 0.02, 1.0});
}

}  // namespace
}  // namespace cathplan
