// Bearer-token roles of the BanditService: which role an RPC needs, the table of accepted tokens
// (a tokens file "ROLE TOKEN" per line, plus the legacy api_tokens as admin tokens), and the
// verdict for one call. No gRPC here: the adapter (server/grpc_service.cc) hands over the
// "authorization" metadata value and the call's full method name and converts the status.
//
// Roles: `serve` is what the serving application calls on every page view and click: Choose,
// Reward, RewardStream, Activate (the application reports that a deferred item was shown, so it
// belongs with Reward), GetRegret and GetArm (read-only reports dashboards poll). `admin` may call
// everything: model management (Create/Update/Delete/Get/ListModels, ImportModel), the
// decision-log export (it contains every context the service saw) and Drain. The table fails
// closed: a method that is not listed as serve, including any RPC added later, is admin-only.
// grpc.health.v1.Health and server reflection are separate services that never ask; they stay
// open so load balancers and probes work without a token (they reveal only the API's shape).
//
// Tokens are never logged or echoed in an error: parse errors name the line number only.
// Matching compares SHA-256 digests against every entry with no early exit, so the time taken
// does not depend on which token matched, how much of it matched, or the tokens' lengths.
//
// Threading: a TokenTable is immutable after Parse/Load; Lookup and Authorize may be called
// concurrently from any thread.
#ifndef SERVER_AUTH_H_
#define SERVER_AUTH_H_

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace server {

// admin includes every right of serve.
enum class Role { kServe = 1, kAdmin = 2 };

// "serve" / "admin".
std::string_view RoleName(Role role);

// The role a call of `full_method` ("/bandit.v1.BanditService/Choose") needs. kServe for the six
// serving methods above; kAdmin for anything else, whatever the string (fail closed).
Role RequiredRole(std::string_view full_method);

// Tokens shorter than this are refused when a tokens file is parsed (guessable).
inline constexpr size_t kMinTokenLength = 16;

class TokenTable {
 public:
  // An empty table: authentication disabled.
  TokenTable() = default;

  // Parses a tokens file's text. Each line is blank, a comment (first non-blank character '#'),
  // or "ROLE TOKEN" separated by spaces or tabs, ROLE one of serve / admin, TOKEN printable ASCII
  // without spaces and at least kMinTokenLength characters. A token may appear only once.
  // `source` names the file in errors. Errors: InvalidArgument "<source> line N: <what is
  // wrong>" (never the token itself).
  static absl::StatusOr<TokenTable> Parse(std::string_view text, std::string_view source);

  // Reads and parses the file at `path`; errors name `field` ("config.tokens_file"):
  // NotFound when it cannot be read, InvalidArgument as Parse, and InvalidArgument when the file
  // holds no token at all (an empty file must not silently turn authentication off).
  static absl::StatusOr<TokenTable> Load(const std::string& path, std::string_view field);

  // Adds `token` with `role` (the legacy api_tokens, as kAdmin). No length rule: existing
  // configs keep working. An exact repeat of a token already present is ignored for the role it
  // already has and upgraded to kAdmin when `role` is kAdmin.
  void Add(Role role, std::string_view token);

  bool empty() const { return entries_.empty(); }
  size_t size() const { return entries_.size(); }

  // The role of `token`, or nullopt. Constant time in the sense of the file comment.
  std::optional<Role> Lookup(std::string_view token) const;

 private:
  using Digest = std::array<uint8_t, 32>;
  struct Entry {
    Digest digest;
    Role role;
  };
  static Digest Hash(std::string_view token);

  std::vector<Entry> entries_;
};

// The verdict for one call. `authorization` is the value of the call's "authorization" metadata
// (nullopt when absent). OK when `tokens` is empty (authentication disabled), or the value is
// "Bearer <token>" for a token whose role covers RequiredRole(full_method). Errors:
// Unauthenticated when the metadata is missing, not a Bearer value, or the token is unknown;
// PermissionDenied (naming the method and the role it needs) for a serve token on an admin RPC.
absl::Status Authorize(const TokenTable& tokens, std::optional<std::string_view> authorization,
                       std::string_view full_method);

}  // namespace server

#endif  // SERVER_AUTH_H_
