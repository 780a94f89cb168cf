// TLS, mutual TLS, bearer-token roles and the listener rule, against the real bandit-server.
//
// The certificates are made here with the `openssl` CLI in a temporary directory: CA 1 signs the
// server certificate (SAN IP:127.0.0.1, DNS:localhost) and a client certificate; CA 2, unrelated,
// signs a second client certificate. Without `openssl` the TLS cases skip and say so.
//
// The auth matrix walks the BanditService descriptor, so an RPC added later is called too and is
// expected to be admin-only unless it is one of the six serving methods listed below.
#include <gmock/gmock.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <future>
#include <map>
#include <memory>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "bandit/v1/bandit.grpc.pb.h"
#include "client/bandit_client.h"
#include "google/protobuf/descriptor.h"
#include "tests/integration/server_harness.h"

namespace integration {
namespace {

using ::testing::AllOf;
using ::testing::HasSubstr;
using ::testing::Not;

// The documented serve role (server/auth.h); written out again so the test pins the contract,
// not the implementation's table.
const std::set<std::string> kServeMethods = {"Choose",   "Reward", "RewardStream",
                                             "Activate", "GetArm", "GetRegret"};

constexpr char kServeToken[] = "serve-5f1c0e9a7b2d4c68a1e3";
constexpr char kAdminToken[] = "admin-9d2e7c4b1a6f8e03b5c7";
constexpr char kLegacyToken[] = "legacy-admin-4b8a2c6e";  // --api_tokens: admin
constexpr char kUnknownToken[] = "unknown-0000000000000000";

std::string ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

void WriteAll(const std::string& path, const std::string& text) {
  std::ofstream(path, std::ios::binary) << text;
}

// A temporary directory removed at destruction.
class TempDir {
 public:
  TempDir() {
    char tmpl[] = "/tmp/bandit-security-XXXXXX";
    path_ = mkdtemp(tmpl);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path_, ec);
  }
  std::string File(const std::string& name) const { return path_ + "/" + name; }

 private:
  std::string path_;
};

bool HaveOpenssl() { return std::system("command -v openssl >/dev/null 2>&1") == 0; }

// The PKI of the file comment, made once for the whole test program.
struct Pki {
  TempDir dir;
  std::string error;  // non-empty when making it failed
  std::string ca1, ca2, server_cert, server_key, client_cert, client_key, client2_cert, client2_key;
};

constexpr char kOpensslConfig[] = R"([req]
distinguished_name = dn
prompt = no
[dn]
CN = unused
[ca_ext]
basicConstraints = critical,CA:TRUE
keyUsage = critical,keyCertSign,cRLSign
subjectKeyIdentifier = hash
[server_ext]
basicConstraints = CA:FALSE
keyUsage = critical,digitalSignature,keyEncipherment
extendedKeyUsage = serverAuth
subjectAltName = IP:127.0.0.1,DNS:localhost
authorityKeyIdentifier = keyid
[client_ext]
basicConstraints = CA:FALSE
keyUsage = critical,digitalSignature
extendedKeyUsage = clientAuth
authorityKeyIdentifier = keyid
)";

