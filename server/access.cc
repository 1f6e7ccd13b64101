#include "server/access.h"

#include <openssl/crypto.h>
#include <openssl/evp.h>

#include <cctype>
#include <cstdio>
#include <fstream>
#include <iterator>
#include <sstream>

namespace cathplan::server {
namespace {

constexpr size_t kMinTokenLength = 16;
constexpr size_t kMaxNameLength = 64;
constexpr const char* kBearer = "Bearer ";

bool NameChar(char c) {
  return (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '.' || c == '_' ||
         c == '-';
}

// Printable ASCII without the space; '#' never reaches here (it starts a comment).
bool TokenChar(char c) { return c > ' ' && c < 0x7f; }

std::vector<std::string> Fields(const std::string& line) {
  std::vector<std::string> fields;
  size_t i = 0;
  while (i < line.size()) {
    while (i < line.size() && (line[i] == ' ' || line[i] == '\t')) ++i;
    if (i == line.size()) break;
    size_t j = i;
    while (j < line.size() && line[j] != ' ' && line[j] != '\t') ++j;
    fields.push_back(line.substr(i, j - i));
    i = j;
  }
  return fields;
}

// The method's short name, for messages ("/pkg.Service/Method" -> "Method").
std::string ShortName(const std::string& method) {
  const size_t slash = method.rfind('/');
  return slash == std::string::npos ? method : method.substr(slash + 1);
}

}  // namespace

const char* RoleName(Role role) {
  switch (role) {
    case Role::kPublic: return "public";
    case Role::kQuery: return "query";
    case Role::kAdmin: return "admin";
  }
  return "?";
}

const MethodRoles& DefaultMethodRoles() {
  static const MethodRoles roles = [] {
    MethodRoles r;
    const std::string planner = "/cathplan.v1.CatheterPlanner/";
    for (const char* m : {"Equilibrium", "Jacobian", "Plan", "EquilibriumBatch", "Replay", "Track",
                          "DesignExperiment", "Stabilize"}) {
      r[planner + m] = Role::kQuery;
    }
    // Read-only: a query client already computes with any model whose id it knows.
    r[planner + "GetModel"] = Role::kQuery;
    for (const char* m : {"PutModel", "Calibrate"}) r[planner + m] = Role::kAdmin;
    // Probes and load balancers ask without a token; a Watch is a stream a token holds.
    r["/grpc.health.v1.Health/Check"] = Role::kPublic;
    r["/grpc.health.v1.Health/Watch"] = Role::kQuery;
    r["/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo"] = Role::kQuery;
    return r;
  }();
  return roles;
}

// SHA-256, fetched from OpenSSL's default provider once: SHA256() fetches it again at every
// call (OpenSSL 3's method store: locks, hash tables, property matching), which on a server
// thread whose caches the solver has just filled costs several microseconds a call.
const EVP_MD* Sha256() {
  static EVP_MD* const md = EVP_MD_fetch(nullptr, "SHA256", nullptr);
  return md;
}

Digest TokenDigest(const std::string& token) {
  Digest d;
  unsigned int size = 0;
  const EVP_MD* md = Sha256();
  if (md == nullptr || EVP_Digest(token.data(), token.size(), d.data(), &size, md, nullptr) != 1 || size != d.size()) {
    std::fprintf(stderr, "cathplan serve: OpenSSL cannot compute SHA-256\n");
    std::abort();  // a broken installation, not an input
  }
  return d;
}

int ConstantTimeMatch(const Digest& presented, const std::vector<Digest>& digests) {
  // Equal digests of different tokens do not happen (SHA-256), and ParseTokenFile refuses
  // a token twice: at most one entry matches.
  int found = -1;
  for (size_t i = 0; i < digests.size(); ++i) {
    const int differ = CRYPTO_memcmp(presented.data(), digests[i].data(), presented.size()) != 0;
    const int mask = differ - 1;  // all ones when equal, zero when not
    found = (found & ~mask) | (static_cast<int>(i) & mask);
  }
  return found;
}

bool ParseTokenFile(const std::string& text, const std::string& path, std::vector<TokenEntry>* out,
                    std::string* error) {
  out->clear();
  std::map<std::string, int> name_line;
  std::map<Digest, std::string> digest_name;
  std::istringstream in(text);
  std::string line;
  int line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    const std::string where = path + " line " + std::to_string(line_no);
    const size_t hash = line.find('#');
    if (hash != std::string::npos) line.erase(hash);
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const std::vector<std::string> f = Fields(line);
    if (f.empty()) continue;
    if (f.size() != 3) {
      *error = where + ": expected NAME ROLE TOKEN separated by spaces, found " + std::to_string(f.size()) +
               (f.size() == 1 ? " field" : " fields");
      return false;
    }
    const std::string& name = f[0];
    bool name_ok = name.size() <= kMaxNameLength;
    for (char c : name) name_ok = name_ok && NameChar(c);
    if (!name_ok) {
      *error = where + ": NAME must be at most 64 letters, digits, '.', '_' or '-'";
      return false;
    }
    Role role;
    if (f[1] == "query") {
      role = Role::kQuery;
    } else if (f[1] == "admin") {
      role = Role::kAdmin;
    } else {
      *error = where + " (" + name + "): ROLE must be 'query' or 'admin'";
      return false;
    }
    const std::string& token = f[2];
    bool token_ok = true;
    for (char c : token) token_ok = token_ok && TokenChar(c);
    if (!token_ok) {
      *error = where + " (" + name + "): TOKEN must be printable ASCII without spaces or '#'";
      return false;
    }
    if (token.size() < kMinTokenLength) {
      *error = where + " (" + name + "): TOKEN must have at least " + std::to_string(kMinTokenLength) +
               " characters (it has " + std::to_string(token.size()) + ")";
      return false;
    }
    if (name_line.count(name)) {
      *error = where + ": the name '" + name + "' is taken (line " + std::to_string(name_line[name]) + ")";
      return false;
    }
    const Digest digest = TokenDigest(token);
    if (digest_name.count(digest)) {
      *error = where + " (" + name + "): the same token as '" + digest_name[digest] + "'";
      return false;
    }
    name_line[name] = line_no;
    digest_name[digest] = name;
    out->push_back({name, role, digest});
  }
  if (out->empty()) {
    *error = path + ": no tokens (a line is NAME ROLE TOKEN)";
    return false;
  }
  return true;
}

bool LoadTokenFile(const std::string& path, std::vector<TokenEntry>* out, std::string* error) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    *error = path + ": cannot read the token file";
    return false;
  }
  std::ostringstream text;
  text << in.rdbuf();
  return ParseTokenFile(text.str(), path, out, error);
}

