#include "server/auth.h"

#include <openssl/crypto.h>
#include <openssl/evp.h>

#include <fstream>
#include <sstream>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "bandit/absl_compat.h"

namespace server {
namespace {

constexpr std::string_view kServicePrefix = "/bandit.v1.BanditService/";

// The only methods a serve token may call. Everything else is admin (fail closed).
constexpr std::string_view kServeMethods[] = {"Choose",   "Reward", "RewardStream",
                                              "Activate", "GetArm", "GetRegret"};

bool IsTokenChar(char c) { return c > 0x20 && c < 0x7f; }

}  // namespace

std::string_view RoleName(Role role) { return role == Role::kAdmin ? "admin" : "serve"; }

Role RequiredRole(std::string_view full_method) {
  if (full_method.substr(0, kServicePrefix.size()) != kServicePrefix) return Role::kAdmin;
  const std::string_view name = full_method.substr(kServicePrefix.size());
  for (std::string_view serve : kServeMethods) {
    if (name == serve) return Role::kServe;
  }
  return Role::kAdmin;
}

TokenTable::Digest TokenTable::Hash(std::string_view token) {
  Digest digest{};
  unsigned int size = 0;
  // SHA-256 cannot fail on in-memory input; a zero digest would match no real token anyway.
  EVP_Digest(token.data(), token.size(), digest.data(), &size, EVP_sha256(), nullptr);
  return digest;
}

absl::StatusOr<TokenTable> TokenTable::Parse(std::string_view text, std::string_view source) {
  TokenTable table;
  std::vector<int> line_of;  // line number of each entry, for the repeat error
  int line_number = 0;
  for (absl::string_view line : absl::StrSplit(bandit::Sv(text), '\n')) {
    ++line_number;
    auto bad = [&](std::string_view what) {
      return absl::InvalidArgumentError(
          absl::StrCat(bandit::Sv(source), " line ", line_number, ": ", bandit::Sv(what)));
    };
    const absl::string_view stripped = absl::StripAsciiWhitespace(line);
    if (stripped.empty() || stripped.front() == '#') continue;
    std::vector<absl::string_view> fields =
        absl::StrSplit(stripped, absl::ByAnyChar(" \t"), absl::SkipEmpty());
    if (fields.size() != 2) {
      return bad(absl::StrCat("want \"ROLE TOKEN\" (2 fields), got ", fields.size(), " fields"));
    }
    Role role;
    if (fields[0] == "serve") {
      role = Role::kServe;
    } else if (fields[0] == "admin") {
      role = Role::kAdmin;
    } else {
      // The role field is not secret, but it may be a token pasted in the wrong column: do not
      // echo it either.
      return bad("role must be serve or admin");
    }
    const std::string_view token(fields[1].data(), fields[1].size());
    for (char c : token) {
      if (!IsTokenChar(c)) return bad("token has a character outside printable ASCII");
    }
    if (token.size() < kMinTokenLength) {
      return bad(absl::StrCat("token is shorter than ", kMinTokenLength, " characters"));
    }
    const Digest digest = Hash(token);
    for (size_t i = 0; i < table.entries_.size(); ++i) {
      if (table.entries_[i].digest == digest) {
        return bad(absl::StrCat("token repeats the one on line ", line_of[i]));
      }
    }
    table.entries_.push_back({digest, role});
    line_of.push_back(line_number);
  }
  return table;
}

absl::StatusOr<TokenTable> TokenTable::Load(const std::string& path, std::string_view field) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    return absl::NotFoundError(absl::StrCat(bandit::Sv(field), ": cannot read ", path));
  }
  std::stringstream text;
  text << in.rdbuf();
  absl::StatusOr<TokenTable> table = Parse(text.str(), absl::StrCat(bandit::Sv(field), " ", path));
  if (!table.ok()) return table.status();
  if (table->empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat(bandit::Sv(field), " ", path, " holds no token"));
  }
  return table;
}

void TokenTable::Add(Role role, std::string_view token) {
  const Digest digest = Hash(token);
  for (Entry& e : entries_) {
    if (e.digest == digest) {
      if (role == Role::kAdmin) e.role = Role::kAdmin;
      return;
    }
  }
  entries_.push_back({digest, role});
}

std::optional<Role> TokenTable::Lookup(std::string_view token) const {
  const Digest digest = Hash(token);
  // Every entry is compared in full (CRYPTO_memcmp does not stop at the first difference) and the
  // result is folded in with masks, without a branch on the outcome.
  int role_bits = 0;
  for (const Entry& e : entries_) {
    const int equal = CRYPTO_memcmp(e.digest.data(), digest.data(), digest.size()) == 0;
    role_bits |= -equal & static_cast<int>(e.role);
  }
  if (role_bits == 0) return std::nullopt;
  return (role_bits & static_cast<int>(Role::kAdmin)) ? Role::kAdmin : Role::kServe;
}

absl::Status Authorize(const TokenTable& tokens, std::optional<std::string_view> authorization,
                       std::string_view full_method) {
  if (tokens.empty()) return absl::OkStatus();
  if (!authorization.has_value()) {
    return absl::UnauthenticatedError(
        "missing authorization metadata (want \"authorization: Bearer <token>\")");
  }
  constexpr std::string_view kBearer = "Bearer ";
  if (authorization->substr(0, kBearer.size()) != kBearer) {
    return absl::UnauthenticatedError("authorization metadata is not \"Bearer <token>\"");
  }
  const std::optional<Role> role = tokens.Lookup(authorization->substr(kBearer.size()));
  if (!role.has_value()) return absl::UnauthenticatedError("authorization token not accepted");
  const Role needed = RequiredRole(full_method);
  if (needed == Role::kAdmin && *role != Role::kAdmin) {
    return absl::PermissionDeniedError(absl::StrCat(bandit::Sv(full_method),
                                                    " needs the admin role; the token has role ",
                                                    bandit::Sv(RoleName(*role))));
  }
  return absl::OkStatus();
}

}  // namespace server
