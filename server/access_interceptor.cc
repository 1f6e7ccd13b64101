// The access interceptor of access.h: one a call of a method whose handler does not decide
// itself (gRPC's health and reflection), deciding from its metadata, recording the decision
// in AccessControl, and setting a refusal as the call's status.
#include <cstdio>
#include <memory>
#include <string>

#include "server/access.h"

namespace cathplan::server {
namespace {

// Holds no state of its own but constants (plain pointers and a flag): gRPC creates, calls
// and destroys a call's interceptor on whichever of its threads it picks (a call can end on
// another thread than it started on), ordered by its core where ThreadSanitizer cannot see
// it (tests/server/tsan.supp names this file for that); what changes lives in
// AccessControl (access.cc), under its mutex.
class AccessInterceptor final : public grpc::experimental::Interceptor {
 public:
  AccessInterceptor(AccessControl* access, grpc::experimental::ServerRpcInfo* info, bool log)
      : access_(access), context_(info->server_context()), method_(info->method()), log_(log) {}

  ~AccessInterceptor() override { access_->Finish(context_); }

  void Intercept(grpc::experimental::InterceptorBatchMethods* methods) override {
    using grpc::experimental::InterceptionHookPoints;
    if (methods->QueryInterceptionHookPoint(InterceptionHookPoints::POST_RECV_INITIAL_METADATA)) {
      Decide(*methods->GetRecvInitialMetadata());
    }
    grpc::Status refusal;
    if (methods->QueryInterceptionHookPoint(InterceptionHookPoints::PRE_SEND_STATUS) &&
        access_->Refused(context_, &refusal)) {
      methods->ModifySendStatus(refusal);
    }
    methods->Proceed();
  }

 private:
  void Decide(const std::multimap<grpc::string_ref, grpc::string_ref>& metadata) {
    const AccessControl::Decision decision = access_->AdmitCall(method_, metadata);
    access_->Record(context_, decision);
    if (log_ && !decision.status.ok()) LogRefusal(method_, decision, context_->peer());
  }

  AccessControl* const access_;  // the factory's, which outlives every call
  grpc::ServerContextBase* const context_;
  const char* const method_;  // the server's, which outlives every call
  const bool log_;
};

class AccessInterceptorFactoryImpl final : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  AccessInterceptorFactoryImpl(std::shared_ptr<AccessControl> access, bool log, std::set<std::string> skip)
      : access_(std::move(access)), log_(log), skip_(std::move(skip)) {}
  // Null (no interceptor) for a method whose handler decides itself: a call with any
  // interceptor at all costs gRPC 1.51 an extra completion-queue round trip a batch.
  grpc::experimental::Interceptor* CreateServerInterceptor(grpc::experimental::ServerRpcInfo* info) override {
    if (skip_.count(info->method())) return nullptr;
    return new AccessInterceptor(access_.get(), info, log_);
  }

 private:
  std::shared_ptr<AccessControl> access_;
  const bool log_;
  const std::set<std::string> skip_;
};

}  // namespace

std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface> AccessInterceptorFactory(
    std::shared_ptr<AccessControl> access, bool log, std::set<std::string> checked_by_handler) {
  return std::make_unique<AccessInterceptorFactoryImpl>(std::move(access), log, std::move(checked_by_handler));
}

}  // namespace cathplan::server