AccessControl::AccessControl(std::vector<TokenEntry> tokens, MethodRoles roles, TokenLimits limits)
    : roles_(std::move(roles)), limits_(limits) {
  SetTokens(std::move(tokens));
}

void AccessControl::SetTokens(std::vector<TokenEntry> tokens) {
  auto table = std::make_shared<Table>();
  std::lock_guard<std::mutex> lock(table_mu_);
  for (TokenEntry& t : tokens) {
    std::shared_ptr<TokenState>& state = states_by_name_[t.name];
    if (!state) state = std::make_shared<TokenState>(t.name);
    table->digests.push_back(t.digest);
    table->roles.push_back(t.role);
    table->states.push_back(state);
  }
  table_ = std::move(table);
}

int AccessControl::token_count() const { return static_cast<int>(table()->digests.size()); }

std::shared_ptr<const AccessControl::Table> AccessControl::table() const {
  std::lock_guard<std::mutex> lock(table_mu_);
  return table_;
}

AccessControl::Decision AccessControl::Admit(const std::string& method, const std::string* authorization) {
  Decision d;
  const auto role_it = roles_.find(method);
  if (role_it != roles_.end() && role_it->second == Role::kPublic) return d;
  if (authorization == nullptr) {
    d.status = {grpc::StatusCode::UNAUTHENTICATED,
                "this server needs a token: send the metadata 'authorization: Bearer TOKEN' "
                "(the clients' --token-file or CATHPLAN_TOKEN)"};
    return d;
  }
  // The scheme is case-insensitive (RFC 7235); exactly one space before the token.
  const size_t prefix = std::char_traits<char>::length(kBearer);
  bool bearer = authorization->size() > prefix;
  for (size_t i = 0; bearer && i < prefix; ++i) {
    bearer = std::tolower(static_cast<unsigned char>((*authorization)[i])) ==
             std::tolower(static_cast<unsigned char>(kBearer[i]));
  }
  if (!bearer) {
    d.status = {grpc::StatusCode::UNAUTHENTICATED, "the authorization metadata must be 'Bearer TOKEN'"};
    return d;
  }
  const std::shared_ptr<const Table> t = table();
  const int index = ConstantTimeMatch(TokenDigest(authorization->substr(prefix)), t->digests);
  if (index < 0) {
    d.status = {grpc::StatusCode::UNAUTHENTICATED, "the token is not one of this server's tokens"};
    return d;
  }
  d.principal.state = t->states[index];
  d.principal.role = t->roles[index];
  const std::string& name = d.principal.name();
  if (role_it == roles_.end()) {
    d.status = {grpc::StatusCode::PERMISSION_DENIED,
                method + " is not in this server's method table: refused to every token (token '" + name + "')"};
    return d;
  }
  if (d.principal.role < role_it->second) {
    d.status = {grpc::StatusCode::PERMISSION_DENIED, "token '" + name + "' has the role " + RoleName(d.principal.role) +
                                                         "; " + ShortName(method) + " needs " +
                                                         RoleName(role_it->second)};
    return d;
  }
  TokenState& s = *d.principal.state;
  int held = s.in_flight.load(std::memory_order_relaxed);
  do {
    if (held >= limits_.max_in_flight) {
      d.status = {grpc::StatusCode::RESOURCE_EXHAUSTED,
                  "token '" + name + "' has " + std::to_string(held) + " requests in flight, its limit (" +
                      std::to_string(limits_.max_in_flight) + ", --token-max-in-flight)"};
      return d;
    }
  } while (!s.in_flight.compare_exchange_weak(held, held + 1, std::memory_order_relaxed));
  return d;
}

