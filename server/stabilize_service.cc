#include "server/stabilize_service.h"

#include <algorithm>
#include <cmath>

#include "planner/replay.h"
#include "planner/stabilize.h"
#include "solver/proto_conversions.h"

namespace cathplan::server {

grpc::Status ServeStabilize(const ServerOptions& options, const StabilizeCall& call,
                            const v1::StabilizeRequest& request, v1::StabilizeResponse* response) {
  (void)options;
  std::shared_ptr<const Model> model;
  grpc::Status s = call.resolve_model(request.has_model(), request.model(), request.model_id(), &model);
  if (!s.ok()) return s;
  // Every bad field, named together.
  std::vector<std::string> bad;
  if (!v1::Solver_IsValid(request.solver())) bad.push_back("solver is not a Solver value");
  if (!std::isfinite(request.max_current()) || request.max_current() < 0.0) {
    bad.push_back("max_current must be >= 0 (A; 0: unbounded)");
  }
  if (request.max_iterations() > kMaxStabilizeIterations) {
    bad.push_back("max_iterations must be at most " + std::to_string(kMaxStabilizeIterations));
  }
  if (!std::isfinite(request.max_flow_speed()) || request.max_flow_speed() < 0.0 ||
      request.max_flow_speed() > kMaxStabilizeFlowSpeed) {
    bad.push_back("max_flow_speed must be in [0, " + std::to_string(kMaxStabilizeFlowSpeed) + "] m/s (0: 5)");
  }
  if (!std::isfinite(request.flow_diameter()) || request.flow_diameter() < 0.0) {
    bad.push_back("flow_diameter must be >= 0 (m)");
  }
  EquilibriumResult previous;
  std::string why;
  if (request.has_previous() && !ResultFromProto(*model, request.previous(), &previous, &why)) {
    bad.push_back("previous: " + why);
  }
  VectorXd u0;
  StabilizeOptions o;
  if (!StabilizeInputFromProto(*model, request, &u0, &o, &why)) {
    // The library's findings, less those about a field named above already.
    for (size_t at = 0; at != std::string::npos;) {
      const size_t end = why.find("; ", at);
      const std::string one = why.substr(at, end == std::string::npos ? std::string::npos : end - at);
      const std::string field = one.substr(0, one.find(' '));
      const bool named = std::any_of(bad.begin(), bad.end(), [&](const std::string& b) {
        return b.compare(0, field.size() + 1, field + " ") == 0;
      });
      if (!named) bad.push_back(one);
      at = end == std::string::npos ? end : end + 2;
    }
  }
  if (!bad.empty()) {
    std::string all = bad[0];
    for (size_t i = 1; i < bad.size(); ++i) all += "; " + bad[i];
    return {grpc::StatusCode::INVALID_ARGUMENT, all};
  }
  o.sequence.equilibrium.max_seconds = std::min(o.sequence.equilibrium.max_seconds, std::max(call.seconds_left(), 1e-3));
  o.cancel = call.cancel;
  const StabilizeResult r = Stabilize(*model, u0, request.has_previous() ? &previous : nullptr, o);
  if (call.stopped()) return call.stopped_status("the stabilization");
  if (r.status == Status::kInvalidRequest) return {grpc::StatusCode::INVALID_ARGUMENT, r.message};
  ToProto(*model, r, response);
  return grpc::Status::OK;
}

}  // namespace cathplan::server
