// The `Track` RPC (calibration.md § cathplan track, issue #13 item 3): the closed loop of
// `cathplan track` served over a bidirectional stream, so that a localiser outside the
// server (a scanner's tracking sequence, or a simulated plant in a client) can close it.
//
// One stream is one session. The first message (TrackOpen) names the nominal model (inline
// or held), the path and the controller's options; the server makes the nominal plan
// (tracking/controller.h TrackingController::Start, exactly as `cathplan track` does) and
// answers TrackStarted. Then, at every control step, the client sends the tip it measured
// and the server answers the currents to send (TrackCommand: TrackingController::Update).
// The options are TrackingOptions' (task_space: the task-space law of `cathplan track
// --task-space`, the same code). A settled session (TrackOpen.settle, `cathplan track
// --settle-oracle`) first runs the settle's steps as control steps (TrackCommand.phase): the
// positioning to via point 0 (Algorithm 1 on the plant model the client names, as
// RunTrack's settle simulates the operator, its currents sent one a step; or none when the
// client gives the currents it positioned the plant under), then `iterations` steps of
// TrackingController::Settle on fresh measurements, then the path from the plan's first
// path step (StartOnPath). The controller never reads the plant model.
//
// Thread model: gRPC's synchronous server, as every other RPC here: the session runs on
// the call's own thread from the first message to the last, and its state (the controller,
// its Newton workspace and KKT system, the model) lives on that thread's stack frame only,
// so nothing is shared between sessions but the model store (read-only) and the Ipopt
// fallback of the nominal re-solve (serialised by the solver library's own mutex, as for
// every request). A session ends, and its state is freed, when its handler returns: after
// the last step (`done`), after a command whose status is not OK, when the client
// half-closes, cancels or disconnects, at the deadline (the client's, or --deadline: the
// longest a session may live), or at a bad message (INVALID_ARGUMENT naming the field).
// Every session counts as one request in flight for its token (--token-max-in-flight)
// for as long as it is open.
#pragma once

#include <atomic>
#include <functional>
#include <memory>
#include <string>

#include <grpcpp/grpcpp.h>

#include "cathplan/v1/cathplan.grpc.pb.h"
#include "model/model.h"
#include "server/server_options.h"

namespace cathplan::server {

/// A session's receding horizon costs (horizon x currents)^2 memory and time a step: at most
/// this many unknowns (100 steps of 6 currents).
inline constexpr int kMaxTrackHorizonUnknowns = 600;
/// Projected-gradient iterations of one horizon solve at most.
inline constexpr int kMaxTrackHorizonIterations = 10000;

/// What the service's per-call machinery (service.cc, Call) lends the session.
struct TrackCall {
  std::function<grpc::Status(bool has_model, const v1::Model& model, const std::string& model_id,
                             std::shared_ptr<const Model>* out)>
      resolve_model;
  /// The client went away or the deadline passed.
  std::function<bool()> stopped;
  /// The status for a stopped call, naming what was running.
  std::function<grpc::Status(const std::string& what)> stopped_status;
};

/// Serves one Track stream to its end. `sessions`: the server's count of open sessions
/// (incremented while this one holds a controller). *result: the numerical status of the
/// last answer sent (for the request's log line), STATUS_UNSPECIFIED when none.
grpc::Status ServeTrack(const ServerOptions& options, const TrackCall& call,
                        grpc::ServerReaderWriterInterface<v1::TrackReply, v1::TrackRequest>* stream,
                        std::atomic<int>* sessions, v1::Status* result);

}  // namespace cathplan::server
