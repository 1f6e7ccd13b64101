// The `Stabilize` RPC (README § Contact stability): `cathplan stabilize` served. A unary
// call: the model (inline or held), the start currents, optionally the previous answer whose
// contact state continues, the current limit and the survivable-flow search; the answer is
// the StabilizeResponse the command prints. Every bad field is named in one INVALID_ARGUMENT.
#pragma once

#include <atomic>
#include <functional>
#include <memory>
#include <string>

#include <grpcpp/grpcpp.h>

#include "cathplan/v1/cathplan.pb.h"
#include "model/model.h"
#include "server/server_options.h"

namespace cathplan::server {

/// Gauss-Newton iterations one request may ask for at most.
inline constexpr uint32_t kMaxStabilizeIterations = 200;
/// The survivable-flow search's ceiling at most (m/s).
inline constexpr double kMaxStabilizeFlowSpeed = 100.0;

/// What the service's per-call machinery (service.cc, Call) lends the handler.
struct StabilizeCall {
  std::function<grpc::Status(bool has_model, const v1::Model& model, const std::string& model_id,
                             std::shared_ptr<const Model>* out)>
      resolve_model;
  std::function<double()> seconds_left;
  const std::atomic<bool>* cancel = nullptr;
  std::function<bool()> stopped;
  std::function<grpc::Status(const std::string& what)> stopped_status;
};

grpc::Status ServeStabilize(const ServerOptions& options, const StabilizeCall& call,
                            const v1::StabilizeRequest& request, v1::StabilizeResponse* response);

}  // namespace cathplan::server
