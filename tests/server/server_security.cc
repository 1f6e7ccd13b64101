// Security beyond loopback (interfaces.md § Security; server/access.h, server/tls.h): real
// TLS handshakes on loopback with certificates made by scripts/make-certs.sh (Debian's
// openssl), tokens and roles, the start-up rules of the server program, SIGHUP reloads, the
// log, and the per-token limits.
#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <optional>
#include <sstream>
#include <thread>

#include <gtest/gtest.h>

#include "clients/cpp/track_session.h"
#include "grpc/health/v1/health.grpc.pb.h"
#include "server/access.h"
#include "server/tls.h"
#include "tests/server/server_fixture.h"

extern char** environ;

namespace cathplan::testing {
namespace {

namespace fs = std::filesystem;
using server::AccessControl;
using server::Role;

// How long a test waits for something that takes milliseconds (a start, a handshake), and
// for a reload to reach new handshakes (the certificate provider re-reads every 1 s).
constexpr auto kPatience = std::chrono::seconds(10);
constexpr auto kCallTimeout = std::chrono::seconds(10);

std::string ReadText(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream s;
  s << in.rdbuf();
  return s.str();
}

void WriteText(const std::string& path, const std::string& text) {
  std::ofstream(path, std::ios::binary | std::ios::trunc) << text;
  fs::permissions(path, fs::perms::owner_read | fs::perms::owner_write);
}

std::string FirstLine(const std::string& text) { return text.substr(0, text.find('\n')); }

// The certificates and tokens of scripts/make-certs.sh --test, made once for all tests.
class Pki {
 public:
  static const Pki& Get() {
    static const Pki pki;
    return pki;
  }
  std::string operator()(const std::string& name) const { return dir + "/" + name; }
  std::string dir, admin_token, query_token;

