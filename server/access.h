// Who may call what (interfaces.md § Security): the tokens of --token-file, the role each
// method needs, and what one token may hold at once.
//
// Every call is checked from its `authorization: Bearer TOKEN` metadata before the
// handler's body runs: by the handler itself for the planner's methods (service.cc,
// Call::Run, CatheterPlannerService::CheckedByHandler) and by a server interceptor
// (AccessInterceptorFactory) for the others (gRPC's health and reflection):
//   the method needs no token (health Check)          -> admitted, no token
//   no or malformed authorization metadata            -> UNAUTHENTICATED
//   a token that is none of the file's                -> UNAUTHENTICATED
//   a method missing from the method table            -> PERMISSION_DENIED (deny by default)
//   a role below the method's                         -> PERMISSION_DENIED
//   the token's requests in flight at its limit        -> RESOURCE_EXHAUSTED naming the limit
// A token is compared in constant time: its SHA-256 against every stored digest, each with
// CRYPTO_memcmp, with no early exit (ConstantTimeMatch). The token itself is never kept,
// never logged and never put in a message; logs and messages name the token's NAME.
//
// Why not gRPC's AuthMetadataProcessor: the processor runs only on secure credentials
// (TLS), while tokens are checked on plaintext loopback too and under --insecure. Why the
// handlers decide for the planner's methods: they run on the call's own thread and live
// exactly as long as the call (so they count requests in flight), and a call that has no
// interceptor is spared gRPC 1.51's interception machinery (every batch of ops through the
// interceptors and an extra completion-queue round trip). The interceptor stays for the
// services that are not ours; a C++ server interceptor cannot end a call itself (gRPC
// 1.51), so it records its decision here, the interceptor sets the refusal as the call's
// status, and a handler of ours that it did intercept (one missing from CheckedByHandler)
// takes that recorded decision instead of deciding again.
#pragma once

#include <array>
#include <atomic>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <string>
#include <unordered_map>
#include <vector>

#include <grpcpp/grpcpp.h>
#include <grpcpp/support/server_interceptor.h>

namespace cathplan::server {

/// What a method needs. kPublic: no token at all.
enum class Role { kPublic = 0, kQuery = 1, kAdmin = 2 };

const char* RoleName(Role role);

/// Full gRPC method names ("/cathplan.v1.CatheterPlanner/Equilibrium") -> the role they
/// need. A method not in the table is refused to every token.
using MethodRoles = std::map<std::string, Role>;

/// The server's table: query: Equilibrium, Jacobian, Plan, EquilibriumBatch, Replay, Track,
/// DesignExperiment, Stabilize, GetModel, health Watch, reflection; admin: those and PutModel, Calibrate; public: health
/// Check. (Replay, Track and Calibrate are listed before they exist, so that they are
/// covered when they land.)
const MethodRoles& DefaultMethodRoles();

using Digest = std::array<unsigned char, 32>;  // SHA-256

Digest TokenDigest(const std::string& token);

/// The index of the entry of `digests` equal to `presented`, or -1. Time independent of
/// the contents: every entry is compared (CRYPTO_memcmp over 32 bytes) and the index is
/// chosen without a branch on the outcome.
int ConstantTimeMatch(const Digest& presented, const std::vector<Digest>& digests);

/// One line of a token file, the token kept only as its digest.
struct TokenEntry {
  std::string name;
  Role role = Role::kQuery;
  Digest digest{};
};

/// Parses a token file: `NAME ROLE TOKEN` a line, separated by spaces or tabs; `#` starts a
/// comment; blank lines are skipped. NAME: letters, digits, `.`, `_`, `-` (at most 64);
/// ROLE: `query` or `admin`; TOKEN: at least 16 printable ASCII characters without spaces or
/// `#`. Names and tokens are unique; at least one token. False with "PATH line N: why" in
/// *error (the line's name when it has one, never its token).
bool ParseTokenFile(const std::string& text, const std::string& path, std::vector<TokenEntry>* out,
                    std::string* error);

/// Reads and parses the file.
bool LoadTokenFile(const std::string& path, std::vector<TokenEntry>* out, std::string* error);

/// What one token may hold at once.
struct TokenLimits {
  int max_in_flight = 8;  // requests running (streams open), --token-max-in-flight
  int max_models = 100;   // models it put in the store, --token-max-models
};

class AccessControl {
 public:
  /// The counters of one token name; they outlive a reload of the token file.
  struct TokenState {
    explicit TokenState(std::string n) : name(std::move(n)) {}
    const std::string name;
    std::atomic<int> in_flight{0};
    std::atomic<int> models{0};
  };

  /// The caller of an admitted call: null `state` for a method that needs no token.
  struct Principal {
    std::shared_ptr<TokenState> state;
    Role role = Role::kPublic;
    const std::string& name() const { return state->name; }
  };

  /// The interceptor's decision about one call.
  struct Decision {
    grpc::Status status;  // OK: admitted
    Principal principal;
  };

  AccessControl(std::vector<TokenEntry> tokens, MethodRoles roles, TokenLimits limits);

  /// Swaps in a new set of tokens (SIGHUP); calls already admitted keep running, a token
  /// name that stays keeps its counters.
  void SetTokens(std::vector<TokenEntry> tokens);
  int token_count() const;

  /// Decides on a call of `method` with the value of its authorization metadata (null when
  /// absent); claims a slot of the token's requests in flight when it admits.
  Decision Admit(const std::string& method, const std::string* authorization);
  /// The same from a call's metadata: more than one authorization entry is UNAUTHENTICATED.
  Decision AdmitCall(const std::string& method, const std::multimap<grpc::string_ref, grpc::string_ref>& metadata);
  /// Gives back the slot of an admitted call.
  void Release(const Principal& principal);

  /// The decisions of calls in progress, by their ServerContext.
  void Record(const grpc::ServerContextBase* context, const Decision& decision);
  /// False when no decision was recorded for `context` (a refusal, by default).
  bool Find(const grpc::ServerContextBase* context, Decision* out) const;
  /// True, with the refusal, when the call's recorded decision refused it.
  bool Refused(const grpc::ServerContextBase* context, grpc::Status* refusal) const;
  /// The call ended: its decision is dropped, an admitted call's slot given back.
  void Finish(const grpc::ServerContextBase* context);

  /// PutModel's share of the store: false (a message naming the limit in *why) when the
  /// token holds its limit of models. Undo gives back a reservation that stored nothing.
  bool ReserveModel(const Principal& principal, std::string* why);
  void UndoReserveModel(const Principal& principal);

  const TokenLimits& limits() const { return limits_; }

 private:
  struct Table {
    std::vector<Digest> digests;
    std::vector<Role> roles;
    std::vector<std::shared_ptr<TokenState>> states;
  };
  std::shared_ptr<const Table> table() const;

  const MethodRoles roles_;
  const TokenLimits limits_;
  mutable std::mutex table_mu_;
  std::shared_ptr<const Table> table_;
  std::map<std::string, std::shared_ptr<TokenState>> states_by_name_;  // under table_mu_

  mutable std::mutex decisions_mu_;
  std::unordered_map<const grpc::ServerContextBase*, Decision> decisions_;
};

/// The log line of a refused call on stderr: method, status, peer, token name, message.
void LogRefusal(const std::string& method, const AccessControl::Decision& decision, const std::string& peer);

/// The interceptor of every call but those of `checked_by_handler` (full method names; see
/// the file comment). `log`: LogRefusal for every call it refuses.
std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface> AccessInterceptorFactory(
    std::shared_ptr<AccessControl> access, bool log, std::set<std::string> checked_by_handler);

}  // namespace cathplan::server
