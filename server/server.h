// `cathplan serve`: the gRPC server of interfaces.md § Server.
//
// cathplan.v1.CatheterPlanner (service.h), the standard grpc.health.v1.Health service and
// server reflection, on gRPC's synchronous server: requests run in parallel on at most
// ServerOptions::max_threads threads (gRPC's thread quota; when every thread is busy a new
// request is answered RESOURCE_EXHAUSTED rather than queued without bound).
//
// Models held at start: every bundled model under its name (model_id "paper-catheter"
// always exists) and every *.json of ServerOptions::models_dir under its file name. A bad
// file is a start-up error that names it.
#pragma once

#include <memory>
#include <string>

#include "server/model_store.h"
#include "server/server_options.h"

namespace grpc {
class Server;
}

namespace cathplan::server {

class CatheterPlannerService;

class Server {
 public:
  /// Validates the options, loads the models, listens and serves (health: SERVING).
  /// Null with the reason in *error when any of that fails.
  static std::unique_ptr<Server> Start(const ServerOptions& options, std::string* error);

  ~Server();  // Shutdown()
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  /// The port listened on (the one picked for port 0), and "host:port" to connect to.
  int port() const { return port_; }
  const std::string& address() const { return address_; }
  ModelStore& models() { return *models_; }
  /// Requests running now.
  int in_flight() const;

  /// Graceful: health turns NOT_SERVING, new requests are refused, requests in flight
  /// finish (those still running after shutdown_grace_seconds are cancelled). Returns when
  /// every handler has returned. Idempotent.
  void Shutdown();

 private:
  Server() = default;

  ServerOptions options_;
  std::shared_ptr<ModelStore> models_;
  std::unique_ptr<CatheterPlannerService> service_;
  std::unique_ptr<grpc::Server> server_;
  int port_ = 0;
  std::string address_;
  bool shut_down_ = false;
};

/// Loads the models of `options` into `store` (bundled ones, then models_dir). False with
/// the file and the reason in *error.
bool LoadModels(const ServerOptions& options, ModelStore* store, std::string* error);

/// `cathplan serve`: serves until SIGINT or SIGTERM, then shuts down gracefully. Returns
/// the exit status: 0 after a graceful shutdown, 2 when it cannot start (bad options, a
/// bad model file, an address it cannot listen on), with the reason on stderr.
int RunServer(const ServerOptions& options);

}  // namespace cathplan::server
