// A small C++ client of cathplan.v1.CatheterPlanner (interfaces.md § Server): one method a
// RPC over the generated stub, with the model inline or by id, a deadline, and the
// streaming Plan as a call that reports progress and returns the final Plan.
//
//   auto client = cathplan::client::Client::Connect("127.0.0.1:50051");
//   std::string id;
//   client->PutModel(model_proto, &id);
//   cathplan::v1::Equilibrium eq;
//   grpc::Status s = client->Equilibrium(cathplan::client::ModelRef::Id(id), {0.3, 0, 0, 0.3, 0, 0}, &eq);
//
// A grpc::Status that is not OK is an RPC error (bad input, unknown model id, a limit, the
// deadline); a numerical outcome is the answer's own status field. Thread-safe: one Client
// may serve many threads.
#pragma once

#include <chrono>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include <grpcpp/grpcpp.h>

#include "cathplan/v1/cathplan.grpc.pb.h"

namespace cathplan::client {

/// The server's default message limit (ServerOptions::max_message_bytes).
inline constexpr int kDefaultMaxMessageBytes = 16 << 20;

/// A model sent with the request, or the id of one the server holds (PutModel's answer,
/// or a bundled name such as "paper-catheter").
class ModelRef {
 public:
  static ModelRef Inline(v1::Model model);
  static ModelRef Id(std::string model_id);

  /// Sets request->model or request->model_id.
  template <typename Request>
  void SetOn(Request* request) const {
    if (inline_) {
      *request->mutable_model() = model_;
    } else {
      request->set_model_id(id_);
    }
  }

 private:
  bool inline_ = false;
  v1::Model model_;
  std::string id_;
};

struct CallOptions {
  /// The call's deadline from now; zero: none (the server applies its own).
  std::chrono::milliseconds timeout{0};
};

class Client {
 public:
  explicit Client(std::shared_ptr<grpc::Channel> channel);

  /// An insecure channel to `target` ("host:port") that accepts answers up to
  /// max_message_bytes.
  static std::unique_ptr<Client> Connect(const std::string& target,
                                         int max_message_bytes = kDefaultMaxMessageBytes);

  /// Waits until the channel is connected; false when the timeout passes first.
  bool WaitForConnected(std::chrono::milliseconds timeout);

  grpc::Status Equilibrium(const v1::EquilibriumRequest& request, v1::Equilibrium* out,
                           const CallOptions& options = {});
  /// Currents empty: all zero.
  grpc::Status Equilibrium(const ModelRef& model, const std::vector<double>& currents,
                           v1::Equilibrium* out, const CallOptions& options = {});

  grpc::Status Jacobian(const v1::JacobianRequest& request, v1::Jacobians* out,
                        const CallOptions& options = {});
  grpc::Status Jacobian(const ModelRef& model, const std::vector<double>& currents,
                        v1::Jacobians* out, const CallOptions& options = {});

  /// Called for every PlanProgress update; return false to cancel the plan (the call then
  /// returns CANCELLED).
  using ProgressCallback = std::function<bool(const v1::PlanProgress&)>;
  /// The streaming Plan: progress updates to `progress`, the final Plan into *out.
  grpc::Status Plan(const v1::PlanRequest& request, v1::Plan* out,
                    const ProgressCallback& progress = {}, const CallOptions& options = {});

  grpc::Status PutModel(const v1::Model& model, std::string* model_id,
                        const CallOptions& options = {});
  grpc::Status GetModel(const std::string& model_id, v1::Model* out,
                        const CallOptions& options = {});

  grpc::Status EquilibriumBatch(const v1::EquilibriumBatchRequest& request,
                                v1::EquilibriumBatch* out, const CallOptions& options = {});

  /// grpc.health.v1.Health/Check of `service` ("" for the whole server): *serving is true
  /// for SERVING, false for anything else.
  grpc::Status Health(const std::string& service, bool* serving, const CallOptions& options = {});

  v1::CatheterPlanner::Stub& stub() { return *stub_; }

 private:
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::CatheterPlanner::Stub> stub_;
};

}  // namespace cathplan::client
