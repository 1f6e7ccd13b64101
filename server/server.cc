#include "server/server.h"

#include <pthread.h>
#include <signal.h>
#include <sys/stat.h>

#include <algorithm>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <sstream>

#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>

#include "model/bundled_models.h"
#include "model/model_io.h"
#include "proto/json.h"
#include "server/service.h"

namespace cathplan::server {
namespace {

// "host:port" with the picked port, and a host one can connect to.
std::string ConnectAddress(const std::string& listen, int port) {
  const size_t colon = listen.rfind(':');
  std::string host = colon == std::string::npos ? listen : listen.substr(0, colon);
  if (host.empty() || host == "0.0.0.0") host = "127.0.0.1";
  if (host == "[::]") host = "[::1]";
  return host + ":" + std::to_string(port);
}

bool AddModel(ModelStore* store, const v1::Model& proto, Model model, const std::string& name,
              const std::string& where, std::string* error) {
  std::string id, why;
  if (store->Put(proto, std::move(model), &id) == ModelStore::PutResult::kFull) {
    *error = where + ": more models than --max-models allows";
    return false;
  }
  if (!store->AddAlias(name, id, &why)) {
    *error = where + ": " + why;
    return false;
  }
  return true;
}

MethodRoles TableOf(const ServerOptions& options) {
  MethodRoles roles = DefaultMethodRoles();
  for (const std::string& m : options.unlisted_methods) roles.erase(m);
  return roles;
}

std::string TokensSummary(const std::vector<TokenEntry>& tokens) {
  int admins = 0;
  for (const TokenEntry& t : tokens) admins += t.role == Role::kAdmin;
  return std::to_string(tokens.size()) + " (" + std::to_string(tokens.size() - admins) + " query, " +
         std::to_string(admins) + " admin)";
}

// A token file that others may read holds tokens that others may use.
std::string TokenFileWarning(const std::string& path) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0 || (st.st_mode & 077) == 0) return {};
  char mode[8];
  std::snprintf(mode, sizeof mode, "%04o", static_cast<unsigned>(st.st_mode & 07777));
  return "warning: --token-file " + path + " can be read by other users (mode " + mode + "; chmod 600 it)";
}

}  // namespace

bool LoadModels(const ServerOptions& options, ModelStore* store, std::string* error) {
  for (const BundledModel& bundled : BundledModels()) {
    v1::Model proto;
    Model model;
    std::string why;
    if (!proto::ParseJson(bundled.json, &proto, &why)) {
      *error = std::string("bundled model ") + bundled.name + ": " + why;
      return false;
    }
    // A bundled model over this server's limits is not offered (its id would bypass them).
    if (!ModelLimitError(options, proto, "model").empty()) continue;
    if (!ModelFromProto(proto, &model, &why)) {
      *error = std::string("bundled model ") + bundled.name + ": " + why;
      return false;
    }
    if (!AddModel(store, proto, std::move(model), bundled.name, std::string("bundled model ") + bundled.name, error)) {
      return false;
    }
  }
  if (options.models_dir.empty()) return true;

  namespace fs = std::filesystem;
  std::error_code ec;
  std::vector<fs::path> files;
  for (fs::directory_iterator it(options.models_dir, ec), end; !ec && it != end; it.increment(ec)) {
    if (it->path().extension() == ".json") files.push_back(it->path());
  }
  if (ec) {
    *error = "--models " + options.models_dir + ": " + ec.message();
    return false;
  }
  std::sort(files.begin(), files.end());
  for (const fs::path& file : files) {
    std::ifstream in(file, std::ios::binary);
    std::ostringstream text;
    text << in.rdbuf();
    if (!in) {
      *error = file.string() + ": cannot read the file";
      return false;
    }
    v1::Model proto;
    Model model;
    std::string why;
    // A model file of DIR may name a mesh file: read relative to DIR and confined to it.
    ModelSource source;
    source.allow_files = true;
    source.base_dir = options.models_dir;
    source.max_mesh_triangles = options.max_mesh_triangles;
    if (!proto::ParseJson(text.str(), &proto, &why)) {
      *error = file.string() + ": " + why;
      return false;
    }
    const std::string over = ModelLimitError(options, proto, "model");
    if (!over.empty()) {
      *error = file.string() + ": " + over;
      return false;
    }
    if (!ModelFromProto(proto, &model, &why, source)) {
      *error = file.string() + ": " + why;
      return false;
    }
    if (!AddModel(store, proto, std::move(model), file.stem().string(), file.string(), error)) return false;
  }
  return true;
}

