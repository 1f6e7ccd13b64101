// The flags of `cathplan serve` (and of cathplan_test_server): one per ServerOptions field.
#pragma once

#include <CLI/CLI.hpp>

#include "server/server_options.h"

namespace cathplan::server {

inline void AddServeFlags(CLI::App* cmd, ServerOptions* o) {
  cmd->add_option("--listen", o->listen, "host:port to listen on (loopback unless told otherwise; port 0: any free port)")
      ->capture_default_str();
  cmd->add_option("--models", o->models_dir, "preload every *.json model in this directory (model_id: its content id and its file name)")
      ->check(CLI::ExistingDirectory);
  cmd->add_option("--port-file", o->port_file, "write the port listened on to this file once serving");
  cmd->add_option("--max-joints", o->max_joints, "most joints a model may have")->capture_default_str();
  cmd->add_option("--max-actuators", o->max_actuators, "most actuators a model may have")->capture_default_str();
  cmd->add_option("--max-forces", o->max_forces, "most point forces a model may have")->capture_default_str();
  cmd->add_option("--max-via-points", o->max_via_points, "most via points a plan request may have")->capture_default_str();
  cmd->add_option("--max-steps", o->max_steps, "most steps a plan may take")->capture_default_str();
  cmd->add_option("--max-batch", o->max_batch, "most current vectors in one EquilibriumBatch")->capture_default_str();
  cmd->add_option("--max-mesh-triangles", o->max_mesh_triangles, "most triangles a model's surface mesh may have")->capture_default_str();
  cmd->add_option("--max-contact-points", o->max_contact_points,
                  "most contact points a model's surface may have (tip: 1; body: joints x (1 + link_samples))")
      ->capture_default_str();
  cmd->add_option("--max-message-bytes", o->max_message_bytes, "largest message received or sent (bytes)")->capture_default_str();
  cmd->add_option("--max-models", o->max_models, "most models held (bundled and preloaded included)")->capture_default_str();
  cmd->add_option("--max-threads", o->max_threads, "gRPC thread quota: requests run in parallel on at most this many threads")->capture_default_str();
  cmd->add_option("--deadline", o->default_deadline_seconds, "longest a request may run (s), unless its client set an earlier deadline")->capture_default_str();
  cmd->add_option("--shutdown-grace", o->shutdown_grace_seconds, "on SIGINT/SIGTERM, how long in-flight requests may still run (s)")->capture_default_str();
  cmd->add_option("--plan-progress-every", o->plan_progress_every, "a PlanProgress update every this many plan steps")->capture_default_str();
  cmd->add_flag("!--quiet", o->log_requests, "no log line per request (refused ones included)");
  cmd->add_option("--tls-cert", o->tls_cert, "PEM certificate (chain) of the server: TLS only (SIGHUP re-reads it)")
      ->check(CLI::ExistingFile);
  cmd->add_option("--tls-key", o->tls_key, "PEM private key of --tls-cert (unencrypted)")->check(CLI::ExistingFile);
  cmd->add_option("--tls-client-ca", o->tls_client_ca, "PEM CA certificate(s): mutual TLS, clients must show a certificate it signed")
      ->check(CLI::ExistingFile);
  cmd->add_option("--token-file", o->token_file, "NAME ROLE TOKEN a line (ROLE: query or admin): every call needs "
                                                 "'authorization: Bearer TOKEN' (SIGHUP re-reads it)")
      ->check(CLI::ExistingFile);
  cmd->add_flag("--insecure", o->insecure, "serve a non-loopback address without TLS or tokens (warns at every start)");
  cmd->add_option("--token-max-in-flight", o->token_max_in_flight, "most requests (streams) one token may have in flight")
      ->capture_default_str();
  cmd->add_option("--token-max-models", o->token_max_models, "most models one token may put in the store")
      ->capture_default_str();
}

}  // namespace cathplan::server
