// The DesignExperiment RPC: the library's design for a model id and an inline model (the
// same currents, the same expected standard errors), and bad requests answered with INVALID_ARGUMENT naming the field.
#include <random>

#include "calibration/calibrate.h"
#include "tests/contact_fixtures.h"
#include "tests/server/server_fixture.h"

namespace cathplan::testing {
namespace {

v1::DesignExperimentRequest Request(const std::vector<std::string>& fit, int count) {
  v1::DesignExperimentRequest r;
  for (const auto& g : fit) r.add_fit(g);
  r.set_count(count);
  r.set_candidates(60);
  r.set_seed(3);
  return r;
}

TEST(ServerDesignExperiment, AnswersAsTheLibrary) {
  TestServer t;
  // The bundled catheter (by id and inline) and a rod beside a sphere of our own (inline).
  const v1::Model sphere = RodBesideSphere();
  struct Case {
    v1::Model proto;
    bool by_id;
    std::vector<std::string> fit;
  };
  const std::vector<Case> cases = {{PaperCatheterProto(), true, {"surface", "stiffness"}},
                                   {PaperCatheterProto(), false, {"rest-curvature", "surface"}},
                                   {sphere, false, {"surface", "stiffness", "moment"}}};
  for (const Case& c : cases) {
    SCOPED_TRACE(c.proto.name() + (c.by_id ? " by id" : " inline"));
    v1::DesignExperimentRequest request = Request(c.fit, 8);
    if (c.by_id) {
      request.set_model_id("paper-catheter");
    } else {
      *request.mutable_model() = c.proto;
    }
    v1::DesignExperimentResponse response;
    const grpc::Status s = t.client->DesignExperiment(request, &response);
    ASSERT_TRUE(s.ok()) << s.error_message();
    ASSERT_EQ(response.status(), v1::STATUS_OK) << response.message();
    DesignOptions options;
    options.groups = c.fit;
    options.count = 8;
    options.candidates = 60;
    options.seed = 3;
    const ExperimentDesign expected = DesignExperiment(c.proto, Validated(c.proto), options);
    ASSERT_EQ(expected.status, Status::kOk) << expected.message;
    ASSERT_EQ(response.currents_size(), 8);
    ASSERT_EQ(response.in_contact_size(), 8);
    for (int i = 0; i < 8; ++i) {
      ASSERT_EQ(response.currents(i).values_size(), expected.currents[i].size());
      for (int k = 0; k < expected.currents[i].size(); ++k) {
        EXPECT_EQ(response.currents(i).values(k), expected.currents[i][k]);
      }
      EXPECT_EQ(response.in_contact(i), expected.in_contact[i]);
    }
    ASSERT_EQ(response.parameters_size(), static_cast<int>(expected.info.size()));
    for (int j = 0; j < response.parameters_size(); ++j) {
      const auto& p = response.parameters(j);
      EXPECT_EQ(p.name(), expected.info[j].name);
      EXPECT_EQ(p.identifiable(), static_cast<bool>(expected.identifiable[j]));
      EXPECT_NEAR(p.expected_standard_error(), expected.expected_standard_error[j],
                  1e-12 * std::abs(expected.expected_standard_error[j]));
      if (p.identifiable()) {
        EXPECT_GT(p.expected_standard_error(), 0.0) << p.name();
      }
    }
    EXPECT_NEAR(response.log_det(), expected.log_det, 1e-9 * std::abs(expected.log_det));
  }
}

TEST(ServerDesignExperiment, BadRequestsNameTheField) {
  TestServer t;
  auto expect_invalid = [&](v1::DesignExperimentRequest r, const std::string& text) {
    if (!r.has_model() && r.model_id().empty()) r.set_model_id("paper-catheter");
    v1::DesignExperimentResponse response;
    const grpc::Status s = t.client->DesignExperiment(r, &response);
    EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << text << ": " << s.error_message();
    EXPECT_NE(s.error_message().find(text), std::string::npos) << s.error_message();
  };
  const v1::DesignExperimentRequest good = Request({"surface", "stiffness"}, 6);
  v1::DesignExperimentRequest r = good;
  r.set_count(0);
  expect_invalid(r, "count must be > 0");
  r = good;
  r.set_count(100000);
  expect_invalid(r, "count is 100000");
  r = good;
  r.set_candidates(3);
  expect_invalid(r, "candidates (3) must be >= count (6)");
  r = good;
  r.set_candidates(1u << 30);
  expect_invalid(r, "candidates is");
  r = good;
  r.set_max_current(-1.0);
  expect_invalid(r, "max_current");
  r = good;
  r.set_max_current(std::nan(""));
  expect_invalid(r, "max_current");
  r = good;
  r.set_noise(-1e-4);
  expect_invalid(r, "noise");
  r = good;
  r.add_fit("stifness");
  expect_invalid(r, "unknown group 'stifness'");
  r = good;
  r.clear_fit();
  r.add_fit("surface");
  *r.mutable_model() = SteerableRod();
  expect_invalid(r, "no surface");
  r = good;
  r.set_count(1);
  r.set_candidates(10);
  expect_invalid(r, "too few");
  // An unknown model id, and the server still serves.
  r = good;
  r.set_model_id("no-such-model");
  v1::DesignExperimentResponse response;
  EXPECT_EQ(t.client->DesignExperiment(r, &response).error_code(), grpc::StatusCode::NOT_FOUND);
  r = good;
  r.set_model_id("paper-catheter");
  EXPECT_TRUE(t.client->DesignExperiment(r, &response).ok());
  EXPECT_EQ(response.status(), v1::STATUS_OK) << response.message();
}

}  // namespace
}  // namespace cathplan::testing
