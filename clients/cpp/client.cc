#include "clients/cpp/client.h"

#include "grpc/health/v1/health.grpc.pb.h"

namespace cathplan::client {
namespace {

void Configure(grpc::ClientContext* context, const CallOptions& options) {
  if (options.timeout.count() > 0) context->set_deadline(std::chrono::system_clock::now() + options.timeout);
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

Client::Client(std::shared_ptr<grpc::Channel> channel)
    : channel_(std::move(channel)), stub_(v1::CatheterPlanner::NewStub(channel_)) {}

std::unique_ptr<Client> Client::Connect(const std::string& target, int max_message_bytes) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(max_message_bytes);
  args.SetMaxSendMessageSize(max_message_bytes);
  return std::make_unique<Client>(grpc::CreateCustomChannel(target, grpc::InsecureChannelCredentials(), args));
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
