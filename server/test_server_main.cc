// cathplan_test_server: `cathplan serve` as a program of its own, for the end-to-end tests
// (the Python client's among them) and the load benchmark.
//
//   cathplan_test_server --listen 127.0.0.1:0 --port-file PORT [every flag of cathplan serve]
#include <iostream>

#include <CLI/CLI.hpp>

#include "server/serve_flags.h"
#include "server/server.h"

int main(int argc, char** argv) {
  CLI::App app{"cathplan_test_server: the gRPC service cathplan.v1.CatheterPlanner"};
  cathplan::server::ServerOptions options;
  cathplan::server::AddServeFlags(&app, &options);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::cerr << "cathplan_test_server: " << e.what() << "\n";
    return 2;
  }
  return cathplan::server::RunServer(options);
}