Pki* MakePki() {
  auto* pki = new Pki;
  const std::string cnf = pki->dir.File("openssl.cnf");
  WriteAll(cnf, kOpensslConfig);
  const std::string log = pki->dir.File("openssl.log");
  auto run = [&](const std::string& args) {
    if (!pki->error.empty()) return;
    const std::string cmd = absl::StrCat("openssl ", args, " >>", log, " 2>&1");
    if (std::system(cmd.c_str()) != 0) {
      pki->error = absl::StrCat("failed: ", cmd, "\n", ReadAll(log));
    }
  };
  const std::string newkey = "-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes";
  auto make_ca = [&](const std::string& name, const std::string& cn) {
    run(absl::StrCat("req -x509 -config ", cnf, " -extensions ca_ext ", newkey, " -keyout ",
                     pki->dir.File(name + ".key"), " -out ", pki->dir.File(name + ".pem"),
                     " -days 2 -subj '/CN=", cn, "'"));
    return pki->dir.File(name + ".pem");
  };
  int serial = 1;
  auto make_leaf = [&](const std::string& name, const std::string& ca, const std::string& ext,
                       const std::string& cn) {
    run(absl::StrCat("req -new -config ", cnf, " ", newkey, " -keyout ",
                     pki->dir.File(name + ".key"), " -out ", pki->dir.File(name + ".csr"),
                     " -subj '/CN=", cn, "'"));
    run(absl::StrCat("x509 -req -in ", pki->dir.File(name + ".csr"), " -CA ",
                     pki->dir.File(ca + ".pem"), " -CAkey ", pki->dir.File(ca + ".key"),
                     " -set_serial ", serial++, " -days 2 -extfile ", cnf, " -extensions ", ext,
                     " -out ", pki->dir.File(name + ".pem")));
  };
  pki->ca1 = make_ca("ca1", "bandit test CA 1");
  pki->ca2 = make_ca("ca2", "unrelated test CA 2");
  make_leaf("server", "ca1", "server_ext", "localhost");
  make_leaf("client", "ca1", "client_ext", "client 1");
  make_leaf("client2", "ca2", "client_ext", "client 2");
  pki->server_cert = pki->dir.File("server.pem");
  pki->server_key = pki->dir.File("server.key");
  pki->client_cert = pki->dir.File("client.pem");
  pki->client_key = pki->dir.File("client.key");
  pki->client2_cert = pki->dir.File("client2.pem");
  pki->client2_key = pki->dir.File("client2.key");
  return pki;
}

// TLS credentials trusting `ca_file`, presenting (cert_file, key_file) when given.
std::shared_ptr<grpc::ChannelCredentials> Tls(const std::string& ca_file,
                                              const std::string& cert_file = "",
                                              const std::string& key_file = "") {
  grpc::SslCredentialsOptions options;
  options.pem_root_certs = ReadAll(ca_file);
  if (!cert_file.empty()) {
    options.pem_cert_chain = ReadAll(cert_file);
    options.pem_private_key = ReadAll(key_file);
  }
  return grpc::SslCredentials(options);
}

// One ListModels on a fresh channel with `credentials` (a new channel: a new handshake).
grpc::Status ListModelsOver(const std::string& address,
                            std::shared_ptr<grpc::ChannelCredentials> credentials) {
  auto stub = bandit::v1::BanditService::NewStub(grpc::CreateChannel(address, credentials));
  bandit::v1::ListModelsResponse resp;
  return stub->ListModels(MakeContext(5000).get(), bandit::v1::ListModelsRequest(), &resp);
}

class TlsTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    if (HaveOpenssl()) pki_ = MakePki();
  }
  static void TearDownTestSuite() {
    delete pki_;
    pki_ = nullptr;
  }
  void SetUp() override {
    if (pki_ == nullptr) GTEST_SKIP() << "the openssl CLI is not installed: TLS cases skipped";
    ASSERT_EQ(pki_->error, "");
  }
  std::vector<std::string> TlsFlags() const {
    return {"--tls_cert=" + pki_->server_cert, "--tls_key=" + pki_->server_key};
  }
  static Pki* pki_;
};
Pki* TlsTest::pki_ = nullptr;

