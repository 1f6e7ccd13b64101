// The connection flags of the C++ programs that talk to a server (the example client,
// cathplan_load): --tls-ca, --tls-cert, --tls-key, --tls, --tls-server-name, --token-file
// (or $CATHPLAN_TOKEN), as the Python command line has them.
#pragma once

#include <string>

#include <CLI/CLI.hpp>

#include "clients/cpp/client.h"

namespace cathplan::client {

struct ConnectFlags {
  ConnectOptions options;
  std::string token_file;

  /// Reads the token (token_file, else $CATHPLAN_TOKEN) into options.token.
  bool Resolve(std::string* error) { return ResolveToken(token_file, &options.token, error); }
};

inline void AddConnectFlags(CLI::App* app, ConnectFlags* f) {
  app->add_option("--tls-ca", f->options.tls_ca, "TLS: PEM CA certificate(s) that signed the server's certificate")
      ->check(CLI::ExistingFile);
  app->add_option("--tls-cert", f->options.tls_cert, "mutual TLS: this client's PEM certificate")
      ->check(CLI::ExistingFile);
  app->add_option("--tls-key", f->options.tls_key, "mutual TLS: this client's PEM private key")
      ->check(CLI::ExistingFile);
  app->add_flag("--tls", f->options.tls, "TLS, the server's certificate checked against the system's CAs");
  app->add_option("--tls-server-name", f->options.tls_server_name,
                  "the name the server's certificate must carry, when not the host of --server");
  app->add_option("--token-file", f->token_file,
                  std::string("a file holding this client's token alone (default: $") + kTokenEnvironment + ")")
      ->check(CLI::ExistingFile);
}

}  // namespace cathplan::client
