// server/auth.h: the method -> role table (fail closed), tokens-file parsing (errors name the
// line, never the token), lookup, and the verdict of one call. Also the listener rule of
// server/config.h (a non-loopback address needs TLS, tokens or allow_insecure).
#include "server/auth.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdlib>
#include <fstream>
#include <set>
#include <string>

#include "absl/strings/str_cat.h"
#include "bandit/v1/bandit.grpc.pb.h"
#include "google/protobuf/descriptor.h"
#include "server/config.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testing::AllOf;
using ::testing::HasSubstr;
using ::testing::Not;
using ::testutil::IsOk;
using ::testutil::StatusIs;

constexpr char kServeToken[] = "serve-token-0123456789abcdef";
constexpr char kAdminToken[] = "admin-token-0123456789abcdef";

std::string Full(const std::string& method) { return "/bandit.v1.BanditService/" + method; }

TEST(RequiredRoleTest, OnlyTheSixServingMethodsAreServe) {
  const google::protobuf::ServiceDescriptor* service =
      bandit::v1::ChooseRequest::descriptor()->file()->FindServiceByName("BanditService");
  ASSERT_NE(service, nullptr);
  const std::set<std::string> serve = {"Choose",   "Reward", "RewardStream",
                                       "Activate", "GetArm", "GetRegret"};
  int serve_seen = 0;
  for (int i = 0; i < service->method_count(); ++i) {
    const std::string name = service->method(i)->name();
    const Role want = serve.count(name) ? Role::kServe : Role::kAdmin;
    serve_seen += want == Role::kServe;
    EXPECT_EQ(RequiredRole(Full(name)), want) << name;
  }
  EXPECT_EQ(serve_seen, 6) << "a serving method was renamed or removed from the API";
}

TEST(RequiredRoleTest, AnythingNotListedIsAdmin) {
  for (const std::string& method :
       {Full("CreateGroup"), Full("DeleteGroup"), Full("choose"), Full("Choose/"), Full(""),
        std::string("/other.v1.Service/Choose"), std::string("Choose"),
        std::string("/bandit.v1.BanditServiceX/Choose"), std::string("")}) {
    EXPECT_EQ(RequiredRole(method), Role::kAdmin) << method;
  }
}

TEST(TokenTableTest, ParsesRolesCommentsBlankLinesTabsAndCrlf) {
  absl::StatusOr<TokenTable> table =
      TokenTable::Parse(absl::StrCat("# tokens\n\n  serve ", kServeToken, "\r\n\tadmin\t",
                                     kAdminToken, "   \n   # indented comment\n"),
                        "tokens");
  ASSERT_THAT(table, IsOk());
  EXPECT_EQ(table->size(), 2u);
  EXPECT_EQ(table->Lookup(kServeToken), Role::kServe);
  EXPECT_EQ(table->Lookup(kAdminToken), Role::kAdmin);
}

TEST(TokenTableTest, LookupMatchesWholeTokensOnly) {
  absl::StatusOr<TokenTable> table =
      TokenTable::Parse(absl::StrCat("serve ", kServeToken, "\n"), "tokens");
  ASSERT_THAT(table, IsOk());
  const std::string token = kServeToken;
  EXPECT_EQ(table->Lookup(""), std::nullopt);
  EXPECT_EQ(table->Lookup(token.substr(0, token.size() - 1)), std::nullopt);
  EXPECT_EQ(table->Lookup(token + "x"), std::nullopt);
  EXPECT_EQ(table->Lookup(" " + token), std::nullopt);
  std::string flipped = token;
  flipped[0] ^= 1;
  EXPECT_EQ(table->Lookup(flipped), std::nullopt);
}