std::unique_ptr<Server> Server::Start(const ServerOptions& options, std::string* error) {
  if (!options.IsValid(error)) return nullptr;
  const std::string missing = MissingSecurity(options);
  if (!missing.empty() && !options.insecure) {
    *error = "--listen " + options.listen + " is not a loopback address: serving it needs " + missing +
             " (--insecure serves it without)";
    return nullptr;
  }
  std::unique_ptr<Server> s(new Server);
  s->options_ = options;
  std::shared_ptr<grpc::ServerCredentials> credentials = grpc::InsecureServerCredentials();
  if (!options.tls_cert.empty()) {
    s->tls_ = TlsFiles::Create(options.tls_cert, options.tls_key, options.tls_client_ca, error);
    if (!s->tls_) return nullptr;
    credentials = s->tls_->Credentials();
  }
  if (!options.token_file.empty()) {
    std::vector<TokenEntry> tokens;
    if (!LoadTokenFile(options.token_file, &tokens, error)) return nullptr;
    s->access_ = std::make_shared<AccessControl>(std::move(tokens), TableOf(options),
                                                 TokenLimits{options.token_max_in_flight, options.token_max_models});
  }
  s->models_ = std::make_shared<ModelStore>(options.max_models);
  if (!LoadModels(options, s->models_.get(), error)) return nullptr;
  s->service_ = std::make_unique<CatheterPlannerService>(options, s->models_, s->access_);

  // Process-wide switches of gRPC: the default health service and reflection, for every
  // server built from here on.
  static std::once_flag once;
  std::call_once(once, [] {
    grpc::EnableDefaultHealthCheckService(true);
    grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  });

  grpc::ServerBuilder builder;
  builder.AddListeningPort(options.listen, credentials, &s->port_);
  if (s->access_) {
    std::vector<std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>> interceptors;
    interceptors.push_back(
        AccessInterceptorFactory(s->access_, options.log_requests,
                                 options.access_by_interceptor ? std::set<std::string>()
                                                               : CatheterPlannerService::CheckedByHandler()));
    builder.experimental().SetInterceptorCreators(std::move(interceptors));
  }
  builder.RegisterService(s->service_.get());
  builder.SetMaxReceiveMessageSize(options.max_message_bytes);
  builder.SetMaxSendMessageSize(options.max_message_bytes);
  grpc::ResourceQuota quota("cathplan-serve");
  quota.SetMaxThreads(options.max_threads);
  builder.SetResourceQuota(quota);
  // Linux lets a second server bind the same port and share its traffic: refuse that.
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  s->server_ = builder.BuildAndStart();
  if (!s->server_ || s->port_ == 0) {
    *error = "cannot listen on '" + options.listen + "' (is the address valid and the port free?)";
    return nullptr;
  }
  s->address_ = ConnectAddress(options.listen, s->port_);
  s->server_->GetHealthCheckService()->SetServingStatus(true);  // the server ("")
  s->server_->GetHealthCheckService()->SetServingStatus(v1::CatheterPlanner::service_full_name(), true);
  return s;
}

Server::~Server() { Shutdown(); }

int Server::in_flight() const { return service_ ? service_->in_flight() : 0; }
int Server::track_sessions() const { return service_ ? service_->track_sessions() : 0; }

bool Server::Reload(std::string* report) {
  bool ok = true;
  report->clear();
  std::string error;
  if (tls_) {
    if (tls_->Reload(&error)) {
      const CertificateSummary c = tls_->summary();
      *report += "TLS: reloaded " + c.subject + " (expires " + c.not_after + ")";
    } else {
      *report += "TLS: not reloaded, the certificate in use stays: " + error;
      ok = false;
    }
  }
  if (access_) {
    std::vector<TokenEntry> tokens;
    if (!report->empty()) *report += "\n";
    if (LoadTokenFile(options_.token_file, &tokens, &error)) {
      *report += "tokens: reloaded " + TokensSummary(tokens) + " from " + options_.token_file;
      access_->SetTokens(std::move(tokens));
    } else {
      *report += "tokens: not reloaded, the tokens in use stay: " + error;
      ok = false;
    }
  }
  if (report->empty()) *report = "nothing to reload (no TLS, no token file)";
  return ok;
}

void Server::Shutdown() {
  if (shut_down_ || !server_) return;
  shut_down_ = true;
  server_->GetHealthCheckService()->SetServingStatus(false);
  const auto grace = std::chrono::duration_cast<std::chrono::system_clock::duration>(
      std::chrono::duration<double>(options_.shutdown_grace_seconds));
  server_->Shutdown(std::chrono::system_clock::now() + grace);
  server_->Wait();
}

