#include "clients/cpp/client.h"

#include <cstdlib>
#include <fstream>
#include <sstream>

#include "grpc/health/v1/health.grpc.pb.h"

namespace cathplan::client {
namespace {

bool ReadFile(const std::string& flag, const std::string& path, std::string* text, std::string* error) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  if (!in) {
    *error = flag + " " + path + ": cannot read the file";
    return false;
  }
  *text = s.str();
  return true;
}

template <typename Request>
Request WithCurrents(const ModelRef& model, const std::vector<double>& currents) {
  Request request;
  model.SetOn(&request);
  for (double u : currents) request.add_currents(u);
  return request;
}

}  // namespace

ModelRef ModelRef::Inline(v1::Model model) {
  ModelRef ref;
  ref.inline_ = true;
  ref.model_ = std::move(model);
  return ref;
}

ModelRef ModelRef::Id(std::string model_id) {
  ModelRef ref;
  ref.id_ = std::move(model_id);
  return ref;
}

bool ReadTokenFile(const std::string& path, std::string* token, std::string* error) {
  std::string text;
  if (!ReadFile("--token-file", path, &text, error)) return false;
  std::istringstream in(text);
  std::string line;
  token->clear();
  int line_no = 0, found_at = 0;
  while (std::getline(in, line)) {
    ++line_no;
    const size_t hash = line.find('#');
    if (hash != std::string::npos) line.erase(hash);
    const size_t b = line.find_first_not_of(" \t\r");
    if (b == std::string::npos) continue;
    const size_t e = line.find_last_not_of(" \t\r");
    const std::string value = line.substr(b, e - b + 1);
    const std::string where = "--token-file " + path + " line " + std::to_string(line_no);
    if (value.find_first_of(" \t") != std::string::npos) {
      *error = where + ": a client's token file holds the token alone (not the server's NAME ROLE TOKEN)";
      return false;
    }
    if (found_at) {
      *error = where + ": a second token (the first is on line " + std::to_string(found_at) + ")";
      return false;
    }
    *token = value;
    found_at = line_no;
  }
  if (!found_at) {
    *error = "--token-file " + path + ": no token in the file";
    return false;
  }
  return true;
}

bool ResolveToken(const std::string& token_file, std::string* token, std::string* error) {
  if (!token_file.empty()) return ReadTokenFile(token_file, token, error);
  const char* env = std::getenv(kTokenEnvironment);
  *token = env ? env : "";
  return true;
}

Client::Client(std::shared_ptr<grpc::Channel> channel, std::string token)
    : channel_(std::move(channel)), authorization_(token.empty() ? std::string() : "Bearer " + token),
      stub_(v1::CatheterPlanner::NewStub(channel_)) {}

std::unique_ptr<Client> Client::Connect(const std::string& target, int max_message_bytes) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(max_message_bytes);
  args.SetMaxSendMessageSize(max_message_bytes);
  return std::make_unique<Client>(grpc::CreateCustomChannel(target, grpc::InsecureChannelCredentials(), args));
}

bool Client::ChannelSetup(const ConnectOptions& options, std::shared_ptr<grpc::ChannelCredentials>* credentials,
                          grpc::ChannelArguments* args, std::string* error) {
  args->SetMaxReceiveMessageSize(options.max_message_bytes);
  args->SetMaxSendMessageSize(options.max_message_bytes);
  if (!options.uses_tls()) {
    *credentials = grpc::InsecureChannelCredentials();
    return true;
  }
  if (options.tls_cert.empty() != options.tls_key.empty()) {
    *error = options.tls_cert.empty() ? "--tls-key needs --tls-cert" : "--tls-cert needs --tls-key";
    return false;
  }
  grpc::SslCredentialsOptions ssl;
  if (!options.tls_ca.empty() && !ReadFile("--tls-ca", options.tls_ca, &ssl.pem_root_certs, error)) return false;
  if (!options.tls_cert.empty() && (!ReadFile("--tls-cert", options.tls_cert, &ssl.pem_cert_chain, error) ||
                                    !ReadFile("--tls-key", options.tls_key, &ssl.pem_private_key, error))) {
    return false;
  }
  if (!options.tls_server_name.empty()) args->SetSslTargetNameOverride(options.tls_server_name);
  *credentials = grpc::SslCredentials(ssl);
  return true;
}

std::unique_ptr<Client> Client::Connect(const std::string& target, const ConnectOptions& options,
                                        std::string* error) {
  std::shared_ptr<grpc::ChannelCredentials> credentials;
  grpc::ChannelArguments args;
  if (!ChannelSetup(options, &credentials, &args, error)) return nullptr;
  return std::make_unique<Client>(grpc::CreateCustomChannel(target, credentials, args), options.token);
}

void Client::Configure(grpc::ClientContext* context, const CallOptions& options) const {
  if (options.timeout.count() > 0) context->set_deadline(std::chrono::system_clock::now() + options.timeout);
  if (!authorization_.empty()) context->AddMetadata("authorization", authorization_);
}

bool Client::WaitForConnected(std::chrono::milliseconds timeout) {
  return channel_->WaitForConnected(std::chrono::system_clock::now() + timeout);
}