TEST(TokenTableTest, BadLinesNameTheLineAndNeverTheToken) {
  const std::string secret = "s3cret-value-that-must-not-leak";
  struct Case {
    std::string line;
    std::string says;
  };
  const Case cases[] = {
      {"serve " + secret + " extra", "2 fields"},
      {secret, "2 fields"},
      {secret + " " + secret, "role must be serve or admin"},
      {"Serve " + secret, "role must be serve or admin"},
      {"serve " + secret.substr(0, 10), "shorter than 16"},
      {"serve " + secret + "\x01", "printable ASCII"},
      {"admin " + secret + "\xc3\xa9", "printable ASCII"},
  };
  for (const Case& c : cases) {
    absl::StatusOr<TokenTable> table =
        TokenTable::Parse("# header\n\nadmin " + std::string(kAdminToken) + "\n" + c.line + "\n",
                          "config.tokens_file /etc/t");
    EXPECT_THAT(table,
                StatusIs(absl::StatusCode::kInvalidArgument,
                         AllOf(HasSubstr("config.tokens_file /etc/t line 4: "), HasSubstr(c.says),
                               Not(HasSubstr(secret.substr(0, 10))), Not(HasSubstr(kAdminToken)))))
        << c.line;
  }
}

TEST(TokenTableTest, ARepeatedTokenIsAnErrorNamingBothLines) {
  absl::StatusOr<TokenTable> table = TokenTable::Parse(
      absl::StrCat("serve ", kServeToken, "\nadmin ", kServeToken, "\n"), "tokens");
  EXPECT_THAT(table, StatusIs(absl::StatusCode::kInvalidArgument,
                              AllOf(HasSubstr("line 2: token repeats the one on line 1"),
                                    Not(HasSubstr(kServeToken)))));
}

class TempFile {
 public:
  explicit TempFile(const std::string& text) {
    char name[] = "/tmp/auth_test_XXXXXX";
    const int fd = mkstemp(name);
    close(fd);
    path_ = name;
    std::ofstream(path_) << text;
  }
  ~TempFile() { unlink(path_.c_str()); }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

TEST(TokenTableTest, LoadRefusesAMissingFileAndAFileWithoutTokens) {
  EXPECT_THAT(TokenTable::Load("/nonexistent/tokens", "config.tokens_file"),
              StatusIs(absl::StatusCode::kNotFound,
                       HasSubstr("config.tokens_file: cannot read /nonexistent/tokens")));
  TempFile empty("# no tokens yet\n\n");
  EXPECT_THAT(TokenTable::Load(empty.path(), "config.tokens_file"),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("holds no token")));
  TempFile good(absl::StrCat("admin ", kAdminToken, "\n"));
  absl::StatusOr<TokenTable> table = TokenTable::Load(good.path(), "config.tokens_file");
  ASSERT_THAT(table, IsOk());
  EXPECT_EQ(table->Lookup(kAdminToken), Role::kAdmin);
}

TEST(TokenTableTest, AddedLegacyTokensAreAdminAndUpgradeARepeat) {
  absl::StatusOr<TokenTable> table =
      TokenTable::Parse(absl::StrCat("serve ", kServeToken, "\n"), "tokens");
  ASSERT_THAT(table, IsOk());
  table->Add(Role::kAdmin, "short");  // legacy api_tokens have no length rule
  EXPECT_EQ(table->Lookup("short"), Role::kAdmin);
  table->Add(Role::kAdmin, kServeToken);
  EXPECT_EQ(table->Lookup(kServeToken), Role::kAdmin);
  EXPECT_EQ(table->size(), 2u);
}

TEST(AuthorizeTest, EmptyTableLetsEverythingThrough) {
  EXPECT_THAT(Authorize(TokenTable(), std::nullopt, Full("DeleteModel")), IsOk());
}