AccessControl::Decision AccessControl::AdmitCall(const std::string& method,
                                                 const std::multimap<grpc::string_ref, grpc::string_ref>& metadata) {
  const auto range = metadata.equal_range("authorization");
  if (range.first == range.second) return Admit(method, nullptr);
  if (std::next(range.first) != range.second) {
    Decision d;
    d.status = {grpc::StatusCode::UNAUTHENTICATED, "more than one authorization metadata entry"};
    return d;
  }
  const std::string value(range.first->second.data(), range.first->second.size());
  return Admit(method, &value);
}

void LogRefusal(const std::string& method, const AccessControl::Decision& decision, const std::string& peer) {
  const grpc::StatusCode code = decision.status.error_code();
  const std::string who = decision.principal.state ? " token " + decision.principal.name() : "";
  std::fprintf(stderr, "cathplan serve: %s refused %s from %s%s: %s\n", method.c_str(),
               code == grpc::StatusCode::UNAUTHENTICATED     ? "UNAUTHENTICATED"
               : code == grpc::StatusCode::PERMISSION_DENIED ? "PERMISSION_DENIED"
                                                             : "RESOURCE_EXHAUSTED",
               peer.c_str(), who.c_str(), decision.status.error_message().c_str());
}

void AccessControl::Release(const Principal& principal) {
  if (principal.state) principal.state->in_flight.fetch_sub(1, std::memory_order_relaxed);
}

void AccessControl::Record(const grpc::ServerContextBase* context, const Decision& decision) {
  std::lock_guard<std::mutex> lock(decisions_mu_);
  decisions_[context] = decision;
}

void AccessControl::Finish(const grpc::ServerContextBase* context) {
  Principal admitted;
  {
    std::lock_guard<std::mutex> lock(decisions_mu_);
    const auto it = decisions_.find(context);
    if (it == decisions_.end()) return;
    if (it->second.status.ok()) admitted = std::move(it->second.principal);
    decisions_.erase(it);
  }
  Release(admitted);
}

bool AccessControl::Refused(const grpc::ServerContextBase* context, grpc::Status* refusal) const {
  std::lock_guard<std::mutex> lock(decisions_mu_);
  const auto it = decisions_.find(context);
  if (it == decisions_.end() || it->second.status.ok()) return false;
  *refusal = it->second.status;
  return true;
}

bool AccessControl::Find(const grpc::ServerContextBase* context, Decision* out) const {
  std::lock_guard<std::mutex> lock(decisions_mu_);
  const auto it = decisions_.find(context);
  if (it == decisions_.end()) return false;
  *out = it->second;
  return true;
}

bool AccessControl::ReserveModel(const Principal& principal, std::string* why) {
  if (!principal.state) return true;
  std::atomic<int>& models = principal.state->models;
  int held = models.load(std::memory_order_relaxed);
  do {
    if (held >= limits_.max_models) {
      *why = "token '" + principal.name() + "' has put " + std::to_string(held) + " models, its limit (" +
             std::to_string(limits_.max_models) + ", --token-max-models)";
      return false;
    }
  } while (!models.compare_exchange_weak(held, held + 1, std::memory_order_relaxed));
  return true;
}

void AccessControl::UndoReserveModel(const Principal& principal) {
  if (principal.state) principal.state->models.fetch_sub(1, std::memory_order_relaxed);
}

}  // namespace cathplan::server