TEST_F(TlsTest, HandshakeWorksAndRpcsSucceed) {
  ServerOptions options;
  options.extra_flags = TlsFlags();
  options.credentials = Tls(pki_->ca1);
  absl::StatusOr<std::unique_ptr<ServerHarness>> server = ServerHarness::Start(options);
  ASSERT_TRUE(server.ok()) << server.status();  // health answered SERVING over TLS
  EXPECT_THAT((*server)->LogTail(), HasSubstr("; TLS;"));

  bandit::v1::CreateModelRequest create;
  create.mutable_spec()->set_name("tls");
  create.mutable_spec()->set_policy(bandit::v1::LINUCB);
  create.mutable_spec()->set_context_dim(2);
  create.mutable_spec()->mutable_reward_window()->set_seconds(600);
  bandit::v1::Model model;
  grpc::Status s = (*server)->stub().CreateModel(MakeContext().get(), create, &model);
  ASSERT_TRUE(s.ok()) << s.error_message();
  bandit::v1::ChooseRequest choose;
  choose.set_model("tls");
  choose.mutable_context()->add_dense(0.5);
  choose.mutable_context()->add_dense(1.0);
  choose.add_candidates()->set_arm_id("a");
  choose.add_candidates()->set_arm_id("b");
  bandit::v1::ChooseResponse chosen;
  s = (*server)->stub().Choose(MakeContext().get(), choose, &chosen);
  ASSERT_TRUE(s.ok()) << s.error_message();
  EXPECT_THAT(chosen.arm_id(), testing::AnyOf("a", "b"));

  // "localhost" is in the certificate too: the same CA verifies it under that name.
  const std::string port = (*server)->address().substr((*server)->address().rfind(':') + 1);
  EXPECT_TRUE(ListModelsOver("localhost:" + port, Tls(pki_->ca1)).ok());
  // A plaintext client gets no answer from a TLS listener.
  EXPECT_EQ(ListModelsOver((*server)->address(), grpc::InsecureChannelCredentials()).error_code(),
            grpc::StatusCode::UNAVAILABLE);
}

TEST_F(TlsTest, ClientTrustingAnotherCaIsRefused) {
  ServerOptions options;
  options.extra_flags = TlsFlags();
  options.credentials = Tls(pki_->ca1);
  absl::StatusOr<std::unique_ptr<ServerHarness>> server = ServerHarness::Start(options);
  ASSERT_TRUE(server.ok()) << server.status();
  const grpc::Status s = ListModelsOver((*server)->address(), Tls(pki_->ca2));
  EXPECT_EQ(s.error_code(), grpc::StatusCode::UNAVAILABLE) << s.error_message();
  EXPECT_TRUE(ListModelsOver((*server)->address(), Tls(pki_->ca1)).ok());
}

TEST_F(TlsTest, MutualTlsNeedsAClientCertificateFromTheConfiguredCa) {
  ServerOptions options;
  options.extra_flags = TlsFlags();
  options.extra_flags.push_back("--tls_client_ca=" + pki_->ca1);
  options.credentials = Tls(pki_->ca1, pki_->client_cert, pki_->client_key);
  absl::StatusOr<std::unique_ptr<ServerHarness>> server = ServerHarness::Start(options);
  ASSERT_TRUE(server.ok()) << server.status();  // the harness presents the CA 1 client cert
  EXPECT_THAT((*server)->LogTail(), HasSubstr("; mutual TLS;"));
  const std::string& address = (*server)->address();

  grpc::Status s = ListModelsOver(address, Tls(pki_->ca1));
  EXPECT_EQ(s.error_code(), grpc::StatusCode::UNAVAILABLE) << "no client certificate";
  s = ListModelsOver(address, Tls(pki_->ca1, pki_->client2_cert, pki_->client2_key));
  EXPECT_EQ(s.error_code(), grpc::StatusCode::UNAVAILABLE) << "client certificate of CA 2";
  s = ListModelsOver(address, Tls(pki_->ca1, pki_->client_cert, pki_->client_key));
  EXPECT_TRUE(s.ok()) << s.error_message();
}

