// libFuzzer target: the model parser and validator (model/model_io.h) on arbitrary bytes,
// read as a JSON model file and as a binary Model message (what the server receives). A
// refusal must say why; a model that passes must be usable: kinematics, energy, gradient,
// Hessian and contact at a few configurations, with no crash and no sanitizer report.
//
// Built and run by scripts/fuzz.sh (clang -fsanitize=fuzzer,address); seeds in corpus/.
#include <cstdint>
#include <cstdlib>
#include <string>

#include <google/protobuf/stubs/logging.h>

#include "model/kinematics.h"
#include "model/model_io.h"

namespace {

using cathplan::VectorXd;

// The server's default joint limit: bigger validated models are refused before use there.
constexpr int kMaxJoints = 200;

void Exercise(const cathplan::Model& model) {
  if (model.num_joints() > kMaxJoints) return;
  cathplan::Data data(model);
  const int N = model.num_dofs();
  VectorXd grad(N);
  Eigen::MatrixXd hess(N, N);
  for (double angle : {0.0, 0.3, -2.0}) {
    const VectorXd theta = VectorXd::Constant(N, angle);
    const VectorXd u = VectorXd::Constant(model.num_currents(), 0.1);
    cathplan::ForwardKinematics(model, theta, data);
    cathplan::ComputeLoads(model, u, cathplan::Vec3::Zero(), data);
    (void)cathplan::Energy(model, u, data);
    cathplan::Gradient(model, data, grad);
    if (N <= 60) cathplan::Hessian(model, data, hess);
    if (model.has_surface()) {
      VectorXd grad_h(N);
      (void)cathplan::ContactFunction(model, data);
      cathplan::ContactGradient(model, data, grad_h);
    }
  }
}

void Check(bool ok, const std::string& error, const cathplan::Model& model) {
  if (ok) {
    Exercise(model);
  } else if (error.empty()) {
    std::abort();  // a refusal that does not say why
  }
}

}  // namespace

// protobuf logs every string field with invalid UTF-8 that it parses: a flood here.
extern "C" int LLVMFuzzerInitialize(int*, char***) {
  google::protobuf::SetLogHandler([](google::protobuf::LogLevel, const char*, int, const std::string&) {});
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string bytes(reinterpret_cast<const char*>(data), size);
  {
    cathplan::v1::Model proto;
    cathplan::Model model;
    std::string error;
    Check(cathplan::ParseModelJson(bytes, &proto, &model, &error), error, model);
  }
  {
    cathplan::v1::Model proto;
    if (proto.ParseFromString(bytes)) {
      cathplan::Model model;
      std::string error;
      Check(cathplan::ModelFromProto(proto, &model, &error), error, model);
    }
  }
  return 0;
}
