// cathplan_client_example: puts a model on a running server and asks for an equilibrium.
//
//   cathplan_client_example [--server 127.0.0.1:50051] MODEL.json|paper-catheter [--currents=u1,...]
//       [--tls-ca CA.pem [--tls-cert ME.pem --tls-key ME.key]] [--token-file TOKEN]
//
// PutModel needs an admin token on a server with a token file.
// Prints the model's id on stderr and the Equilibrium as JSON on stdout, as
// `cathplan equilibrium` does.
#include <iostream>

#include <CLI/CLI.hpp>

#include "clients/cpp/client.h"
#include "clients/cpp/connect_flags.h"
#include "model/model_io.h"
#include "proto/json.h"

int main(int argc, char** argv) {
  CLI::App app{"cathplan_client_example: PutModel, then Equilibrium, against a cathplan server"};
  std::string server = "127.0.0.1:50051", model_arg;
  std::vector<double> currents;
  app.add_option("--server", server, "host:port of the server")->capture_default_str();
  app.add_option("model", model_arg, "model file (JSON) or bundled model name (paper-catheter)")->required();
  app.add_option("--currents", currents, "coil currents u (A), comma-separated")->delimiter(',');
  cathplan::client::ConnectFlags connect;
  cathplan::client::AddConnectFlags(&app, &connect);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);
    std::cerr << "cathplan_client_example: " << e.what() << "\n";
    return 2;
  }

  cathplan::v1::Model proto;
  cathplan::Model model;
  std::string error;
  if (!cathplan::LoadModel(model_arg, &proto, &model, &error)) {
    std::cerr << "cathplan_client_example: " << error << "\n";
    return 2;
  }
  std::unique_ptr<cathplan::client::Client> client;
  if (connect.Resolve(&error)) client = cathplan::client::Client::Connect(server, connect.options, &error);
  if (!client) {
    std::cerr << "cathplan_client_example: " << error << "\n";
    return 2;
  }
  const cathplan::client::CallOptions options{std::chrono::seconds(10)};
  std::string id;
  grpc::Status status = client->PutModel(proto, &id, options);
  if (!status.ok()) {
    std::cerr << "cathplan_client_example: PutModel: " << status.error_message() << "\n";
    return 2;
  }
  std::cerr << "cathplan_client_example: " << model_arg << " is model_id " << id << "\n";
  cathplan::v1::Equilibrium eq;
  status = client->Equilibrium(cathplan::client::ModelRef::Id(id), currents, &eq, options);
  if (!status.ok()) {
    std::cerr << "cathplan_client_example: Equilibrium: " << status.error_message() << "\n";
    return 2;
  }
  std::cout << cathplan::proto::PrintJson(eq) << std::endl;
  return eq.status() == cathplan::v1::STATUS_OK ? 0 : 1;
}