TEST(AuthorizeTest, TheMatrixOfTokenAndMethod) {
  absl::StatusOr<TokenTable> table = TokenTable::Parse(
      absl::StrCat("serve ", kServeToken, "\nadmin ", kAdminToken, "\n"), "tokens");
  ASSERT_THAT(table, IsOk());
  const std::string serve_header = std::string("Bearer ") + kServeToken;
  const std::string admin_header = std::string("Bearer ") + kAdminToken;
  for (const std::string& method : {Full("Choose"), Full("Activate")}) {
    EXPECT_THAT(Authorize(*table, std::nullopt, method),
                StatusIs(absl::StatusCode::kUnauthenticated, HasSubstr("missing")));
    EXPECT_THAT(Authorize(*table, std::string_view("Bearer nope-nope-nope-nope"), method),
                StatusIs(absl::StatusCode::kUnauthenticated, HasSubstr("not accepted")));
    EXPECT_THAT(Authorize(*table, std::string_view(kServeToken), method),
                StatusIs(absl::StatusCode::kUnauthenticated, HasSubstr("Bearer")));
    EXPECT_THAT(Authorize(*table, std::string_view(serve_header), method), IsOk());
    EXPECT_THAT(Authorize(*table, std::string_view(admin_header), method), IsOk());
  }
  for (const std::string& method : {Full("CreateModel"), Full("Drain"), Full("CreateGroup")}) {
    EXPECT_THAT(Authorize(*table, std::nullopt, method),
                StatusIs(absl::StatusCode::kUnauthenticated, testing::_));
    EXPECT_THAT(Authorize(*table, std::string_view(serve_header), method),
                StatusIs(absl::StatusCode::kPermissionDenied,
                         AllOf(HasSubstr(method), HasSubstr("needs the admin role"),
                               Not(HasSubstr(kServeToken)))));
    EXPECT_THAT(Authorize(*table, std::string_view(admin_header), method), IsOk());
  }
}

TEST(ListenerRuleTest, LoopbackAddresses) {
  for (const char* a : {"127.0.0.1:50051", "127.1.2.3:0", "localhost:50051", "[::1]:50051",
                        "unix:/run/bandit.sock", "unix-abstract:bandit"}) {
    EXPECT_TRUE(IsLoopbackAddress(a)) << a;
  }
  for (const char* a :
       {"0.0.0.0:50051", "[::]:50051", ":50051", "10.0.0.7:50051", "127.example.com:50051",
        "bandit.internal:50051", "[::ffff:1.2.3.4]:1", "127.0.0:1"}) {
    EXPECT_FALSE(IsLoopbackAddress(a)) << a;
  }
}

TEST(ListenerRuleTest, NonLoopbackNeedsTlsTokensOrAllowInsecure) {
  bandit::server::v1::ServerConfig c;
  ApplyConfigDefaults(&c);
  EXPECT_EQ(c.listen_address(), "127.0.0.1:50051");  // the default needs none of them
  EXPECT_THAT(ValidateConfig(c), IsOk());

  c.set_listen_address("0.0.0.0:50051");
  EXPECT_THAT(ValidateConfig(c),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       AllOf(HasSubstr("config.listen_address"), HasSubstr("allow_insecure"))));
  bandit::server::v1::ServerConfig with = c;
  with.set_allow_insecure(true);
  EXPECT_THAT(ValidateConfig(with), IsOk());
  with = c;
  with.set_tokens_file("/etc/bandit/tokens");
  EXPECT_THAT(ValidateConfig(with), IsOk());
  with = c;
  with.add_api_tokens("legacy");
  EXPECT_THAT(ValidateConfig(with), IsOk());
  with = c;
  with.set_tls_cert("/etc/bandit/cert.pem");
  with.set_tls_key("/etc/bandit/key.pem");
  EXPECT_THAT(ValidateConfig(with), IsOk());
}

TEST(ListenerRuleTest, TlsFieldsComeTogether) {
  bandit::server::v1::ServerConfig c;
  ApplyConfigDefaults(&c);
  c.set_tls_cert("cert.pem");
  EXPECT_THAT(ValidateConfig(c),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("config.tls_key")));
  c.clear_tls_cert();
  c.set_tls_key("key.pem");
  EXPECT_THAT(ValidateConfig(c),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("config.tls_cert")));
  c.clear_tls_key();
  c.set_tls_client_ca("ca.pem");
  EXPECT_THAT(ValidateConfig(c),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("config.tls_client_ca")));
}

}  // namespace
}  // namespace server
