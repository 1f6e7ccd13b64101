// Calibration on synthetic truth (issue #12): recovery within the reported standard errors,
// held-out predictions, honest uncertainties over redraws, identifiability, outliers,
// experiment design, and bad input.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "calibration/calibrate.h"
#include "kkt/solve.h"
#include "tests/calibration/calibration_fixtures.h"

namespace cathplan {
namespace {

using testing::Pressing;

constexpr double kNoise = 1e-4;
using testing::Observe;
using testing::Sweep;
using testing::PredictionRms;
using testing::SyntheticExperiment;
using testing::Truth;
using testing::TrueModel;
using testing::Weighted;

std::vector<Truth> Truths() {
  const double tilt = std::tan(3.0 * M_PI / 180.0);
  return {
      {"rod beside a tilted plane", testing::RodBesidePlane(),
       {"rest-curvature", "surface", "stiffness", "moment"},
       {{"rest-curvature.x", 0.6}, {"rest-curvature.y", -0.4}, {"surface.offset", 0.002},
        {"surface.slope1", tilt}, {"stiffness.bending", 0.85}, {"moment[1]", 0.9}},
       0.006, 1.4},
      {"rod beside a sphere", Weighted(testing::RodBesideSphere()),
       {"rest-curvature", "surface", "stiffness", "moment"},
       {{"rest-curvature.x", -0.5}, {"surface.center.x", -0.002}, {"surface.center.z", 0.001},
        {"stiffness.bending", 0.85}, {"moment[0]", 0.9}},
       0.009, 1.6},
      {"rod beside an ellipsoid", Weighted(testing::RodBesideEllipsoid()),
       {"rest-curvature", "surface", "stiffness", "moment"},
       {{"rest-curvature.y", 0.5}, {"surface.translation.x", -0.002},
        {"surface.rotation.y", 3.0 * M_PI / 180.0}, {"stiffness.bending", 0.85}, {"moment[1]", 0.9}},
       0.006, 1.0},
  };
}

TEST(Calibration, RecoversSyntheticTruthOnSeveralCatheters) {
  for (const Truth& t : Truths()) {
    SCOPED_TRACE(t.name);
    SyntheticExperiment e(t, 11);
    const CalibrationParameters& params = e.params;
    const VectorXd& p_true = e.p_true;
    const Model& nominal = e.nominal;
    const auto obs = e.Observed(50, kNoise);
    const auto held_out = e.Observed(20, kNoise);
    CalibrationOptions options;
    options.groups = t.groups;
    const CalibrationResult r = Calibrate(t.nominal, nominal, obs, options);
    ASSERT_EQ(r.status, Status::kOk) << r.message;
    const int contacts = std::count(r.in_contact.begin(), r.in_contact.end(), true);
    EXPECT_GT(contacts, 5) << "the sweep must reach the surface";
    EXPECT_LT(contacts, 45) << "and free space";
    for (int j = 0; j < params.size(); ++j) {
      if (!r.identifiable[j]) continue;
      EXPECT_GT(r.standard_error[j], 0.0) << r.info[j].name;
      EXPECT_LE(std::abs(r.value[j] - p_true[j]), 3.0 * r.standard_error[j])
          << r.info[j].name << ": fitted " << r.value[j] << " +- " << r.standard_error[j] << ", true " << p_true[j];
    }
    const double nominal_rms = PredictionRms(t.nominal, held_out);
    const double fitted_rms = PredictionRms(r.fitted, held_out);
    std::printf("[ %s ] held-out rms: nominal %.3f mm, fitted %.4f mm (noise %.3f mm); fit rms %.4f mm, %d in contact, %.0f ms\n",
                t.name, 1e3 * nominal_rms, 1e3 * fitted_rms, 1e3 * kNoise, 1e3 * r.rms_after, contacts, 1e3 * r.solve_seconds);
    EXPECT_GT(nominal_rms, 1e-3) << "the nominal model should miss by millimetres";
    EXPECT_LT(fitted_rms, 1.5 * kNoise);
    EXPECT_LT(r.rms_after, 1.2 * kNoise);
    EXPECT_GT(r.rms_before, 10 * r.rms_after);
    EXPECT_TRUE(r.unidentifiable.empty()) << r.unidentifiable[0].description();
  }
}

TEST(Calibration, StandardErrorsAgreeWithTheScatterOverRedraws) {
  // 200 noisy redraws of one experiment: the spread of each estimate against the mean
  // reported standard error.
  const Truth t = Truths()[0];
  SyntheticExperiment e(t, 5);
  const CalibrationParameters& params = e.params;
  const Model& nominal = e.nominal;
  std::mt19937& rng = e.rng;
  const auto clean = e.Observed(20, 0.0);
  CalibrationOptions options;
  options.groups = t.groups;
  options.loss = "none";
  const int R = 200, P = params.size();
  MatrixXd est(R, P), se(R, P);
  std::normal_distribution<double> g(0.0, kNoise);
  for (int k = 0; k < R; ++k) {
    auto obs = clean;
    for (auto& o : obs) o.tip += Vec3(g(rng), g(rng), g(rng));
    const CalibrationResult r = Calibrate(t.nominal, nominal, obs, options);
    ASSERT_EQ(r.status, Status::kOk) << r.message;
    est.row(k) = r.value.transpose();
    se.row(k) = r.standard_error.transpose();
  }
  for (int j = 0; j < P; ++j) {
    const double mean = est.col(j).mean();
    const double spread = std::sqrt((est.col(j).array() - mean).square().sum() / (R - 1));
    const double reported = se.col(j).mean();
    std::printf("[ %s ] spread %.4g, mean reported SE %.4g, ratio %.3f\n", params.info()[j].name.c_str(), spread,
                reported, spread / reported);
    EXPECT_NEAR(spread / reported, 1.0, 0.2) << params.info()[j].name;
  }
}

TEST(Calibration, FreeSpaceDataCannotDetermineTheSurface) {
  for (const v1::Model& proto : {testing::RodBesidePlane(), testing::RodBesideSphere()}) {
    const Model nominal = testing::Validated(proto);
    std::mt19937 rng(3);
    std::vector<VectorXd> us;
    for (int i = 0; i < 15; ++i) us.push_back(Pressing(nominal, 0.05) + testing::RandomVector(nominal.num_currents(), 0.002, rng));
    v1::Model truth = proto;
    const auto obs = Observe(truth, us, kNoise, rng);
    CalibrationOptions options;
    options.groups = {"surface", "stiffness"};
    const CalibrationResult r = Calibrate(proto, nominal, obs, options);
    ASSERT_EQ(r.status, Status::kOk) << r.message;
    ASSERT_EQ(std::count(r.in_contact.begin(), r.in_contact.end(), true), 0);
    for (size_t j = 0; j < r.info.size(); ++j) {
      const bool surface = r.info[j].group == "surface";
      // The torsion of a rod this nearly straight moves its tip by less than a hundredth of
      // the noise: the rank test may rightly find it undetermined too; bending it must see.
      if (r.info[j].name == "stiffness.torsion") continue;
      EXPECT_EQ(r.identifiable[j], !surface) << r.info[j].name;
      if (surface) {
        EXPECT_EQ(r.value[j], r.initial[j]) << "not fitted: " << r.info[j].name;
        EXPECT_EQ(r.standard_error[j], 0.0);
      }
    }
    // Every surface parameter is named in a reported direction.
    int surface_params = 0, named = 0;
    for (const auto& info : r.info) surface_params += info.group == "surface";
    for (const auto& d : r.unidentifiable) {
      for (const auto& name : d.parameters()) named += name.rfind("surface.", 0) == 0;
      EXPECT_FALSE(d.description().empty());
    }
    EXPECT_GE(static_cast<int>(r.unidentifiable.size()), surface_params);
    EXPECT_LE(static_cast<int>(r.unidentifiable.size()), surface_params + 1);
    EXPECT_GE(named, surface_params);
  }
}

TEST(Calibration, OutliersAreDownWeightedAndNamed) {
  const Truth t = Truths()[0];
  SyntheticExperiment e(t, 17);
  const Model& nominal = e.nominal;
  std::mt19937& rng = e.rng;
  auto obs = e.Observed(60, kNoise);
  const auto held_out = e.Observed(20, kNoise);
  // 5 % of the observations replaced by 5 mm errors in random directions.
  const std::vector<int> outliers = {7, 29, 48};
  std::normal_distribution<double> g;
  for (int i : outliers) obs[i].tip += 5e-3 * Vec3(g(rng), g(rng), g(rng)).normalized();
  CalibrationOptions options;
  options.groups = t.groups;
  const CalibrationResult r = Calibrate(t.nominal, nominal, obs, options);
  ASSERT_EQ(r.status, Status::kOk) << r.message;
  std::vector<int> named;
  for (size_t i = 0; i < obs.size(); ++i) {
    if (r.down_weighted[i]) named.push_back(static_cast<int>(i));
  }
  EXPECT_EQ(named, outliers);
  const double robust = PredictionRms(r.fitted, held_out);
  options.loss = "none";
  const CalibrationResult plain = Calibrate(t.nominal, nominal, obs, options);
  ASSERT_EQ(plain.status, Status::kOk) << plain.message;
  const double least_squares = PredictionRms(plain.fitted, held_out);
  std::printf("held-out rms with 5 %% outliers: robust %.4f mm, plain least squares %.4f mm\n", 1e3 * robust,
              1e3 * least_squares);
  EXPECT_LT(robust, 1.5 * kNoise);
  EXPECT_GT(least_squares, robust);
}

TEST(ExperimentDesign, DesignedCurrentsBeatRandomOnes) {
  for (const v1::Model& proto : {testing::RodBesidePlane(), Weighted(testing::RodBesideSphere())}) {
    const Model model = testing::Validated(proto);
    DesignOptions options;
    options.groups = {"rest-curvature", "surface", "stiffness", "moment"};
    options.count = 12;
    options.max_current = 0.03;
    options.candidates = 200;
    const ExperimentDesign d = DesignExperiment(proto, model, options);
    ASSERT_EQ(d.status, Status::kOk) << d.message;
    ASSERT_EQ(static_cast<int>(d.currents.size()), options.count);
    for (const VectorXd& u : d.currents) EXPECT_LE(u.cwiseAbs().maxCoeff(), options.max_current);
    const int contacts = std::count(d.in_contact.begin(), d.in_contact.end(), true);
    EXPECT_GE(contacts, 1);
    EXPECT_LT(contacts, options.count);
    // Random designs of the same size within the same limits (those whose every equilibrium exists).
    CalibrationParameters params;
    std::string why;
    ASSERT_TRUE(CalibrationParameters::Create(proto, model, options.groups, &params, &why));
    std::mt19937 rng(99);
    double log_ratio = 0.0;
    int trials = 0, blind = 0;
    for (int k = 0; k < 10; ++k) {
      std::vector<VectorXd> us;
      for (int i = 0; i < options.count; ++i) us.push_back(testing::RandomVector(model.num_currents(), options.max_current, rng));
      VectorXd se;
      std::vector<bool> ident;
      double logdet;
      if (!ExpectedStandardErrors(params, us, options.noise, options.equilibrium, &se, &ident, &logdet, &why)) continue;
      double s = 0.0;
      int counted = 0;
      for (int j = 0; j < se.size(); ++j) {
        if (!ident[j]) {
          ++blind;  // a parameter this random design cannot determine at all
        } else if (d.identifiable[j]) {
          s += std::log(d.expected_standard_error[j] / se[j]);
          ++counted;
        }
      }
      if (counted == 0) continue;
      log_ratio += s / counted;
      ++trials;
    }
    ASSERT_GT(trials, 3);
    const double ratio = std::exp(log_ratio / trials);
    std::printf("[ %s ] designed / random standard errors (geometric mean over the parameters both determine): %.3f over %d random designs; %d parameters undetermined by the random ones\n",
                proto.name().c_str(), ratio, trials, blind);
    for (bool ok : d.identifiable) EXPECT_TRUE(ok) << "the design determines every parameter";
    EXPECT_LT(ratio, 0.8);
  }
}

TEST(Calibration, SaysThatItSimulatesFrictionless) {
  // The fit's simulation and derivatives are frictionless (README § Calibration): on a model
  // with friction it says so in its message, not silently; without friction it does not.
  for (const bool friction : {false, true}) {
    v1::Model proto = testing::RodBesidePlane();
    if (friction) {
      proto.mutable_surface()->mutable_friction()->set_static_(0.3);
      proto.mutable_surface()->mutable_friction()->set_kinetic(0.2);
    }
    const Model nominal = testing::Validated(proto);
    std::mt19937 rng(2);
    const auto obs = Observe(testing::RodBesidePlane(), Sweep(nominal, 12, 0.006, rng), kNoise, rng);
    CalibrationOptions options;
    options.groups = {"surface", "stiffness"};
    const CalibrationResult r = Calibrate(proto, nominal, obs, options);
    ASSERT_EQ(r.status, Status::kOk) << r.message;
    EXPECT_EQ(r.message.find("warning: the model has friction") != std::string::npos, friction) << r.message;
    v1::CalibrationReport report;
    ToProto(r, &report);
    EXPECT_EQ(report.message(), r.message);
    if (friction) {
      EXPECT_EQ(r.fitted.surface().friction().static_(), 0.3) << "friction kept in the fitted model";
    }
  }
}

TEST(Calibration, BadInputIsNamed) {
  const v1::Model proto = testing::RodBesidePlane();
  const Model model = testing::Validated(proto);
  std::vector<TipObservation> obs;
  std::string why;
  EXPECT_FALSE(ParseObservationsCsv("u\n1,2,3\n", model.num_currents(), "obs.csv", &obs, &why));
  EXPECT_NE(why.find("obs.csv:2"), std::string::npos) << why;
  EXPECT_FALSE(ParseObservationsCsv("h\n0,0,0,0,0,0,0,0,x\n", 6, "obs.csv", &obs, &why));
  EXPECT_NE(why.find("'x'"), std::string::npos) << why;
  EXPECT_FALSE(ParseObservationsCsv("h\n0,0,0,0,0,0,0,0,0,-1\n", 6, "o", &obs, &why));
  EXPECT_NE(why.find("sigma"), std::string::npos) << why;
  EXPECT_FALSE(ParseObservationsCsv("", 6, "o", &obs, &why));
  ASSERT_TRUE(ParseObservationsCsv("h\n0,0,0,0,0,0,0,0,0.1\n0,0,0,0,0,0,0,0,0.1,2e-4\n", 6, "o", &obs, &why)) << why;
  EXPECT_EQ(obs.size(), 2u);
  EXPECT_EQ(obs[1].sigma, 2e-4);
  CalibrationOptions options;
  options.groups = {"stifness"};
  CalibrationResult r = Calibrate(proto, model, obs, options);
  EXPECT_EQ(r.status, Status::kInvalidRequest);
  EXPECT_NE(r.message.find("unknown group 'stifness'"), std::string::npos) << r.message;
  options.groups = {"stiffness", "moment", "surface"};
  r = Calibrate(proto, model, obs, options);
  EXPECT_EQ(r.status, Status::kInvalidRequest);
  EXPECT_NE(r.message.find("too few observations"), std::string::npos) << r.message;
  options.groups = {"surface"};
  const v1::Model free_space = testing::SteerableRod();
  r = Calibrate(free_space, testing::Validated(free_space), obs, options);
  EXPECT_NE(r.message.find("no surface"), std::string::npos) << r.message;
  obs[0].u.resize(2);
  options.groups = {"stiffness"};
  r = Calibrate(proto, model, obs, options);
  EXPECT_NE(r.message.find("observation 0"), std::string::npos) << r.message;
}

}  // namespace
}  // namespace cathplan
