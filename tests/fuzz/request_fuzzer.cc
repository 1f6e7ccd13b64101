// libFuzzer target: every request message the server accepts, as the server receives it.
// One server runs in this process (tokens on, small limits), and each input becomes one
// call over loopback to a method of cathplan.v1.CatheterPlanner, as raw bytes through
// gRPC's generic stub, so that gRPC's parsing, the access interceptor and the handler all
// see it. The methods come from the service's descriptor: an RPC added to the .proto
// (Replay, Track, Calibrate) is fuzzed from the day it lands, with no change here.
//
// An input:  byte 0: the method (index into the service's methods, modulo their number);
//            byte 1: the credentials (modulo 4): none, the query token, the admin token, or
//                    "Bearer " and the next byte-counted bytes of the input (at most 64);
//            then:   the request: one message for a unary or server-streaming method; for a
//                    client-streaming one, messages each led by a length byte.
// A finding: a crash or a sanitizer report, or a request that parses as its message type,
// sent with a token allowed the method, answered INTERNAL, UNKNOWN or DATA_LOSS (the
// server's "internal error" is an exception that escaped a handler: a bug).
//
// Built with libFuzzer by scripts/fuzz.sh --target request (clang, a CMake build of its
// own); built with g++ as request_fuzzer_replay, which runs the seeds of
// tests/fuzz/request_corpus/ once (CTest: request_fuzz_replay), and fails unless every
// method was answered OK to one of them (CathplanFuzzReplayFinished).
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

#include <google/protobuf/descriptor.h>
#include <google/protobuf/message.h>
#include <google/protobuf/stubs/logging.h>
#include <grpc/support/log.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>

#include "cathplan/v1/cathplan.grpc.pb.h"
#include "server/access.h"
#include "server/server.h"

namespace {

constexpr const char* kQueryToken = "fuzz-query-token-0123456789";
constexpr const char* kAdminToken = "fuzz-admin-token-0123456789";
constexpr size_t kMaxAuthorization = 64;
constexpr int kMaxReads = 100000;

struct Harness {
  std::unique_ptr<cathplan::server::Server> server;
  std::shared_ptr<grpc::Channel> channel;
  std::unique_ptr<grpc::GenericStub> stub;
  const google::protobuf::ServiceDescriptor* service = nullptr;
  std::string dir;
  /// By method index: an input of the method's request type, from a token allowed it, was
  /// answered OK (its handler ran to the end). CathplanFuzzReplayFinished checks it.
  std::vector<bool> answered;
};

Harness* g_harness = nullptr;
bool g_verbose = false;  // $CATHPLAN_FUZZ_VERBOSE: a line per input (method, status)

void Start() {
  auto* h = new Harness;
  char templ[] = "/tmp/cathplan-request-fuzz-XXXXXX";
  h->dir = ::mkdtemp(templ);
  const std::string tokens = h->dir + "/tokens";
  std::ofstream(tokens) << "query query " << kQueryToken << "\nadmin admin " << kAdminToken << "\n";
  cathplan::server::ServerOptions o;
  o.listen = "127.0.0.1:0";
  o.log_requests = false;
  o.token_file = tokens;
  // Small limits: each input costs milliseconds, not seconds.
  o.max_joints = 40;
  o.max_forces = 50;
  o.max_via_points = 64;
  o.max_steps = 40;
  o.max_batch = 64;
  o.max_models = 100000;
  o.max_threads = 4;
  o.token_max_in_flight = 2;
  o.token_max_models = 100000;
  o.default_deadline_seconds = 5.0;
  o.shutdown_grace_seconds = 0.0;
  o.plan_progress_every = 1;
  std::string error;
  h->server = cathplan::server::Server::Start(o, &error);
  if (!h->server) {
    std::fprintf(stderr, "request_fuzzer: the server did not start: %s\n", error.c_str());
    std::abort();
  }
  std::filesystem::remove_all(h->dir);
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(o.max_message_bytes);
  h->channel = grpc::CreateCustomChannel(h->server->address(), grpc::InsecureChannelCredentials(), args);
  h->stub = std::make_unique<grpc::GenericStub>(h->channel);
  h->service = google::protobuf::DescriptorPool::generated_pool()->FindServiceByName(
      cathplan::v1::CatheterPlanner::service_full_name());
  if (!h->service || h->service->method_count() == 0) std::abort();
  h->answered.assign(h->service->method_count(), false);
  g_harness = h;
}

// The stub and the channel first (no call is left), then the server, which waits for its
// handlers and joins its threads.
void ShutDown() {
  if (!g_harness) return;
  g_harness->stub.reset();
  g_harness->channel.reset();
  g_harness->server->Shutdown();
  g_harness->server.reset();
  delete g_harness;
  g_harness = nullptr;
}

grpc::ByteBuffer Bytes(const std::string& s) {
  grpc::Slice slice(s);
  return grpc::ByteBuffer(&slice, 1);
}

// One call through the generic (bidirectional) stub: works for every kind of method.
grpc::Status Call(const std::string& method, const std::string* authorization, const std::vector<std::string>& messages) {
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  if (authorization) context.AddMetadata("authorization", *authorization);
  grpc::CompletionQueue cq;
  auto step = [&cq]() {
    void* tag = nullptr;
    bool ok = false;
    if (!cq.Next(&tag, &ok)) std::abort();
    return ok;
  };
  auto call = g_harness->stub->PrepareCall(&context, method, &cq);
  call->StartCall(reinterpret_cast<void*>(1));
  bool open = step();
  for (const std::string& m : messages) {
    if (!open) break;
    call->Write(Bytes(m), reinterpret_cast<void*>(2));
    open = step();
  }
  if (open) {
    call->WritesDone(reinterpret_cast<void*>(3));
    step();
  }
  grpc::ByteBuffer answer;
  for (int reads = 0; reads < kMaxReads; ++reads) {
    call->Read(&answer, reinterpret_cast<void*>(4));
    if (!step()) break;
  }
  grpc::Status status;
  call->Finish(&status, reinterpret_cast<void*>(5));
  step();
  cq.Shutdown();
  void* tag;
  bool ok;
  while (cq.Next(&tag, &ok)) {
  }
  return status;
}

}  // namespace

