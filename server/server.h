// `cathplan serve`: the gRPC server of interfaces.md § Server.
//
// cathplan.v1.CatheterPlanner (service.h), the standard grpc.health.v1.Health service and
// server reflection, on gRPC's synchronous server: requests run in parallel on at most
// ServerOptions::max_threads threads (gRPC's thread quota; when every thread is busy a new
// request is answered RESOURCE_EXHAUSTED rather than queued without bound).
//
// Security (interfaces.md § Security): TLS from ServerOptions::tls_cert / tls_key /
// tls_client_ca (tls.h), tokens and roles from token_file (access.h), checked on every call
// by a server interceptor. A non-loopback address without both is refused at start-up
// unless ServerOptions::insecure. Reload() (SIGHUP) re-reads the certificates and the
// tokens without touching the calls in progress.
//
// Models held at start: every bundled model under its name (model_id "paper-catheter"
// always exists) and every *.json of ServerOptions::models_dir under its file name. A bad
// file is a start-up error that names it.
#pragma once

#include <memory>
#include <string>

#include "server/access.h"
#include "server/model_store.h"
#include "server/server_options.h"
#include "server/tls.h"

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
  /// Track sessions open now (track_service.h).
  int track_sessions() const;
  /// The tokens and the roles; null without a token file.
  AccessControl* access() { return access_.get(); }
  /// The TLS files; null without TLS.
  TlsFiles* tls() { return tls_.get(); }

  /// Re-reads the TLS files and the token file (SIGHUP). Each that passes its checks is
  /// used from now on (by new handshakes, by new calls); each that does not leaves the one
  /// in use. *report: a line for each, what was loaded or why not. False when one failed.
  bool Reload(std::string* report);

  /// Graceful: health turns NOT_SERVING, new requests are refused, requests in flight
  /// finish (those still running after shutdown_grace_seconds are cancelled). Returns when
  /// every handler has returned. Idempotent.
  void Shutdown();

 private:
  Server() = default;

  ServerOptions options_;
  std::shared_ptr<ModelStore> models_;
  // Before server_: they outlive it.
  std::unique_ptr<TlsFiles> tls_;
  std::shared_ptr<AccessControl> access_;
  std::unique_ptr<CatheterPlannerService> service_;
  std::unique_ptr<grpc::Server> server_;
  int port_ = 0;
  std::string address_;
  bool shut_down_ = false;
};

/// Loads the models of `options` into `store` (bundled ones, then models_dir). False with
/// the file and the reason in *error.
bool LoadModels(const ServerOptions& options, ModelStore* store, std::string* error);

/// `cathplan serve`: serves until SIGINT or SIGTERM, then shuts down gracefully; SIGHUP
/// calls Reload(). Returns the exit status: 0 after a graceful shutdown, 2 when it cannot
/// start (bad options, a bad model, TLS or token file, an address it cannot listen on, a
/// non-loopback address without TLS and tokens), with the reason on stderr.
int RunServer(const ServerOptions& options);

}  // namespace cathplan::server
