// The access interceptor of access.h: one a call, deciding from its metadata, recording
// the decision in AccessControl, and setting a refusal as the call's status.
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
    const auto range = metadata.equal_range("authorization");
    std::string value;
    const std::string* authorization = nullptr;
    int count = 0;
    for (auto it = range.first; it != range.second; ++it, ++count) {
      value.assign(it->second.data(), it->second.size());
      authorization = &value;
    }
    AccessControl::Decision decision;
    if (count > 1) {
      decision.status = {grpc::StatusCode::UNAUTHENTICATED, "more than one authorization metadata entry"};
    } else {
      decision = access_->Admit(method_, authorization);
    }
    access_->Record(context_, decision);
    if (log_ && !decision.status.ok()) {
      const std::string who = decision.principal.state ? " token " + decision.principal.name() : "";
      std::fprintf(stderr, "cathplan serve: %s refused %s from %s%s: %s\n", method_,
                   decision.status.error_code() == grpc::StatusCode::UNAUTHENTICATED     ? "UNAUTHENTICATED"
                   : decision.status.error_code() == grpc::StatusCode::PERMISSION_DENIED ? "PERMISSION_DENIED"
                                                                                         : "RESOURCE_EXHAUSTED",
                   context_->peer().c_str(), who.c_str(), decision.status.error_message().c_str());
    }
  }

  AccessControl* const access_;  // the factory's, which outlives every call
  grpc::ServerContextBase* const context_;
  const char* const method_;  // the server's, which outlives every call
  const bool log_;
};

class AccessInterceptorFactoryImpl final : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  AccessInterceptorFactoryImpl(std::shared_ptr<AccessControl> access, bool log)
      : access_(std::move(access)), log_(log) {}
  grpc::experimental::Interceptor* CreateServerInterceptor(grpc::experimental::ServerRpcInfo* info) override {
    return new AccessInterceptor(access_.get(), info, log_);
  }

 private:
  std::shared_ptr<AccessControl> access_;
  const bool log_;
};

}  // namespace

std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface> AccessInterceptorFactory(
    std::shared_ptr<AccessControl> access, bool log) {
  return std::make_unique<AccessInterceptorFactoryImpl>(std::move(access), log);
}

}  // namespace cathplan::server