extern "C" int LLVMFuzzerInitialize(int*, char***) {
  // protobuf logs every string field with invalid UTF-8 that it parses, gRPC every failed
  // call at its own level: a flood here.
  google::protobuf::SetLogHandler([](google::protobuf::LogLevel, const char*, int, const std::string&) {});
  gpr_set_log_function([](gpr_log_func_args*) {});
  g_verbose = std::getenv("CATHPLAN_FUZZ_VERBOSE") != nullptr;
  Start();
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 2) return 0;
  Harness& h = *g_harness;
  const int method_index = data[0] % h.service->method_count();
  const google::protobuf::MethodDescriptor* method = h.service->method(method_index);
  const std::string name = "/" + h.service->full_name() + "/" + method->name();
  size_t at = 2;
  std::string authorization;
  bool has_authorization = true;
  cathplan::server::Role role = cathplan::server::Role::kPublic;
  switch (data[1] % 4) {
    case 0: has_authorization = false; break;
    case 1: authorization = std::string("Bearer ") + kQueryToken, role = cathplan::server::Role::kQuery; break;
    case 2: authorization = std::string("Bearer ") + kAdminToken, role = cathplan::server::Role::kAdmin; break;
    default: {
      const size_t n = at < size ? std::min<size_t>(data[at], kMaxAuthorization) : 0;
      ++at;
      const size_t take = std::min(n, size > at ? size - at : 0);
      authorization = "Bearer " + std::string(reinterpret_cast<const char*>(data) + std::min(at, size), take);
      at += take;
    }
  }
  // Metadata values must be printable ASCII: gRPC itself refuses others before sending.
  for (char& c : authorization) {
    if (c < 0x20 || c > 0x7e) c = '?';
  }
  std::vector<std::string> messages;
  const char* rest = reinterpret_cast<const char*>(data) + std::min(at, size);
  const size_t rest_size = size > at ? size - at : 0;
  if (method->client_streaming()) {
    for (size_t i = 0; i < rest_size;) {
      const size_t n = std::min<size_t>(static_cast<unsigned char>(rest[i]), rest_size - i - 1);
      messages.emplace_back(rest + i + 1, n);
      i += 1 + n;
    }
  } else {
    messages.emplace_back(rest, rest_size);
  }

  const grpc::Status status = Call(name, has_authorization ? &authorization : nullptr, messages);
  if (g_verbose) {
    std::fprintf(stderr, "request_fuzzer: %s (credentials %d): %d %s\n", name.c_str(), data[1] % 4,
                 static_cast<int>(status.error_code()), status.error_message().substr(0, 160).c_str());
  }

  // A request of the right type, from a token allowed the method, is never an internal error.
  const auto& roles = cathplan::server::DefaultMethodRoles();
  const auto needed = roles.find(name);
  bool parses = !messages.empty();
  const google::protobuf::Message* prototype =
      google::protobuf::MessageFactory::generated_factory()->GetPrototype(method->input_type());
  for (const std::string& m : messages) {
    std::unique_ptr<google::protobuf::Message> request(prototype->New());
    parses = parses && request->ParseFromString(m);
  }
  const bool allowed = needed != roles.end() && role >= needed->second && role != cathplan::server::Role::kPublic;
  const grpc::StatusCode code = status.error_code();
  if (parses && allowed && code == grpc::StatusCode::OK) h.answered[method_index] = true;
  if (parses && allowed &&
      (code == grpc::StatusCode::INTERNAL || code == grpc::StatusCode::UNKNOWN || code == grpc::StatusCode::DATA_LOSS)) {
    std::fprintf(stderr, "request_fuzzer: %s answered %d: %s\n", name.c_str(), static_cast<int>(code),
                 status.error_message().c_str());
    std::abort();
  }
  return 0;
}

// The replay's verdict on its seeds (tests/fuzz/replay_main.cc): every method of the
// service, whatever its kind (unary, server- or bidirectional-streaming), must have been
// answered OK to at least one input, so that the corpus reaches every handler's body and
// not only its refusals. 1, naming the methods, when one was not.
extern "C" int CathplanFuzzReplayFinished() {
  const Harness& h = *g_harness;  // a reference: ShutDown() below frees it, after its last use
  int missing = 0;
  for (int i = 0; i < h.service->method_count(); ++i) {
    if (h.answered[i]) continue;
    std::fprintf(stderr, "request_fuzzer: no input of %s (%s) was answered OK: the seeds do not reach its handler\n",
                 h.service->method(i)->name().c_str(), h.service->method(i)->input_type()->name().c_str());
    ++missing;
  }
  std::fprintf(stderr, "request_fuzzer: %d of %d methods answered OK to a seed\n", h.service->method_count() - missing,
               h.service->method_count());
  // The run is over: stop the server and join its threads here, before main returns, so
  // that no gRPC thread still runs while the process's static objects are destroyed.
  ShutDown();
  return missing == 0 ? 0 : 1;
}