 private:
  Pki() {
    char templ[] = "/tmp/cathplan-security-test-XXXXXX";
    dir = ::mkdtemp(templ);
    const std::string command = "bash '" CATHPLAN_MAKE_CERTS "' '" + dir + "' --test 2>/dev/null";
    if (std::system(command.c_str()) != 0) ADD_FAILURE() << command << " failed";
    admin_token = FirstLine(ReadText(dir + "/admin.token"));
    query_token = FirstLine(ReadText(dir + "/query.token"));
  }
  ~Pki() {
    std::error_code ec;
    fs::remove_all(dir, ec);
  }
};

// A server with TLS (mutual unless told otherwise) and the two tokens.
server::ServerOptions SecureOptions(bool mutual = true) {
  const Pki& pki = Pki::Get();
  server::ServerOptions o = TestOptions();
  o.tls_cert = pki("server.pem");
  o.tls_key = pki("server.key");
  if (mutual) o.tls_client_ca = pki("ca.pem");
  o.token_file = pki("tokens");
  return o;
}

// A client as the CA, certificate and token say (empty: none).
struct Credentials {
  std::string ca, cert, key, token;
};

Credentials Good(const std::string& token) {
  const Pki& pki = Pki::Get();
  return {pki("ca.pem"), pki("client.pem"), pki("client.key"), token};
}

// A connection of its own (no subchannel shared with another channel of the process), so
// that a new client makes a new handshake.
std::unique_ptr<client::Client> ConnectWith(const std::string& address, const Credentials& c) {
  client::ConnectOptions o;
  o.tls_ca = c.ca;
  o.tls_cert = c.cert;
  o.tls_key = c.key;
  o.token = c.token;
  std::shared_ptr<grpc::ChannelCredentials> credentials;
  grpc::ChannelArguments args;
  std::string error;
  EXPECT_TRUE(client::Client::ChannelSetup(o, &credentials, &args, &error)) << error;
  args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
  return std::make_unique<client::Client>(grpc::CreateCustomChannel(address, credentials, args), c.token);
}

const client::CallOptions kCall{std::chrono::duration_cast<std::chrono::milliseconds>(kCallTimeout)};

grpc::Status Equilibrium(client::Client& c) {
  v1::Equilibrium eq;
  const grpc::Status s = c.Equilibrium(client::ModelRef::Id("paper-catheter"), PressedCurrents(), &eq, kCall);
  if (s.ok() && eq.status() != v1::STATUS_OK) return {grpc::StatusCode::INTERNAL, "the equilibrium is not OK"};
  return s;
}

// The subject CN of the server's certificate as a new handshake sees it ("" when it fails).
std::string ServerCommonName(const std::string& address, const Credentials& c) {
  auto client = ConnectWith(address, c);
  grpc::ClientContext context;
  client->Configure(&context, kCall);
  grpc::health::v1::HealthCheckRequest request;
  grpc::health::v1::HealthCheckResponse response;
  if (!grpc::health::v1::Health::NewStub(client->channel())->Check(&context, request, &response).ok()) return "";
  const auto names = context.auth_context()->FindPropertyValues("x509_common_name");
  return names.empty() ? "" : std::string(names.front().data(), names.front().size());
}

// A variant of the catheter with a content id of its own.
v1::Model CatheterVariant(int k) {
  v1::Model m = PaperCatheterProto();
  m.set_name("variant-" + std::to_string(k));
  return m;
}

// ---------------------------------------------------------------------------------------
// The token file and the access decisions, without a server.

TEST(TokenFile, ReadsNamesRolesAndSkipsCommentsAndBlankLines) {
  std::vector<server::TokenEntry> tokens;
  std::string error;
  ASSERT_TRUE(server::ParseTokenFile("# the lab\n\nalice admin 0123456789abcdef-alice   # the planner\r\n"
                                     "\tbob\tquery\t0123456789abcdef-bob\n",
                                     "tokens", &tokens, &error))
      << error;
  ASSERT_EQ(tokens.size(), 2u);
  EXPECT_EQ(tokens[0].name, "alice");
  EXPECT_EQ(tokens[0].role, Role::kAdmin);
  EXPECT_EQ(tokens[0].digest, server::TokenDigest("0123456789abcdef-alice"));
  EXPECT_EQ(tokens[1].name, "bob");
  EXPECT_EQ(tokens[1].role, Role::kQuery);
  EXPECT_EQ(tokens[1].digest, server::TokenDigest("0123456789abcdef-bob"));
}

TEST(TokenFile, AMalformedLineIsNamedAndItsTokenIsNot) {
  const std::string secret = "s3cret-token-value-XYZ";
  const struct {
    std::string text, message;
  } cases[] = {
      {"alice admin\n", "tokens line 1: expected NAME ROLE TOKEN separated by spaces, found 2 fields"},
      {"alice admin " + secret + " extra\n", "tokens line 1: expected NAME ROLE TOKEN separated by spaces, found 4 fields"},
      {"# ok\nalice root " + secret + "\n", "tokens line 2 (alice): ROLE must be 'query' or 'admin'"},
      {"alice admin short\n", "tokens line 1 (alice): TOKEN must have at least 16 characters (it has 5)"},
      {"al/ce admin " + secret + "\n", "tokens line 1: NAME must be at most 64 letters, digits, '.', '_' or '-'"},
      {"alice admin " + secret + "\nalice query 0123456789abcdef\n", "tokens line 2: the name 'alice' is taken (line 1)"},
      {"alice admin " + secret + "\nbob query " + secret + "\n", "tokens line 2 (bob): the same token as 'alice'"},
      {"alice admin s3cret\x01token-value\n", "tokens line 1 (alice): TOKEN must be printable ASCII without spaces or '#'"},
      {"# nothing here\n\n", "tokens: no tokens (a line is NAME ROLE TOKEN)"},
  };
  for (const auto& c : cases) {
    std::vector<server::TokenEntry> tokens;
    std::string error;
    EXPECT_FALSE(server::ParseTokenFile(c.text, "tokens", &tokens, &error)) << c.text;
    EXPECT_EQ(error, c.message);
    EXPECT_EQ(error.find("s3cret"), std::string::npos) << error;
  }
}

TEST(ConstantTimeMatch, FindsTheOneEqualDigestAndNoOther) {
  std::vector<server::Digest> digests;
  for (int i = 0; i < 5; ++i) digests.push_back(server::TokenDigest("token-number-" + std::to_string(i)));
  for (int i = 0; i < 5; ++i) {
    EXPECT_EQ(server::ConstantTimeMatch(server::TokenDigest("token-number-" + std::to_string(i)), digests), i);
  }
  EXPECT_EQ(server::ConstantTimeMatch(server::TokenDigest("token-number-5"), digests), -1);
  EXPECT_EQ(server::ConstantTimeMatch(server::TokenDigest("token-number-"), digests), -1);  // a prefix
  EXPECT_EQ(server::ConstantTimeMatch(server::TokenDigest(""), digests), -1);
  EXPECT_EQ(server::ConstantTimeMatch(server::TokenDigest("token-number-0"), {}), -1);
}

TEST(MethodTable, HasEveryMethodOfTheServiceAndTheOnesToCome) {
  const server::MethodRoles& roles = server::DefaultMethodRoles();
  const google::protobuf::ServiceDescriptor* service =
      google::protobuf::DescriptorPool::generated_pool()->FindServiceByName(v1::CatheterPlanner::service_full_name());
  ASSERT_NE(service, nullptr);
  for (int i = 0; i < service->method_count(); ++i) {
    const std::string name = "/" + service->full_name() + "/" + service->method(i)->name();
    EXPECT_EQ(roles.count(name), 1u) << name << " has no role: every token would be refused";
  }
  const std::string p = "/cathplan.v1.CatheterPlanner/";
  for (const char* m : {"Equilibrium", "Jacobian", "Plan", "EquilibriumBatch", "Replay", "Track", "GetModel",
                        "DesignExperiment", "Stabilize"}) {
    EXPECT_EQ(roles.at(p + m), Role::kQuery) << m;
  }
  EXPECT_EQ(roles.at(p + "PutModel"), Role::kAdmin);
  EXPECT_EQ(roles.at(p + "Calibrate"), Role::kAdmin);
  EXPECT_EQ(roles.at("/grpc.health.v1.Health/Check"), Role::kPublic);
}

TEST(AccessControl, DecidesByTokenRoleTableAndLimit) {
  const std::string admin = "0123456789abcdef-admin", query = "0123456789abcdef-query";
  server::MethodRoles roles = server::DefaultMethodRoles();
  roles.erase("/cathplan.v1.CatheterPlanner/GetModel");
  AccessControl access({{"root", Role::kAdmin, server::TokenDigest(admin)}, {"scan", Role::kQuery, server::TokenDigest(query)}},
                       roles, {2, 10});
  const std::string eq = "/cathplan.v1.CatheterPlanner/Equilibrium", put = "/cathplan.v1.CatheterPlanner/PutModel";
  auto bearer = [](const std::string& t) { return "Bearer " + t; };
  struct Case {
    std::string method;
    std::optional<std::string> authorization;
    grpc::StatusCode code;
    std::string message;
  };
  const Case cases[] = {
      {"/grpc.health.v1.Health/Check", std::nullopt, grpc::StatusCode::OK, ""},
      {eq, std::nullopt, grpc::StatusCode::UNAUTHENTICATED,
       "this server needs a token: send the metadata 'authorization: Bearer TOKEN' (the clients' --token-file or "
       "CATHPLAN_TOKEN)"},
      {eq, "Basic " + query, grpc::StatusCode::UNAUTHENTICATED, "the authorization metadata must be 'Bearer TOKEN'"},
      {eq, bearer(query + "x"), grpc::StatusCode::UNAUTHENTICATED, "the token is not one of this server's tokens"},
      {eq, "bearer " + query, grpc::StatusCode::OK, ""},
      {put, bearer(query), grpc::StatusCode::PERMISSION_DENIED, "token 'scan' has the role query; PutModel needs admin"},
      {put, bearer(admin), grpc::StatusCode::OK, ""},
      {"/cathplan.v1.CatheterPlanner/GetModel", bearer(admin), grpc::StatusCode::PERMISSION_DENIED,
       "/cathplan.v1.CatheterPlanner/GetModel is not in this server's method table: refused to every token (token "
       "'root')"},
      {"/no.Such/Method", bearer(admin), grpc::StatusCode::PERMISSION_DENIED,
       "/no.Such/Method is not in this server's method table: refused to every token (token 'root')"},
  };
  for (const Case& c : cases) {
    const AccessControl::Decision d = access.Admit(c.method, c.authorization ? &*c.authorization : nullptr);
    EXPECT_EQ(d.status.error_code(), c.code) << c.method << ": " << d.status.error_message();
    EXPECT_EQ(d.status.error_message(), c.message);
    EXPECT_EQ(d.status.error_message().find("0123456789"), std::string::npos);
    if (d.status.ok()) access.Release(d.principal);
  }
  // The limit of requests in flight is per token.
  const std::string a = bearer(admin), q = bearer(query);
  const AccessControl::Decision q1 = access.Admit(eq, &q), q2 = access.Admit(eq, &q);
  ASSERT_TRUE(q1.status.ok() && q2.status.ok());
  const AccessControl::Decision q3 = access.Admit(eq, &q);
  EXPECT_EQ(q3.status.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_EQ(q3.status.error_message(), "token 'scan' has 2 requests in flight, its limit (2, --token-max-in-flight)");
  const AccessControl::Decision a1 = access.Admit(eq, &a);
  EXPECT_TRUE(a1.status.ok()) << a1.status.error_message();
  access.Release(q1.principal);
  const AccessControl::Decision q4 = access.Admit(eq, &q);
  EXPECT_TRUE(q4.status.ok()) << q4.status.error_message();
  for (const auto* d : {&q2, &a1, &q4}) access.Release(d->principal);
}

// ---------------------------------------------------------------------------------------
// TLS and tokens end to end, in process.

// Every refusal of the issue, each with its status, and after each the server still
// answers the right client.
TEST(Security, RightCaCertificateAndTokenAreAnsweredEachRefusalHasItsStatus) {
  const Pki& pki = Pki::Get();
  TestServer ts(SecureOptions(/*mutual=*/true));
  ASSERT_TRUE(ts.server);
  const std::string address = ts.server->address();
  auto good = ConnectWith(address, Good(pki.query_token));
  ASSERT_TRUE(Equilibrium(*good).ok()) << Equilibrium(*good).error_message();

  struct Case {
    const char* what;
    Credentials credentials;
    bool put_model;
    grpc::StatusCode code;
    const char* message;  // a part of the status message ("" for a handshake refused)
  };
  const Case cases[] = {
      {"a client that trusts another CA", {pki("other-ca.pem"), pki("client.pem"), pki("client.key"), pki.query_token},
       false, grpc::StatusCode::UNAVAILABLE, ""},
      {"a client certificate of another CA", {pki("ca.pem"), pki("other-client.pem"), pki("other-client.key"), pki.query_token},
       false, grpc::StatusCode::UNAVAILABLE, ""},
      {"an expired client certificate", {pki("ca.pem"), pki("expired-client.pem"), pki("expired-client.key"), pki.query_token},
       false, grpc::StatusCode::UNAVAILABLE, ""},
      {"a client certificate made as the expired one, valid now",
       {pki("ca.pem"), pki("dated-client.pem"), pki("dated-client.key"), pki.query_token}, false, grpc::StatusCode::OK, ""},
      {"no client certificate (mutual TLS)", {pki("ca.pem"), "", "", pki.query_token}, false,
       grpc::StatusCode::UNAVAILABLE, ""},
      {"no token", Good(""), false, grpc::StatusCode::UNAUTHENTICATED, "this server needs a token"},
      {"a wrong token", Good("not-a-token-of-this-server"), false, grpc::StatusCode::UNAUTHENTICATED,
       "the token is not one of this server's tokens"},
      {"a query token calling PutModel", Good(pki.query_token), true, grpc::StatusCode::PERMISSION_DENIED,
       "token 'query' has the role query; PutModel needs admin"},
      {"an admin token calling PutModel", Good(pki.admin_token), true, grpc::StatusCode::OK, ""},
  };
  std::printf("| client | status | message |\n|---|---|---|\n");
  for (const Case& c : cases) {
    SCOPED_TRACE(c.what);
    auto client = ConnectWith(address, c.credentials);
    const int models_before = ts.server->models().size();
    grpc::Status s;
    if (c.put_model) {
      std::string id;
      s = client->PutModel(CatheterVariant(1), &id, kCall);
      EXPECT_EQ(ts.server->models().size(), models_before + (s.ok() ? 1 : 0));
    } else {
      s = Equilibrium(*client);
    }
    std::printf("| %s | %d | %s |\n", c.what, static_cast<int>(s.error_code()), s.error_message().c_str());
    EXPECT_EQ(s.error_code(), c.code) << s.error_message();
    EXPECT_NE(s.error_message().find(c.message), std::string::npos) << s.error_message();
    EXPECT_EQ(s.error_message().find(pki.query_token), std::string::npos);
    // The server keeps answering the others.
    const grpc::Status after = Equilibrium(*good);
    EXPECT_TRUE(after.ok()) << after.error_message();
  }
  // Health Check needs no token (probes), only the handshake.
  bool serving = false;
  EXPECT_TRUE(ConnectWith(address, Good(""))->Health("", &serving, kCall).ok());
  EXPECT_TRUE(serving);
}

TEST(Security, TlsWithoutClientCertificatesAndTokensOnPlaintextLoopback) {
  const Pki& pki = Pki::Get();
  {
    TestServer ts(SecureOptions(/*mutual=*/false));
    ASSERT_TRUE(ts.server);
    EXPECT_TRUE(Equilibrium(*ConnectWith(ts.server->address(), {pki("ca.pem"), "", "", pki.query_token})).ok());
    EXPECT_EQ(Equilibrium(*ConnectWith(ts.server->address(), {pki("other-ca.pem"), "", "", pki.query_token})).error_code(),
              grpc::StatusCode::UNAVAILABLE);
    // A plaintext client cannot talk to a TLS server.
    EXPECT_EQ(Equilibrium(*ConnectWith(ts.server->address(), {"", "", "", pki.query_token})).error_code(),
              grpc::StatusCode::UNAVAILABLE);
  }
  server::ServerOptions o = TestOptions();
  o.token_file = pki("tokens");
  TestServer ts(o);
  ASSERT_TRUE(ts.server);
  EXPECT_TRUE(Equilibrium(*ConnectWith(ts.server->address(), {"", "", "", pki.query_token})).ok());
  EXPECT_EQ(Equilibrium(*ConnectWith(ts.server->address(), {"", "", "", ""})).error_code(),
            grpc::StatusCode::UNAUTHENTICATED);
}

// The planner's handlers decide on access themselves; the interceptor decides for the
// others and, for a handler of ours it did intercept, its decision is taken, not made
// again: the same answers both ways, and a call holds one slot of its token's requests in
// flight, not two (a limit of 1 still admits a call).
TEST(Security, TheHandlerAndTheInterceptorDecideAlikeAndCountACallOnce) {
  const Pki& pki = Pki::Get();
  for (const bool by_interceptor : {false, true}) {
    SCOPED_TRACE(by_interceptor ? "every call through the interceptor" : "the handlers decide");
    server::ServerOptions o = SecureOptions();
    o.access_by_interceptor = by_interceptor;
    o.token_max_in_flight = 1;
    TestServer ts(o);
    ASSERT_TRUE(ts.server);
    const std::string address = ts.server->address();
    auto query = ConnectWith(address, Good(pki.query_token));
    // The handler gives its slot back before the answer leaves; the interceptor only when
    // gRPC destroys it, after the answer: a second call at once could find it still held.
    for (int k = 0; k < (by_interceptor ? 1 : 3); ++k) {
      const grpc::Status s = Equilibrium(*query);
      EXPECT_TRUE(s.ok()) << s.error_message();
    }
    EXPECT_EQ(Equilibrium(*ConnectWith(address, Good(""))).error_code(), grpc::StatusCode::UNAUTHENTICATED);
    EXPECT_EQ(Equilibrium(*ConnectWith(address, Good("not-a-token-of-this-server"))).error_code(),
              grpc::StatusCode::UNAUTHENTICATED);
    std::string id;
    const grpc::Status put = query->PutModel(CatheterVariant(3), &id, kCall);
    EXPECT_EQ(put.error_code(), grpc::StatusCode::PERMISSION_DENIED) << put.error_message();
    EXPECT_NE(put.error_message().find("PutModel needs admin"), std::string::npos) << put.error_message();
    EXPECT_TRUE(ConnectWith(address, Good(pki.admin_token))->PutModel(CatheterVariant(3), &id, kCall).ok());
    // gRPC's own health Check (the interceptor's, either way) needs no token.
    bool serving = false;
    EXPECT_TRUE(ConnectWith(address, Good(""))->Health("", &serving, kCall).ok() && serving);
    EXPECT_EQ(ts.server->in_flight(), 0);
  }
}

// What is not in the method table is refused to every token, and its handler does not run.
TEST(Security, AMethodNotInTheTableIsRefusedByDefault) {
  const Pki& pki = Pki::Get();
  server::ServerOptions o = SecureOptions();
  const google::protobuf::ServiceDescriptor* service =
      google::protobuf::DescriptorPool::generated_pool()->FindServiceByName(v1::CatheterPlanner::service_full_name());
  ASSERT_NE(service, nullptr);
  for (int i = 0; i < service->method_count(); ++i) {
    o.unlisted_methods.push_back("/" + service->full_name() + "/" + service->method(i)->name());
  }
  TestServer ts(o);
  ASSERT_TRUE(ts.server);
  auto admin = ConnectWith(ts.server->address(), Good(pki.admin_token));
  const int models = ts.server->models().size();
  std::string id;
  v1::Model model;
  v1::Jacobians jacobians;
  v1::Plan plan;
  v1::EquilibriumBatch batch;
  v1::EquilibriumBatchRequest batch_request;
  batch_request.set_model_id("paper-catheter");
  v1::CalibrateRequest calibrate_request;
  calibrate_request.set_model_id("paper-catheter");
  v1::Observation* observation = calibrate_request.add_observations();
  for (double u : PressedCurrents()) observation->add_currents(u);
  for (int k = 0; k < 3; ++k) observation->add_tip(0.0);
  v1::CalibrateResponse calibrated;
  v1::Plan replayed;
  v1::TrackOpen track_open;
  track_open.mutable_plan()->set_model_id("paper-catheter");
  track_open.set_trajectory("circle");
  v1::TrackStarted track_started;
  client::TrackSession track;
  v1::DesignExperimentRequest design_request;
  design_request.set_model_id("paper-catheter");
  design_request.add_fit("stiffness");
  design_request.set_count(2);
  v1::DesignExperimentResponse designed;
  v1::StabilizeRequest stabilize_request;
  stabilize_request.set_model_id("paper-catheter");
  for (double u : PressedCurrents()) stabilize_request.add_currents(u);
  v1::StabilizeResponse stabilized;
  const grpc::Status statuses[] = {
      Equilibrium(*admin),
      admin->Jacobian(client::ModelRef::Id("paper-catheter"), PressedCurrents(), &jacobians, kCall),
      admin->Plan(CirclePlanRequest(), &plan, {}, kCall),
      admin->PutModel(CatheterVariant(2), &id, kCall),
      admin->GetModel("paper-catheter", &model, kCall),
      admin->EquilibriumBatch(batch_request, &batch, kCall),
      admin->Calibrate(calibrate_request, &calibrated, kCall),
      admin->Replay(client::ModelRef::Id("paper-catheter"), plan, &replayed, kCall),
      admin->DesignExperiment(design_request, &designed, kCall),
      track.Open(*admin, track_open, &track_started, kCall),
      admin->Stabilize(stabilize_request, &stabilized, kCall),
  };
  ASSERT_EQ(service->method_count(), 11) << "a new RPC: add its call here";
  for (const grpc::Status& s : statuses) {
    EXPECT_EQ(s.error_code(), grpc::StatusCode::PERMISSION_DENIED) << s.error_message();
    EXPECT_NE(s.error_message().find("is not in this server's method table"), std::string::npos) << s.error_message();
  }
  EXPECT_EQ(ts.server->models().size(), models);  // PutModel's handler did not run
  bool serving = false;
  EXPECT_TRUE(admin->Health("", &serving, kCall).ok() && serving);  // what is in the table still works
}

// One token holding its limit of streams open does not stop another token's requests.
TEST(Security, ATokenAtItsLimitOfStreamsDoesNotBlockAnotherToken) {
  const Pki& pki = Pki::Get();
  std::mutex mu;
  std::condition_variable cv;
  bool release = false;
  server::ServerOptions o = SecureOptions();
  o.max_threads = 6;
  o.token_max_in_flight = 2;
  o.plan_step_hook = [&](int) {
    std::unique_lock<std::mutex> lock(mu);
    cv.wait(lock, [&] { return release; });
  };
  TestServer ts(o);
  ASSERT_TRUE(ts.server);
  const std::string address = ts.server->address();
  auto query = ConnectWith(address, Good(pki.query_token));
  std::vector<std::thread> streams;
  std::vector<grpc::Status> stream_status(2);
  for (int k = 0; k < 2; ++k) {
    streams.emplace_back([&, k] {
      v1::Plan plan;
      stream_status[k] = query->Plan(CirclePlanRequest(), &plan, {}, kCall);
    });
  }
  const auto until = std::chrono::steady_clock::now() + kPatience;
  while (ts.server->in_flight() < 2 && std::chrono::steady_clock::now() < until) {
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  ASSERT_EQ(ts.server->in_flight(), 2);
  // The third of the same token is refused, naming the limit ...
  const grpc::Status third = Equilibrium(*query);
  EXPECT_EQ(third.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_EQ(third.error_message(), "token 'query' has 2 requests in flight, its limit (2, --token-max-in-flight)");
  // ... while another token is answered, again and again.
  auto admin = ConnectWith(address, Good(pki.admin_token));
  for (int i = 0; i < 5; ++i) {
    const grpc::Status s = Equilibrium(*admin);
    EXPECT_TRUE(s.ok()) << s.error_message();
  }
  {
    std::lock_guard<std::mutex> lock(mu);
    release = true;
  }
  cv.notify_all();
  for (std::thread& t : streams) t.join();
  for (const grpc::Status& s : stream_status) EXPECT_TRUE(s.ok()) << s.error_message();
  EXPECT_TRUE(Equilibrium(*query).ok());  // the slots came back
}

TEST(Security, ATokenMayPutItsLimitOfModelsAndAnotherTokenMore) {
  const Pki& pki = Pki::Get();
  const std::string dir = pki.dir + "/models-limit";
  fs::create_directories(dir);
  const std::string second_admin = "0123456789abcdef-second-admin";
  WriteText(dir + "/tokens", ReadText(pki("tokens")) + "second admin " + second_admin + "\n");
  server::ServerOptions o = SecureOptions();
  o.token_file = dir + "/tokens";
  o.token_max_models = 2;
  TestServer ts(o);
  ASSERT_TRUE(ts.server);
  auto admin = ConnectWith(ts.server->address(), Good(pki.admin_token));
  std::string id;
  EXPECT_TRUE(admin->PutModel(CatheterVariant(10), &id, kCall).ok());
  EXPECT_TRUE(admin->PutModel(CatheterVariant(11), &id, kCall).ok());
  const grpc::Status third = admin->PutModel(CatheterVariant(12), &id, kCall);
  EXPECT_EQ(third.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_EQ(third.error_message(), "token 'admin' has put 2 models, its limit (2, --token-max-models)");
  // A model held already costs nothing: putting it again answers its id.
  std::string again;
  EXPECT_TRUE(admin->PutModel(CatheterVariant(10), &again, kCall).ok());
  EXPECT_TRUE(admin->PutModel(PaperCatheterProto(), &again, kCall).ok());  // bundled
  auto other = ConnectWith(ts.server->address(), Good(second_admin));
  EXPECT_TRUE(other->PutModel(CatheterVariant(12), &id, kCall).ok());
}

// SIGHUP's work, in process: a stream open across the reload finishes; new handshakes see
// the new certificate; a broken file is refused and the certificate in use stays.
TEST(Security, AReloadKeepsLiveStreamsAndNewHandshakesSeeTheNewCertificate) {
  const Pki& pki = Pki::Get();
  const std::string dir = pki.dir + "/reload";
  fs::create_directories(dir);
  fs::copy_file(pki("server.pem"), dir + "/live.pem", fs::copy_options::overwrite_existing);
  fs::copy_file(pki("server.key"), dir + "/live.key", fs::copy_options::overwrite_existing);
  std::mutex mu;
  std::condition_variable cv;
  bool release = false;
  std::atomic<int> steps{0};
  server::ServerOptions o = SecureOptions();
  o.tls_cert = dir + "/live.pem";
  o.tls_key = dir + "/live.key";
  o.plan_step_hook = [&](int) {
    ++steps;
    std::unique_lock<std::mutex> lock(mu);
    cv.wait(lock, [&] { return release; });
  };
  TestServer ts(o);
  ASSERT_TRUE(ts.server);
  const std::string address = ts.server->address();
  const Credentials good = Good(pki.query_token);
  EXPECT_EQ(ServerCommonName(address, good), "cathplan-server");

  auto streaming = ConnectWith(address, good);
  grpc::Status plan_status;
  v1::Plan plan;
  int progress = 0;
  std::thread stream([&] {
    plan_status = streaming->Plan(CirclePlanRequest(), &plan, [&](const v1::PlanProgress&) { return ++progress > 0; },
                                  kCall);
  });
  const auto until = std::chrono::steady_clock::now() + kPatience;
  while (steps == 0 && std::chrono::steady_clock::now() < until) std::this_thread::sleep_for(std::chrono::milliseconds(5));
  ASSERT_GT(steps.load(), 0);

  // A broken pair first: refused, nothing changes.
  fs::copy_file(pki("other-client.key"), dir + "/live.key", fs::copy_options::overwrite_existing);
  std::string report;
  EXPECT_FALSE(ts.server->Reload(&report));
  EXPECT_NE(report.find("TLS: not reloaded, the certificate in use stays: --tls-key " + dir +
                        "/live.key is not the key of --tls-cert " + dir + "/live.pem"),
            std::string::npos)
      << report;
  // Then the second certificate.
  fs::copy_file(pki("server2.pem"), dir + "/live.pem", fs::copy_options::overwrite_existing);
  fs::copy_file(pki("server2.key"), dir + "/live.key", fs::copy_options::overwrite_existing);
  EXPECT_TRUE(ts.server->Reload(&report)) << report;
  EXPECT_NE(report.find("TLS: reloaded CN = cathplan-server-2"), std::string::npos) << report;
  std::string seen;
  while (std::chrono::steady_clock::now() < until && (seen = ServerCommonName(address, good)) != "cathplan-server-2") {
    EXPECT_EQ(seen, "cathplan-server");  // the old one until the provider re-reads, never a failure
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_EQ(seen, "cathplan-server-2");

  {
    std::lock_guard<std::mutex> lock(mu);
    release = true;
  }
  cv.notify_all();
  stream.join();
  EXPECT_TRUE(plan_status.ok()) << plan_status.error_message();
  EXPECT_GT(plan.steps_size(), 0);
  EXPECT_GT(progress, 0);
  EXPECT_TRUE(Equilibrium(*streaming).ok());  // its connection is still the old handshake's
}

// A reload of the token file revokes a token at once; a broken file leaves the tokens in use.
TEST(Security, AReloadOfTheTokenFileRevokesATokenAndABrokenOneChangesNothing) {
  const Pki& pki = Pki::Get();
  const std::string dir = pki.dir + "/token-reload";
  fs::create_directories(dir);
  const std::string file = dir + "/tokens";
  WriteText(file, ReadText(pki("tokens")));
  server::ServerOptions o = TestOptions();
  o.token_file = file;
  TestServer ts(o);
  ASSERT_TRUE(ts.server);
  auto query = ConnectWith(ts.server->address(), {"", "", "", pki.query_token});
  auto admin = ConnectWith(ts.server->address(), {"", "", "", pki.admin_token});
  ASSERT_TRUE(Equilibrium(*query).ok());
  WriteText(file, "admin admin " + pki.admin_token + "\nbroken\n");
  std::string report;
  EXPECT_FALSE(ts.server->Reload(&report));
  EXPECT_EQ(report, "tokens: not reloaded, the tokens in use stay: " + file +
                        " line 2: expected NAME ROLE TOKEN separated by spaces, found 1 field");
  EXPECT_TRUE(Equilibrium(*query).ok());
  WriteText(file, "admin admin " + pki.admin_token + "\n");
  EXPECT_TRUE(ts.server->Reload(&report)) << report;
  EXPECT_EQ(report, "tokens: reloaded 1 (0 query, 1 admin) from " + file);
  EXPECT_EQ(Equilibrium(*query).error_code(), grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_TRUE(Equilibrium(*admin).ok());
}

TEST(Security, BadTlsFilesStopTheStartNamingTheFile) {
  const Pki& pki = Pki::Get();
  const struct {
    std::string cert, key, ca, message;
  } cases[] = {
      {pki("server.pem"), pki("client.key"), "", "--tls-key " + pki("client.key") + " is not the key of --tls-cert " + pki("server.pem")},
      {pki("expired-client.pem"), pki("expired-client.key"), "", "--tls-cert " + pki("expired-client.pem") +
                                                                     ": the certificate expired (Jan  2 00:00:00 2020 GMT)"},
      {pki("server.key"), pki("server.key"), "", "--tls-cert " + pki("server.key") + ": no PEM certificate in the file"},
      {pki("server.pem"), pki("server.pem"), "", "--tls-key " + pki("server.pem") + ": no PEM private key in the file"},
      {pki("server.pem"), pki("server.key"), pki("tokens"), "--tls-client-ca " + pki("tokens") + ": no PEM certificate in the file"},
      {pki("server.pem"), "", "", "--tls-cert needs --tls-key"},
      {"", "", pki("ca.pem"), "--tls-client-ca (mutual TLS) needs --tls-cert and --tls-key"},
  };
  for (const auto& c : cases) {
    server::ServerOptions o = TestOptions();
    o.tls_cert = c.cert;
    o.tls_key = c.key;
    o.tls_client_ca = c.ca;
    std::string error;
    EXPECT_EQ(server::Server::Start(o, &error), nullptr);
    EXPECT_EQ(error.substr(0, c.message.size()), c.message);
  }
}

// ---------------------------------------------------------------------------------------
// The server program: start-up rules, the log, SIGHUP.

// cathplan_test_server in a process of its own, its stderr in a file.
class ServerProcess {
 public:
  ServerProcess(const std::string& dir, std::vector<std::string> flags) : log_(dir + "/server.log") {
    port_file_ = dir + "/port";
    fs::remove(port_file_);
    std::vector<std::string> args = {CATHPLAN_TEST_SERVER, "--port-file", port_file_};
    args.insert(args.end(), flags.begin(), flags.end());
    std::vector<char*> argv;
    for (std::string& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_addopen(&actions, 2, log_.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600);
    posix_spawn_file_actions_addopen(&actions, 1, "/dev/null", O_WRONLY, 0);
    if (posix_spawn(&pid_, argv[0], &actions, nullptr, argv.data(), environ) != 0) pid_ = -1;
    posix_spawn_file_actions_destroy(&actions);
  }
  ~ServerProcess() {
    if (pid_ > 0 && exit_code_ < 0) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
    }
  }

  /// The port once serving, or 0 when the process ended first or took too long.
  int WaitForPort() {
    const auto until = std::chrono::steady_clock::now() + kPatience;
    while (std::chrono::steady_clock::now() < until) {
      if (fs::exists(port_file_)) return std::stoi(ReadText(port_file_));
      if (Exited()) return 0;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return 0;
  }
  bool Exited() {
    if (exit_code_ >= 0) return true;
    int status = 0;
    if (::waitpid(pid_, &status, WNOHANG) != pid_) return false;
    exit_code_ = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    return true;
  }
  /// The exit status, after at most kPatience (-1 when still running).
  int Wait() {
    const auto until = std::chrono::steady_clock::now() + kPatience;
    while (!Exited() && std::chrono::steady_clock::now() < until) std::this_thread::sleep_for(std::chrono::milliseconds(10));
    return exit_code_;
  }
  void Signal(int signo) { ::kill(pid_, signo); }
  std::string Log() const { return ReadText(log_); }
  /// Waits until the log holds `text`.
  bool WaitForLog(const std::string& text) {
    const auto until = std::chrono::steady_clock::now() + kPatience;
    while (std::chrono::steady_clock::now() < until) {
      if (Log().find(text) != std::string::npos) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return false;
  }

 private:
  std::string log_, port_file_;
  pid_t pid_ = -1;
  int exit_code_ = -1;
};

std::string ProcessDir(const std::string& name) {
  const std::string dir = Pki::Get().dir + "/" + name;
  fs::create_directories(dir);
  return dir;
}

TEST(ServerProgram, ANonLoopbackAddressWithoutTlsAndTokensExits2SayingWhatIsMissing) {
  const Pki& pki = Pki::Get();
  const std::string dir = ProcessDir("open");
  const std::vector<std::string> tls = {"--tls-cert", pki("server.pem"), "--tls-key", pki("server.key")};
  const std::vector<std::string> tokens = {"--token-file", pki("tokens")};
  const struct {
    std::vector<std::string> flags;
    std::string message;
  } cases[] = {
      {{}, "cathplan serve: --listen 0.0.0.0:0 is not a loopback address: serving it needs TLS (--tls-cert, "
           "--tls-key) and tokens (--token-file) (--insecure serves it without)\n"},
      {tokens, "cathplan serve: --listen 0.0.0.0:0 is not a loopback address: serving it needs TLS (--tls-cert, "
               "--tls-key) (--insecure serves it without)\n"},
      {tls, "cathplan serve: --listen 0.0.0.0:0 is not a loopback address: serving it needs tokens (--token-file) "
            "(--insecure serves it without)\n"},
  };
  for (const auto& c : cases) {
    std::vector<std::string> flags = {"--listen", "0.0.0.0:0"};
    flags.insert(flags.end(), c.flags.begin(), c.flags.end());
    ServerProcess p(dir, flags);
    EXPECT_EQ(p.Wait(), 2);
    EXPECT_EQ(p.Log(), c.message);
  }
}

TEST(ServerProgram, InsecureStartsOnAnyAddressAndWarnsAtEveryStart) {
  const std::string dir = ProcessDir("insecure");
  for (int start = 0; start < 2; ++start) {
    ServerProcess p(dir, {"--listen", "0.0.0.0:0", "--insecure", "--quiet"});
    const int port = p.WaitForPort();
    ASSERT_GT(port, 0) << p.Log();
    EXPECT_NE(p.Log().find("cathplan serve: warning: --insecure: serving 0.0.0.0:0 without TLS (--tls-cert, "
                           "--tls-key) and tokens (--token-file): anyone who can reach the port can read the "
                           "traffic or use the service\n"),
              std::string::npos)
        << p.Log();
    EXPECT_TRUE(Equilibrium(*ConnectWith("127.0.0.1:" + std::to_string(port), {})).ok());
    p.Signal(SIGTERM);
    EXPECT_EQ(p.Wait(), 0);
  }
  // With both it needs no --insecure, and says nothing of it.
  const Pki& pki = Pki::Get();
  ServerProcess p(dir, {"--listen", "0.0.0.0:0", "--tls-cert", pki("server.pem"), "--tls-key", pki("server.key"),
                        "--token-file", pki("tokens")});
  ASSERT_GT(p.WaitForPort(), 0) << p.Log();
  EXPECT_EQ(p.Log().find("warning"), std::string::npos) << p.Log();
  p.Signal(SIGTERM);
  EXPECT_EQ(p.Wait(), 0);
}

TEST(ServerProgram, AMalformedTokenFileStopsTheStartNamingTheLine) {
  const std::string dir = ProcessDir("malformed");
  WriteText(dir + "/tokens", "# lab tokens\nalice admin 0123456789abcdef-alice\nbob querry 0123456789abcdef-bob\n");
  ServerProcess p(dir, {"--listen", "127.0.0.1:0", "--token-file", dir + "/tokens"});
  EXPECT_EQ(p.Wait(), 2);
  EXPECT_EQ(p.Log(), "cathplan serve: " + dir + "/tokens line 3 (bob): ROLE must be 'query' or 'admin'\n");
}

// The log names tokens by their names; no token appears in it, right or wrong.
TEST(ServerProgram, TheLogNamesTheTokenNeverShowsIt) {
  const Pki& pki = Pki::Get();
  const std::string dir = ProcessDir("log");
  ServerProcess p(dir, {"--listen", "127.0.0.1:0", "--tls-cert", pki("server.pem"), "--tls-key", pki("server.key"),
                        "--tls-client-ca", pki("ca.pem"), "--token-file", pki("tokens")});
  const int port = p.WaitForPort();
  ASSERT_GT(port, 0) << p.Log();
  const std::string address = "127.0.0.1:" + std::to_string(port);
  const std::string wrong = "wrong-token-0123456789abcdef";
  EXPECT_TRUE(Equilibrium(*ConnectWith(address, Good(pki.query_token))).ok());
  std::string id;
  EXPECT_TRUE(ConnectWith(address, Good(pki.admin_token))->PutModel(CatheterVariant(20), &id, kCall).ok());
  EXPECT_EQ(ConnectWith(address, Good(pki.query_token))->PutModel(CatheterVariant(21), &id, kCall).error_code(),
            grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(Equilibrium(*ConnectWith(address, Good(wrong))).error_code(), grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_EQ(Equilibrium(*ConnectWith(address, Good("Bearer " + wrong))).error_code(), grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_EQ(Equilibrium(*ConnectWith(address, Good(""))).error_code(), grpc::StatusCode::UNAUTHENTICATED);
  p.Signal(SIGHUP);
  EXPECT_TRUE(p.WaitForLog("cathplan serve: SIGHUP: tokens: reloaded 2 (1 query, 1 admin) from " + pki("tokens")));
  p.Signal(SIGTERM);
  EXPECT_EQ(p.Wait(), 0);
  const std::string log = p.Log();
  EXPECT_NE(log.find("Equilibrium"), std::string::npos) << log;
  EXPECT_NE(log.find(" token=query STATUS_OK"), std::string::npos) << log;
  EXPECT_NE(log.find("PutModel "), std::string::npos) << log;
  EXPECT_NE(log.find(" token=admin"), std::string::npos) << log;
  EXPECT_NE(log.find("/cathplan.v1.CatheterPlanner/PutModel refused PERMISSION_DENIED from ipv4:127.0.0.1:"),
            std::string::npos) << log;
  EXPECT_NE(log.find(" token query: token 'query' has the role query; PutModel needs admin"), std::string::npos) << log;
  EXPECT_NE(log.find("refused UNAUTHENTICATED"), std::string::npos) << log;
  for (const std::string& token : {pki.admin_token, pki.query_token, wrong}) {
    EXPECT_EQ(log.find(token), std::string::npos) << "a token in the log:\n" << log;
    EXPECT_EQ(log.find(token.substr(0, 12)), std::string::npos) << "a part of a token in the log:\n" << log;
  }
}

TEST(ServerProgram, SighupReloadsTheCertificate) {
  const Pki& pki = Pki::Get();
  const std::string dir = ProcessDir("sighup");
  fs::copy_file(pki("server.pem"), dir + "/live.pem", fs::copy_options::overwrite_existing);
  fs::copy_file(pki("server.key"), dir + "/live.key", fs::copy_options::overwrite_existing);
  ServerProcess p(dir, {"--listen", "127.0.0.1:0", "--tls-cert", dir + "/live.pem", "--tls-key", dir + "/live.key",
                        "--token-file", pki("tokens"), "--quiet"});
  const int port = p.WaitForPort();
  ASSERT_GT(port, 0) << p.Log();
  const std::string address = "127.0.0.1:" + std::to_string(port);
  const Credentials good{pki("ca.pem"), "", "", pki.query_token};
  EXPECT_EQ(ServerCommonName(address, good), "cathplan-server");
  fs::copy_file(pki("server2.pem"), dir + "/live.pem", fs::copy_options::overwrite_existing);
  fs::copy_file(pki("server2.key"), dir + "/live.key", fs::copy_options::overwrite_existing);
  p.Signal(SIGHUP);
  EXPECT_TRUE(p.WaitForLog("cathplan serve: SIGHUP: TLS: reloaded CN = cathplan-server-2")) << p.Log();
  const auto until = std::chrono::steady_clock::now() + kPatience;
  std::string seen;
  while ((seen = ServerCommonName(address, good)) != "cathplan-server-2" && std::chrono::steady_clock::now() < until) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_EQ(seen, "cathplan-server-2");
  p.Signal(SIGTERM);
  EXPECT_EQ(p.Wait(), 0);
}

}  // namespace
}  // namespace cathplan::testing
