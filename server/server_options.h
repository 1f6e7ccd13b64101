// What `cathplan serve` listens on and what one request may cost (interfaces.md § Server).
//
// Every limit has a safe default and a flag (serve_flags.h). A request over a per-request
// limit (joints, actuators, forces, via points, steps, batch size) is answered
// INVALID_ARGUMENT: retrying it cannot help. Running out of a server-wide resource (models
// held, worker threads, the message size that gRPC enforces) is RESOURCE_EXHAUSTED.
#pragma once

#include <functional>
#include <string>
#include <vector>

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
  int max_contact_points = 2000;   // the surface's contact points: 1 (tip), or n (1 + link_samples) (body)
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
  /// One line per request on stderr: method, request bytes, status, milliseconds (and
  /// the token's name); a call the access check refused: method, status, peer, token name.
  bool log_requests = true;

  // Security (interfaces.md § Security; access.h, tls.h).
  /// PEM files: the server's certificate (chain) and key; both or neither. With them the
  /// server speaks TLS only. SIGHUP re-reads them.
  std::string tls_cert, tls_key;
  /// PEM file of the CA(s) whose client certificates are accepted: mutual TLS (a client
  /// without one is refused in the handshake). Needs tls_cert.
  std::string tls_client_ca;
  /// `NAME ROLE TOKEN` a line (access.h). With it every call needs a token
  /// (`authorization: Bearer TOKEN`), except health Check. SIGHUP re-reads it.
  std::string token_file;
  /// Serve a non-loopback address without TLS or without tokens (with a warning at every
  /// start). Without it such a start is refused.
  bool insecure = false;
  /// Per token: requests in flight (streams open) and models put in the store.
  int token_max_in_flight = 8;
  int token_max_models = 100;
  /// Tests only: full method names left out of the method table (access.h), to show that
  /// what is not in the table is refused.
  std::vector<std::string> unlisted_methods;
  /// Benchmarks only (cathplan_load --security ...-interceptor): every call checked by the
  /// access interceptor, as before the planner's handlers checked their own (access.h), to
  /// measure what the interceptor costs.
  bool access_by_interceptor = false;

  /// Tests only: called on the handler's thread at every step of a plan, before the
  /// cancellation check (to make a plan long on purpose). Empty in production.
  std::function<void(int step)> plan_step_hook;

  /// False with the option named in *why when an option is out of range.
  bool IsValid(std::string* why) const;
};

/// Whether `listen` names a loopback host (127.x.x.x, localhost, [::1]) or a Unix socket.
bool IsLoopback(const std::string& listen);

/// What a non-loopback address lacks to be served: "" when it is loopback or has both TLS
/// (tls_cert and tls_key) and tokens (token_file); otherwise "TLS (--tls-cert, --tls-key)",
/// "tokens (--token-file)" or both, joined by " and ".
std::string MissingSecurity(const ServerOptions& options);

/// Empty when `model` is within the per-request limits; otherwise which count is over
/// which limit, the count named `field`.joints (.links, .actuators, .forces,
/// .surface.mesh.faces, .surface.mesh.vertices).
std::string ModelLimitError(const ServerOptions& options, const v1::Model& model,
                            const std::string& field);

}  // namespace cathplan::server
