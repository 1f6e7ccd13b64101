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
// Beyond loopback (interfaces.md § Security): Connect(target, ConnectOptions) with TLS (the
// server's CA, and a client certificate for mutual TLS) and a token, sent as
// `authorization: Bearer TOKEN` on every call:
//
//   cathplan::client::ConnectOptions o;
//   o.tls_ca = "ca.pem"; o.tls_cert = "me.pem"; o.tls_key = "me.key";
//   std::string error;
//   if (!cathplan::client::ReadTokenFile("planner.token", &o.token, &error)) ...
//   auto client = cathplan::client::Client::Connect("planner.lab:50051", o, &error);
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

/// How to reach a server: plaintext without tls_*, TLS with them.
struct ConnectOptions {
  /// TLS: PEM file of the CA(s) that signed the server's certificate. Empty with `tls`
  /// set: the system's roots.
  std::string tls_ca;
  /// Mutual TLS: this client's PEM certificate and key.
  std::string tls_cert, tls_key;
  /// TLS with tls_ca empty: verify against the system's roots.
  bool tls = false;
  /// The name the server's certificate must carry, when not the target's host.
  std::string tls_server_name;
  /// Sent as `authorization: Bearer TOKEN` on every call; empty: none.
  std::string token;
  int max_message_bytes = kDefaultMaxMessageBytes;

  bool uses_tls() const { return tls || !tls_ca.empty() || !tls_cert.empty() || !tls_key.empty(); }
};

/// The environment variable that holds a token when no token file is given.
inline constexpr const char* kTokenEnvironment = "CATHPLAN_TOKEN";

/// A client's token file: the token alone on one line (blank lines and `#` comments
/// skipped). False with the file and the reason in *error.
bool ReadTokenFile(const std::string& path, std::string* token, std::string* error);

/// The token of the flags: `token_file` when not empty, else $CATHPLAN_TOKEN (may be empty).
bool ResolveToken(const std::string& token_file, std::string* token, std::string* error);

struct CallOptions {
  /// The call's deadline from now; zero: none (the server applies its own).
  std::chrono::milliseconds timeout{0};
};

class Client {
 public:
  /// `token`: sent as `authorization: Bearer TOKEN` on every call; empty: none.
  explicit Client(std::shared_ptr<grpc::Channel> channel, std::string token = {});

  /// An insecure channel to `target` ("host:port") that accepts answers up to
  /// max_message_bytes.
  static std::unique_ptr<Client> Connect(const std::string& target,
                                         int max_message_bytes = kDefaultMaxMessageBytes);

  /// A channel as `options` say; null with the file and the reason in *error when a TLS
  /// file cannot be read or only one of tls_cert and tls_key is given.
  static std::unique_ptr<Client> Connect(const std::string& target, const ConnectOptions& options,
                                         std::string* error);

  /// The channel credentials and arguments of `options` (for callers that make their own
  /// channels). False with the reason in *error.
  static bool ChannelSetup(const ConnectOptions& options, std::shared_ptr<grpc::ChannelCredentials>* credentials,
                           grpc::ChannelArguments* args, std::string* error);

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

  /// Calibrate: the observations in the request; the fitted model and the report in *out
  /// (calibration.md). Needs the admin role on a server with tokens.
  grpc::Status Calibrate(const v1::CalibrateRequest& request, v1::CalibrateResponse* out,
                         const CallOptions& options = {});
  /// DesignExperiment: D-optimal current vectors for a calibration and the standard errors
  /// they are expected to give (calibration.md § design-experiment); the query role.
  grpc::Status DesignExperiment(const v1::DesignExperimentRequest& request, v1::DesignExperimentResponse* out,
                                const CallOptions& options = {});
  /// A plan's currents executed in order on a model (friction included): the same Plan
  /// with the tips that result (their distances from the plan's in rms/max_error).
  grpc::Status Replay(const v1::ReplayRequest& request, v1::Plan* out, const CallOptions& options = {});
  grpc::Status Replay(const ModelRef& model, const v1::Plan& plan, v1::Plan* out,
                      const CallOptions& options = {});
  /// Stabilize: the currents that hold the tip where it is with the smallest contact ratio
  /// (README § Contact stability); the query role.
  grpc::Status Stabilize(const v1::StabilizeRequest& request, v1::StabilizeResponse* out,
                         const CallOptions& options = {});
  /// One equilibrium continuing the contact state of `previous` (an earlier answer).
  grpc::Status EquilibriumAfter(const ModelRef& model, const std::vector<double>& currents,
                                const v1::Equilibrium& previous, v1::Equilibrium* out,
                                const CallOptions& options = {});

  /// grpc.health.v1.Health/Check of `service` ("" for the whole server): *serving is true
  /// for SERVING, false for anything else.
  grpc::Status Health(const std::string& service, bool* serving, const CallOptions& options = {});

  v1::CatheterPlanner::Stub& stub() { return *stub_; }
  const std::shared_ptr<grpc::Channel>& channel() const { return channel_; }

  /// Sets the deadline of `options` and the token's metadata on a context of one's own.
  void Configure(grpc::ClientContext* context, const CallOptions& options = {}) const;

 private:
  std::shared_ptr<grpc::Channel> channel_;
  std::string authorization_;  // "Bearer TOKEN", or empty
  std::unique_ptr<v1::CatheterPlanner::Stub> stub_;
};

}  // namespace cathplan::client