grpc::Status Client::Equilibrium(const v1::EquilibriumRequest& request, v1::Equilibrium* out,
                                 const CallOptions& options) {
  grpc::ClientContext context;
  Configure(&context, options);
  return stub_->Equilibrium(&context, request, out);
}

grpc::Status Client::Equilibrium(const ModelRef& model, const std::vector<double>& currents,
                                 v1::Equilibrium* out, const CallOptions& options) {
  return Equilibrium(WithCurrents<v1::EquilibriumRequest>(model, currents), out, options);
}

grpc::Status Client::Jacobian(const v1::JacobianRequest& request, v1::Jacobians* out,
                              const CallOptions& options) {
  grpc::ClientContext context;
  Configure(&context, options);
  return stub_->Jacobian(&context, request, out);
}

grpc::Status Client::Jacobian(const ModelRef& model, const std::vector<double>& currents,
                              v1::Jacobians* out, const CallOptions& options) {
  return Jacobian(WithCurrents<v1::JacobianRequest>(model, currents), out, options);
}

grpc::Status Client::Plan(const v1::PlanRequest& request, v1::Plan* out,
                          const ProgressCallback& progress, const CallOptions& options) {
  grpc::ClientContext context;
  Configure(&context, options);
  std::unique_ptr<grpc::ClientReader<v1::PlanUpdate>> reader = stub_->Plan(&context, request);
  v1::PlanUpdate update;
  bool have_result = false, cancelled = false;
  while (reader->Read(&update)) {
    if (update.has_progress()) {
      if (progress && !cancelled && !progress(update.progress())) {
        context.TryCancel();
        cancelled = true;
      }
    } else if (update.has_result()) {
      out->Swap(update.mutable_result());
      have_result = true;
    }
  }
  grpc::Status status = reader->Finish();
  if (cancelled) return {grpc::StatusCode::CANCELLED, "the plan was cancelled by its progress callback"};
  if (status.ok() && !have_result) return {grpc::StatusCode::INTERNAL, "the Plan stream ended without a result"};
  return status;
}

grpc::Status Client::PutModel(const v1::Model& model, std::string* model_id, const CallOptions& options) {
  grpc::ClientContext context;
  Configure(&context, options);
  v1::PutModelRequest request;
  *request.mutable_model() = model;
  v1::PutModelResponse response;
  grpc::Status status = stub_->PutModel(&context, request, &response);
  if (status.ok()) *model_id = response.model_id();
  return status;
}

grpc::Status Client::GetModel(const std::string& model_id, v1::Model* out, const CallOptions& options) {
  grpc::ClientContext context;
  Configure(&context, options);
  v1::GetModelRequest request;
  request.set_model_id(model_id);
  return stub_->GetModel(&context, request, out);
}

grpc::Status Client::EquilibriumBatch(const v1::EquilibriumBatchRequest& request,
                                      v1::EquilibriumBatch* out, const CallOptions& options) {
  grpc::ClientContext context;
  Configure(&context, options);
  return stub_->EquilibriumBatch(&context, request, out);
}

grpc::Status Client::Calibrate(const v1::CalibrateRequest& request, v1::CalibrateResponse* out,
                               const CallOptions& options) {
  grpc::ClientContext context;
  Configure(&context, options);
  return stub_->Calibrate(&context, request, out);
}

grpc::Status Client::DesignExperiment(const v1::DesignExperimentRequest& request,
                                      v1::DesignExperimentResponse* out, const CallOptions& options) {
  grpc::ClientContext context;
  Configure(&context, options);
  return stub_->DesignExperiment(&context, request, out);
}

grpc::Status Client::Replay(const v1::ReplayRequest& request, v1::Plan* out,
                            const CallOptions& options) {
  grpc::ClientContext context;
  Configure(&context, options);
  return stub_->Replay(&context, request, out);
}

grpc::Status Client::Replay(const ModelRef& model, const v1::Plan& plan, v1::Plan* out,
                            const CallOptions& options) {
  v1::ReplayRequest request;
  model.SetOn(&request);
  *request.mutable_plan() = plan;
  return Replay(request, out, options);
}

grpc::Status Client::Stabilize(const v1::StabilizeRequest& request, v1::StabilizeResponse* out,
                               const CallOptions& options) {
  grpc::ClientContext context;
  Configure(&context, options);
  return stub_->Stabilize(&context, request, out);
}

grpc::Status Client::EquilibriumAfter(const ModelRef& model, const std::vector<double>& currents,
                                      const v1::Equilibrium& previous, v1::Equilibrium* out,
                                      const CallOptions& options) {
  v1::EquilibriumRequest request = WithCurrents<v1::EquilibriumRequest>(model, currents);
  *request.mutable_previous() = previous;
  return Equilibrium(request, out, options);
}

grpc::Status Client::Health(const std::string& service, bool* serving, const CallOptions& options) {
  grpc::ClientContext context;
  Configure(&context, options);
  grpc::health::v1::HealthCheckRequest request;
  request.set_service(service);
  grpc::health::v1::HealthCheckResponse response;
  grpc::Status status = grpc::health::v1::Health::NewStub(channel_)->Check(&context, request, &response);
  *serving = status.ok() && response.status() == grpc::health::v1::HealthCheckResponse::SERVING;
  return status;
}

}  // namespace cathplan::client