int RunServer(const ServerOptions& options) {
  // SIGINT, SIGTERM and SIGHUP are blocked in every thread (gRPC's threads, made by
  // Start(), inherit the mask) and taken by the main thread with sigwait: no handler runs,
  // no call is interrupted. (A handler would not do under ThreadSanitizer either: it defers
  // a signal that arrives in a blocking call it does not know until that call returns.)
  sigset_t handled;
  sigemptyset(&handled);
  for (int signo : {SIGINT, SIGTERM, SIGHUP}) {
    std::signal(signo, SIG_DFL);  // not ignored: a background job's SIGINT, nohup's SIGHUP
    sigaddset(&handled, signo);
  }
  pthread_sigmask(SIG_BLOCK, &handled, nullptr);

  std::string error;
  std::unique_ptr<Server> server = Server::Start(options, &error);
  if (!server) {
    std::fprintf(stderr, "cathplan serve: %s\n", error.c_str());
    return 2;
  }
  std::string names;
  for (const std::string& name : server->models().Aliases()) names += (names.empty() ? "" : ", ") + name;
  std::fprintf(stderr, "cathplan serve: listening on %s; models held: %d (named: %s)\n", server->address().c_str(),
               server->models().size(), names.c_str());
  if (TlsFiles* tls = server->tls()) {
    const CertificateSummary c = tls->summary();
    std::fprintf(stderr, "cathplan serve: TLS: %s (expires %s)%s\n", c.subject.c_str(), c.not_after.c_str(),
                 tls->mutual() ? ("; mutual: client certificates signed by " + options.tls_client_ca).c_str() : "");
  }
  if (AccessControl* access = server->access()) {
    std::fprintf(stderr, "cathplan serve: tokens: %d from %s; each may have %d requests in flight and put %d models\n",
                 access->token_count(), options.token_file.c_str(), options.token_max_in_flight,
                 options.token_max_models);
    const std::string warning = TokenFileWarning(options.token_file);
    if (!warning.empty()) std::fprintf(stderr, "cathplan serve: %s\n", warning.c_str());
  }
  if (options.insecure) {
    const std::string missing = MissingSecurity(options);
    if (!missing.empty()) {
      std::fprintf(stderr, "cathplan serve: warning: --insecure: serving %s without %s: anyone who can reach the "
                           "port can read the traffic or use the service\n", options.listen.c_str(), missing.c_str());
    } else {
      std::fprintf(stderr, "cathplan serve: warning: --insecure given, and not needed (%s)\n",
                   IsLoopback(options.listen) ? "a loopback address" : "TLS and tokens are on");
    }
  }
  if (!options.port_file.empty()) {
    // Written whole under a temporary name, then renamed: a reader never sees half of it.
    const std::string tmp = options.port_file + ".tmp";
    std::error_code ec;
    std::ofstream(tmp) << server->port() << "\n";
    std::filesystem::rename(tmp, options.port_file, ec);
    if (ec) {
      std::fprintf(stderr, "cathplan serve: --port-file %s: %s\n", options.port_file.c_str(), ec.message().c_str());
      server->Shutdown();
      return 2;
    }
  }

  int signo = 0;
  for (;;) {
    if (sigwait(&handled, &signo) != 0) continue;
    if (signo != SIGHUP) break;
    std::string report;
    server->Reload(&report);
    std::istringstream lines(report);
    for (std::string line; std::getline(lines, line);) std::fprintf(stderr, "cathplan serve: SIGHUP: %s\n", line.c_str());
    if (server->access()) {
      const std::string warning = TokenFileWarning(options.token_file);
      if (!warning.empty()) std::fprintf(stderr, "cathplan serve: %s\n", warning.c_str());
    }
  }
  // A second SIGINT or SIGTERM has its default effect: it ends the process at once.
  sigset_t stop;
  sigemptyset(&stop);
  sigaddset(&stop, SIGINT);
  sigaddset(&stop, SIGTERM);
  pthread_sigmask(SIG_UNBLOCK, &stop, nullptr);
  std::fprintf(stderr, "cathplan serve: signal %d: NOT_SERVING, finishing %d requests in flight\n", signo,
               server->in_flight());
  server->Shutdown();
  std::fprintf(stderr, "cathplan serve: stopped\n");
  return 0;
}

}  // namespace cathplan::server