TEST_F(TlsTest, BanditClientSpeaksMutualTlsWithATokenAndAServerNameOverride) {
  TempDir dir;
  WriteAll(dir.File("tokens"), absl::StrCat("serve ", kServeToken, "\nadmin ", kAdminToken, "\n"));
  ServerOptions options;
  options.extra_flags = TlsFlags();
  options.extra_flags.push_back("--tls_client_ca=" + pki_->ca1);
  options.extra_flags.push_back("--tokens_file=" + dir.File("tokens"));
  options.credentials = Tls(pki_->ca1, pki_->client_cert, pki_->client_key);
  absl::StatusOr<std::unique_ptr<ServerHarness>> server = ServerHarness::Start(options);
  ASSERT_TRUE(server.ok()) << server.status();

  auto connect = [&](const std::string& token, const std::string& server_name) {
    bandit::client::ClientOptions o;
    o.target = (*server)->address();  // 127.0.0.1:port
    o.max_retries = 0;
    o.bearer_token = token;
    o.tls = true;
    o.tls_ca_pem = ReadAll(pki_->ca1);
    o.tls_cert_pem = ReadAll(pki_->client_cert);
    o.tls_key_pem = ReadAll(pki_->client_key);
    o.tls_server_name = server_name;
    absl::StatusOr<std::unique_ptr<bandit::client::BanditClient>> client =
        bandit::client::BanditClient::Connect(o);
    EXPECT_TRUE(client.ok()) << client.status();
    return *std::move(client);
  };
  EXPECT_TRUE(connect(kAdminToken, "")->ListModels().ok());
  EXPECT_TRUE(connect(kAdminToken, "localhost")->ListModels().ok());  // the certificate's DNS SAN
  EXPECT_EQ(connect(kAdminToken, "bandit.example")->ListModels().status().code(),
            absl::StatusCode::kUnavailable);  // not a name in the certificate
  EXPECT_EQ(connect(kServeToken, "")->ListModels().status().code(),
            absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(connect(kServeToken, "")->GetRegret("no-such-model").status().code(),
            absl::StatusCode::kNotFound);
  EXPECT_EQ(connect("", "")->GetRegret("no-such-model").status().code(),
            absl::StatusCode::kUnauthenticated);

  bandit::client::ClientOptions half;
  half.tls = true;
  half.tls_cert_pem = ReadAll(pki_->client_cert);
  EXPECT_EQ(bandit::client::BanditClient::Connect(half).status().code(),
            absl::StatusCode::kInvalidArgument);  // a client certificate without its key
}

// A start that must fail: the harness reports the exit and the log.
std::string StartFailure(const std::vector<std::string>& flags) {
  ServerOptions options;
  options.extra_flags = flags;
  absl::StatusOr<std::unique_ptr<ServerHarness>> server = ServerHarness::Start(options);
  if (server.ok()) return "(the server started)";
  return std::string(server.status().message());
}

TEST_F(TlsTest, UnreadableOrInvalidFilesRefuseStartNamingTheField) {
  TempDir dir;
  const std::string garbage = dir.File("garbage.pem");
  WriteAll(garbage, "not a certificate\n");
  EXPECT_THAT(StartFailure({"--tls_cert=" + garbage, "--tls_key=" + pki_->server_key}),
              AllOf(HasSubstr("exited during start-up"), HasSubstr("config.tls_cert"),
                    HasSubstr("no PEM certificate")));
  EXPECT_THAT(StartFailure({"--tls_cert=" + pki_->server_cert, "--tls_key=" + garbage}),
              HasSubstr("config.tls_key"));
  EXPECT_THAT(StartFailure({"--tls_cert=" + pki_->server_cert, "--tls_key=" + pki_->client_key}),
              AllOf(HasSubstr("config.tls_key"), HasSubstr("is not the key of the certificate")));
  EXPECT_THAT(
      StartFailure({"--tls_cert=" + dir.File("missing.pem"), "--tls_key=" + pki_->server_key}),
      AllOf(HasSubstr("config.tls_cert"), HasSubstr("cannot read")));
  EXPECT_THAT(StartFailure({"--tls_cert=" + pki_->server_cert}), HasSubstr("config.tls_key"));
  std::vector<std::string> flags = TlsFlags();
  flags.push_back("--tls_client_ca=" + garbage);
  EXPECT_THAT(StartFailure(flags), HasSubstr("config.tls_client_ca"));
}

// One call of `method` with an empty request message and `token` (none when empty), through the
// generic stub so that every kind of RPC is called the same way: unary, client-, server- or
// bidi-streaming (one empty message written, everything read).
grpc::Status CallEmpty(const std::shared_ptr<grpc::Channel>& channel, const std::string& method,
                       bool streaming, const std::string& token, int* responses = nullptr,
                       const std::string& request_bytes = "") {
  grpc::GenericStub generic(channel);
  auto context = MakeContext();
  if (!token.empty()) context->AddMetadata("authorization", "Bearer " + token);
  grpc::Slice slice(request_bytes);
  grpc::ByteBuffer request(&slice, 1);
  if (!streaming) {
    grpc::ByteBuffer response;
    std::promise<grpc::Status> done;
    generic.UnaryCall(context.get(), method, grpc::StubOptions(), &request, &response,
                      [&](grpc::Status s) { done.set_value(s); });
    const grpc::Status s = done.get_future().get();
    if (responses != nullptr) *responses = s.ok() ? 1 : 0;
    return s;
  }
  grpc::CompletionQueue cq;
  std::unique_ptr<grpc::GenericClientAsyncReaderWriter> call =
      generic.PrepareCall(context.get(), method, &cq);
  void* tag = nullptr;
  bool ok = false;
  auto step = [&](int id) {
    EXPECT_TRUE(cq.Next(&tag, &ok));
    EXPECT_EQ(tag, reinterpret_cast<void*>(static_cast<intptr_t>(id)));
    return ok;
  };
  call->StartCall(reinterpret_cast<void*>(1));
  if (step(1)) {
    call->Write(request, reinterpret_cast<void*>(2));
    if (step(2)) {
      call->WritesDone(reinterpret_cast<void*>(3));
      step(3);
    }
    grpc::ByteBuffer response;
    int count = 0;
    for (;;) {
      call->Read(&response, reinterpret_cast<void*>(4));
      if (!step(4)) break;
      ++count;
    }
    if (responses != nullptr) *responses = count;
  }
  grpc::Status status;
  call->Finish(&status, reinterpret_cast<void*>(5));
  step(5);
  return status;
}

bool IsAuthError(grpc::StatusCode code) {
  return code == grpc::StatusCode::UNAUTHENTICATED || code == grpc::StatusCode::PERMISSION_DENIED;
}

class AuthTest : public ::testing::Test {
 protected:
  void SetUp() override {
    WriteAll(dir_.File("tokens"), absl::StrCat("# roles of the auth test\n\nserve ", kServeToken,
                                               "\n  admin\t", kAdminToken, "\n"));
  }
  TempDir dir_;
};

TEST_F(AuthTest, EveryRpcTimesEveryKindOfToken) {
  ServerOptions options;
  options.extra_flags = {"--tokens_file=" + dir_.File("tokens"),
                         std::string("--api_tokens=") + kLegacyToken};
  absl::StatusOr<std::unique_ptr<ServerHarness>> server = ServerHarness::Start(options);
  ASSERT_TRUE(server.ok()) << server.status();  // health answered without a token
  EXPECT_THAT((*server)->LogTail(), HasSubstr("3 bearer token(s)"));

  const google::protobuf::ServiceDescriptor* service =
      bandit::v1::ChooseRequest::descriptor()->file()->FindServiceByName("BanditService");
  ASSERT_NE(service, nullptr);
  int serve_methods = 0;
  for (int i = 0; i < service->method_count(); ++i) {
    const google::protobuf::MethodDescriptor* m = service->method(i);
    const std::string method = absl::StrCat("/", service->full_name(), "/", m->name());
    const bool streaming = m->client_streaming() || m->server_streaming();
    const bool serve = kServeMethods.count(m->name()) > 0;
    serve_methods += serve;
    SCOPED_TRACE(method);
    auto code = [&](const std::string& token) {
      return CallEmpty((*server)->channel(), method, streaming, token).error_code();
    };
    EXPECT_EQ(code(""), grpc::StatusCode::UNAUTHENTICATED) << "no token";
    EXPECT_EQ(code(kUnknownToken), grpc::StatusCode::UNAUTHENTICATED) << "unknown token";
    if (serve) {
      EXPECT_FALSE(IsAuthError(code(kServeToken))) << "serve token on a serve RPC";
    } else {
      EXPECT_EQ(code(kServeToken), grpc::StatusCode::PERMISSION_DENIED) << "serve token";
    }
    EXPECT_FALSE(IsAuthError(code(kAdminToken))) << "admin token";
    EXPECT_FALSE(IsAuthError(code(kLegacyToken))) << "--api_tokens token (admin)";
  }
  EXPECT_EQ(serve_methods, 6);

  // A malformed header is no token at all.
  {
    bandit::v1::ListModelsResponse resp;
    auto ctx = MakeContext();
    ctx->AddMetadata("authorization", kAdminToken);  // no "Bearer "
    EXPECT_EQ((*server)
                  ->stub()
                  .ListModels(ctx.get(), bandit::v1::ListModelsRequest(), &resp)
                  .error_code(),
              grpc::StatusCode::UNAUTHENTICATED);
  }

  // Health and reflection stay open: no token needed.
  EXPECT_EQ(CheckHealth((*server)->channel(), "bandit.v1.BanditService")
                .value_or(ServingStatus::kUnknown),
            ServingStatus::kServing);
  int responses = 0;
  // ServerReflectionRequest{list_services = "*"} (field 7), encoded by hand.
  const grpc::Status reflection = CallEmpty(
      (*server)->channel(), "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
      /*streaming=*/true, "", &responses, std::string("\x3a\x01*", 3));
  EXPECT_TRUE(reflection.ok()) << reflection.error_message();
  EXPECT_EQ(responses, 1);

  // Nothing above may have written a token to the server's output, including on shutdown.
  ASSERT_TRUE((*server)->Stop().ok());
  const std::string log = (*server)->LogTail(1 << 20);
  for (const char* token : {kServeToken, kAdminToken, kLegacyToken, kUnknownToken}) {
    EXPECT_THAT(log, Not(HasSubstr(token)));
  }
}

TEST_F(AuthTest, BadTokensFileRefusesStartNamingTheLineNotTheToken) {
  const std::string secret = "leaked-if-echoed-7a3f9c2e1b";
  WriteAll(dir_.File("bad"), absl::StrCat("# ok so far\nadmin ", kAdminToken, "\nserve ", secret,
                                          " trailing-field\n"));
  EXPECT_THAT(StartFailure({"--tokens_file=" + dir_.File("bad")}),
              AllOf(HasSubstr("config.tokens_file"), HasSubstr("line 3"), Not(HasSubstr(secret)),
                    Not(HasSubstr(kAdminToken))));
  WriteAll(dir_.File("bad"), absl::StrCat("owner ", secret, "\n"));
  EXPECT_THAT(StartFailure({"--tokens_file=" + dir_.File("bad")}),
              AllOf(HasSubstr("line 1: role must be serve or admin"), Not(HasSubstr(secret))));
  WriteAll(dir_.File("empty"), "# nobody yet\n");
  EXPECT_THAT(StartFailure({"--tokens_file=" + dir_.File("empty")}), HasSubstr("holds no token"));
  EXPECT_THAT(StartFailure({"--tokens_file=" + dir_.File("missing")}),
              AllOf(HasSubstr("config.tokens_file"), HasSubstr("cannot read")));
}

TEST_F(AuthTest, NonLoopbackListenerNeedsTokensTlsOrAllowInsecure) {
  EXPECT_THAT(StartFailure({"--listen_address=0.0.0.0:0"}),
              AllOf(HasSubstr("config.listen_address"), HasSubstr("is not loopback"),
                    HasSubstr("allow_insecure")));
  EXPECT_THAT(StartFailure({"--listen_address=[::]:0"}), HasSubstr("config.listen_address"));

  for (const std::vector<std::string>& flags :
       {std::vector<std::string>{"--listen_address=0.0.0.0:0", "--allow_insecure"},
        std::vector<std::string>{"--listen_address=0.0.0.0:0",
                                 "--tokens_file=" + dir_.File("tokens")}}) {
    ServerOptions options;
    options.extra_flags = flags;
    absl::StatusOr<std::unique_ptr<ServerHarness>> server = ServerHarness::Start(options);
    ASSERT_TRUE(server.ok()) << flags.back() << ": " << server.status();
  }
}

}  // namespace
}  // namespace integration
