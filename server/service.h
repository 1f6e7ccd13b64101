// cathplan.v1.CatheterPlanner on gRPC's synchronous API: each request runs on one of the
// server's threads (bounded by the thread quota, server.h), start to finish.
//
// The handlers are thin: resolve the model (inline or held), check the request against
// the limits, call the same library functions as the command line with the same options
// (so that the answers are the command line's), and map the outcome:
//   bad input (a field, a limit)          -> INVALID_ARGUMENT naming the field
//   unknown model_id                      -> NOT_FOUND
//   models held, answer over the limit    -> RESOURCE_EXHAUSTED
//   deadline passed / client cancelled    -> DEADLINE_EXCEEDED / CANCELLED
//   a numerical outcome (not converged, unstable, unreachable): an OK RPC whose message
//   carries the status.
// Access (access.h): with a token file, each handler's body runs through Call::Run, which
// runs it only for a call that the access interceptor admitted (and answers its refusal
// otherwise); PutModel counts the models each token put. A new handler must do the same.
// The Ipopt fallback is serialised by the solver library's own mutex; the Newton path and
// everything else run in parallel.
#pragma once

#include <atomic>
#include <memory>
#include <set>
#include <string>

#include "cathplan/v1/cathplan.grpc.pb.h"
#include "server/access.h"
#include "server/model_store.h"
#include "server/server_options.h"

namespace cathplan::server {

class CatheterPlannerService final : public v1::CatheterPlanner::Service {
 public:
  /// `access`: null without a token file (every call admitted).
  CatheterPlannerService(const ServerOptions& options, std::shared_ptr<ModelStore> models,
                         std::shared_ptr<AccessControl> access = nullptr);
  ~CatheterPlannerService() override;

  grpc::Status Equilibrium(grpc::ServerContext* context, const v1::EquilibriumRequest* request,
                           v1::Equilibrium* response) override;
  grpc::Status Jacobian(grpc::ServerContext* context, const v1::JacobianRequest* request,
                        v1::Jacobians* response) override;
  grpc::Status Plan(grpc::ServerContext* context, const v1::PlanRequest* request,
                    grpc::ServerWriter<v1::PlanUpdate>* writer) override;
  grpc::Status PutModel(grpc::ServerContext* context, const v1::PutModelRequest* request,
                        v1::PutModelResponse* response) override;
  grpc::Status GetModel(grpc::ServerContext* context, const v1::GetModelRequest* request,
                        v1::Model* response) override;
  grpc::Status EquilibriumBatch(grpc::ServerContext* context,
                                const v1::EquilibriumBatchRequest* request,
                                v1::EquilibriumBatch* response) override;
  grpc::Status Calibrate(grpc::ServerContext* context, const v1::CalibrateRequest* request,
                         v1::CalibrateResponse* response) override;
  /// D-optimal current vectors for a calibration (server/design_experiment.h), as
  /// `cathplan design-experiment`.
  grpc::Status DesignExperiment(grpc::ServerContext* context, const v1::DesignExperimentRequest* request,
                                v1::DesignExperimentResponse* response) override;
  /// A plan's currents executed in order on a model (planner/replay.h), as `cathplan replay`.
  grpc::Status Replay(grpc::ServerContext* context, const v1::ReplayRequest* request,
                      v1::Plan* response) override;

  /// Contact stability (stabilize_service.h), as `cathplan stabilize`.
  grpc::Status Stabilize(grpc::ServerContext* context, const v1::StabilizeRequest* request,
                         v1::StabilizeResponse* response) override;

  /// The closed loop served (track_service.h): one session a stream.
  grpc::Status Track(grpc::ServerContext* context,
                     grpc::ServerReaderWriter<v1::TrackReply, v1::TrackRequest>* stream) override;

  /// Requests running now.
  int in_flight() const;
  /// Track sessions open now (each holds a controller's state).
  int track_sessions() const { return track_sessions_.load(); }

  /// The full names of the methods whose handler decides on access itself (Call::Run), so
  /// that the access interceptor can leave them alone. A handler not listed still works:
  /// it takes the interceptor's decision.
  static std::set<std::string> CheckedByHandler();

 private:
  class Call;
  class Watchdog;

  const ServerOptions options_;
  const std::shared_ptr<ModelStore> models_;
  const std::shared_ptr<AccessControl> access_;
  std::unique_ptr<Watchdog> watchdog_;
  std::atomic<int> track_sessions_{0};
};

}  // namespace cathplan::server
