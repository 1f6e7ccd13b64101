// What `cathplan serve` listens on and what one request may cost (interfaces.md § Server).
//
// Every limit has a safe default and a flag (serve_flags.h). A request over a per-request
// limit (joints, actuators, forces, via points, steps, batch size) is answered
// INVALID_ARGUMENT: retrying it cannot help. Running out of a server-wide resource (models
// held, worker threads, the message size that gRPC enforces) is RESOURCE_EXHAUSTED.
#pragma once

#include <functional>
#include <string>

#include "cathplan/v1/cathplan.pb.h"

namespace cathplan::server {

struct ServerOptions {
  /// host:port. Loopback unless told otherwise; port 0 picks a free port.
  std::string listen = "127.0.0.1:50051";
  /// Every *.json there is preloaded at start-up, under its content id and its file name
  /// without .json (`DIR/rod.json` -> model_id "rod"). Empty: none.
  std::string models_dir;
  /// Once serving, the port listened on is written to this file (for port 0). Empty: none.
  std::string port_file;

  // Per request.
  int max_joints = 200;
  int max_actuators = 16;
  int max_forces = 1000;
  int max_via_points = 10000;
  int max_steps = 20000;           // PlanRequest.max_steps; 0 there reads as min(5000, this)
  int max_batch = 10000;           // EquilibriumBatchRequest.currents
  /// Triangles of a surface mesh (inline in a request, or a preloaded model's file): a mesh
  /// is rebuilt as a smooth surface every time a model is validated (README § Meshes).
  int max_mesh_triangles = 20000;
  int max_message_bytes = 16 << 20;  // received and sent, each message

  // Server-wide.
  int max_models = 1000;           // models held, bundled and preloaded ones included
  int max_threads = 16;            // gRPC's thread quota for the synchronous server
  /// The deadline of a request whose client set none, or a later one (s): the longest
  /// any one request may run.
  double default_deadline_seconds = 60.0;
  /// Graceful shutdown: how long in-flight requests may still run before they are
  /// cancelled (s).
  double shutdown_grace_seconds = 30.0;
  /// A PlanProgress update every this many plan steps (the final Plan always follows).
  int plan_progress_every = 10;
  /// One line per request on stderr: method, request bytes, status, milliseconds.
  bool log_requests = true;

  /// Tests only: called on the handler's thread at every step of a plan, before the
  /// cancellation check (to make a plan long on purpose). Empty in production.
  std::function<void(int step)> plan_step_hook;

  /// False with the option named in *why when an option is out of range.
  bool IsValid(std::string* why) const;
};

/// Whether `listen` names a loopback host (127.x.x.x, localhost, [::1]).
bool IsLoopback(const std::string& listen);

/// Empty when `model` is within the per-request limits; otherwise which count is over
/// which limit, the count named `field`.joints (.links, .actuators, .forces,
/// .surface.mesh.faces, .surface.mesh.vertices).
std::string ModelLimitError(const ServerOptions& options, const v1::Model& model,
                            const std::string& field);

}  // namespace cathplan::server
