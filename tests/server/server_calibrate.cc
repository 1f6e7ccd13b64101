// The Calibrate RPC: the library's answer for a model id and an inline model, and bad
// requests answered with INVALID_ARGUMENT naming the field.
#include <random>

#include "calibration/calibrate.h"
#include "kkt/solve.h"
#include "tests/server/server_fixture.h"

namespace cathplan::testing {
namespace {

// A paper catheter whose plane is 1 mm off, observed at the designed currents with noise.
v1::CalibrateRequest RequestFor(const v1::Model& nominal_proto, std::vector<TipObservation>* obs) {
  const Model nominal = Validated(nominal_proto);
  DesignOptions design;
  design.groups = {"surface", "stiffness"};
  design.count = 12;
  const ExperimentDesign d = DesignExperiment(nominal_proto, nominal, design);
  EXPECT_EQ(d.status, Status::kOk) << d.message;
  v1::Model truth = nominal_proto;
  auto* pl = truth.mutable_surface()->mutable_plane();
  for (int k = 0; k < 3; ++k) pl->set_point(k, pl->point(k) + 1e-3 * pl->normal(k));
  const Model m = Validated(truth);
  std::mt19937 rng(4);
  std::normal_distribution<double> g(0.0, 1e-4);
  v1::CalibrateRequest request;
  VectorXd theta = VectorXd::Zero(m.num_dofs()), lambda;
  for (const VectorXd& u : d.currents) {
    const EquilibriumResult r = SolveEquilibrium(m, u, theta, EquilibriumOptions(), lambda);
    EXPECT_TRUE(r.is_success());
    theta = r.theta;
    lambda = r.lambda();
    TipObservation o;
    o.u = u;
    o.tip = r.tip + Vec3(g(rng), g(rng), g(rng));
    obs->push_back(o);
    v1::Observation* po = request.add_observations();
    for (int i = 0; i < u.size(); ++i) po->add_currents(u[i]);
    for (int i = 0; i < 3; ++i) po->add_tip(o.tip[i]);
  }
  request.add_fit("surface");
  request.add_fit("stiffness");
  return request;
}

TEST(ServerCalibrate, AnswersAsTheLibrary) {
  TestServer t;
  const v1::Model proto = PaperCatheterProto();
  std::vector<TipObservation> obs;
  v1::CalibrateRequest request = RequestFor(proto, &obs);
  CalibrationOptions options;
  options.groups = {"surface", "stiffness"};
  const CalibrationResult expected = Calibrate(proto, Validated(proto), obs, options);
  ASSERT_EQ(expected.status, Status::kOk) << expected.message;
  for (bool by_id : {true, false}) {
    v1::CalibrateRequest r = request;
    if (by_id) {
      r.set_model_id("paper-catheter");
    } else {
      *r.mutable_model() = proto;
    }
    v1::CalibrateResponse response;
    const grpc::Status s = t.client->Calibrate(r, &response);
    ASSERT_TRUE(s.ok()) << s.error_message();
    ASSERT_EQ(response.status(), v1::STATUS_OK) << response.message();
    ASSERT_EQ(response.report().parameters_size(), static_cast<int>(expected.info.size()));
    for (int j = 0; j < response.report().parameters_size(); ++j) {
      EXPECT_NEAR(response.report().parameters(j).value(), expected.value[j], 1e-9 * (1 + std::abs(expected.value[j])));
    }
    // The fitted model is a complete model: the plane moved by about 1 mm.
    const Model fitted = Validated(response.model());
    EXPECT_NEAR(response.report().parameters(0).value(), 1e-3, 3 * response.report().parameters(0).standard_error());
    EXPECT_TRUE(fitted.has_surface());
  }
}

TEST(ServerCalibrate, BadRequestsNameTheField) {
  TestServer t;
  const v1::Model proto = PaperCatheterProto();
  std::vector<TipObservation> obs;
  const v1::CalibrateRequest good = RequestFor(proto, &obs);
  auto expect_invalid = [&](v1::CalibrateRequest r, const std::string& text) {
    if (!r.has_model() && r.model_id().empty()) r.set_model_id("paper-catheter");
    v1::CalibrateResponse response;
    const grpc::Status s = t.client->Calibrate(r, &response);
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << text;
    EXPECT_NE(s.error_message().find(text), std::string::npos) << s.error_message();
  };
  v1::CalibrateRequest r = good;
  r.clear_observations();
  expect_invalid(r, "observations must not be empty");
  r = good;
  r.mutable_observations(3)->add_currents(1.0);
  expect_invalid(r, "observations[3].currents");
  r = good;
  r.mutable_observations(2)->clear_tip();
  expect_invalid(r, "observations[2].tip");
  r = good;
  r.add_fit("stifness");
  expect_invalid(r, "unknown group 'stifness'");
  r = good;
  r.set_loss("l1");
  expect_invalid(r, "--loss");
  r = good;
  r.mutable_observations(1)->set_sigma(-1.0);
  expect_invalid(r, "observations[1].sigma");
  // The server still serves.
  v1::CalibrateRequest ok = good;
  ok.set_model_id("paper-catheter");
  v1::CalibrateResponse response;
  EXPECT_TRUE(t.client->Calibrate(ok, &response).ok());
}

}  // namespace
}  // namespace cathplan::testing
