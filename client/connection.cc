#include "client/connection.h"

#include <cstdlib>
#include <tuple>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/time/time.h"
#include "client/files.h"
#include "client/output.h"

namespace bandit::client::cli {

void ConnectionFlags::Register(FlagSet& flags) {
  flags.String("server", &server, "server address host:port");
  flags.String("timeout", &timeout, "per-call deadline, e.g. 500ms, 2s, or seconds");
  flags.String("stream_timeout", &stream_timeout,
               "deadline of a whole stream (export, reward --file)");
  flags.String("token", &token, "bearer token (default $BANDIT_TOKEN)");
  flags.String("token_file", &token_file, "file whose first line is the bearer token");
  flags.Bool("tls", &tls, "TLS, verifying the server with the system's CA roots");
  flags.String("tls_ca", &tls_ca, "TLS, verifying the server with this PEM CA file");
  flags.String("tls_cert", &tls_cert, "PEM client certificate for mutual TLS (with --tls_key)");
  flags.String("tls_key", &tls_key, "PEM private key of --tls_cert");
  flags.String("server_name", &server_name, "name to verify in the server's certificate");
}

absl::StatusOr<ClientOptions> ConnectionFlags::ToOptions() const {
  ClientOptions options;
  options.target = server;
  absl::StatusOr<absl::Duration> deadline = ParseDurationFlag("timeout", timeout);
  if (!deadline.ok()) return deadline.status();
  options.deadline = *deadline;
  absl::StatusOr<absl::Duration> stream_deadline = ParseDurationFlag("stream_timeout", stream_timeout);
  if (!stream_deadline.ok()) return stream_deadline.status();
  options.stream_deadline = *stream_deadline;
  options.bearer_token = token;
  if (!token_file.empty()) {
    if (!token.empty())
      return absl::InvalidArgumentError("--token and --token_file exclude each other");
    absl::StatusOr<std::string> text = ReadFile(token_file);
    if (!text.ok())
      return absl::NotFoundError(absl::StrCat("--token_file ", token_file, ": cannot read"));
    const std::string first_line = text->substr(0, text->find('\n'));
    options.bearer_token = std::string(absl::StripAsciiWhitespace(first_line));
    if (options.bearer_token.empty()) {
      return absl::InvalidArgumentError(
          absl::StrCat("--token_file ", token_file, ": first line is empty"));
    }
  }
  if (options.bearer_token.empty()) {
    if (const char* env = std::getenv("BANDIT_TOKEN"); env != nullptr) options.bearer_token = env;
  }
  if (tls_cert.empty() != tls_key.empty()) {
    return absl::InvalidArgumentError("--tls_cert and --tls_key go together");
  }
  options.tls = tls || !tls_ca.empty() || !tls_cert.empty();
  for (auto [flag, path, pem] : {std::tuple{"--tls_ca", &tls_ca, &options.tls_ca_pem},
                                 std::tuple{"--tls_cert", &tls_cert, &options.tls_cert_pem},
                                 std::tuple{"--tls_key", &tls_key, &options.tls_key_pem}}) {
    if (path->empty()) continue;
    absl::StatusOr<std::string> text = ReadFile(*path);
    if (!text.ok()) return absl::NotFoundError(absl::StrCat(flag, " ", *path, ": cannot read"));
    *pem = *std::move(text);
  }
  options.tls_server_name = server_name;
  return options;
}

std::unique_ptr<BanditClient> ParseAndConnect(FlagSet& flags, ConnectionFlags& connection,
                                              absl::Span<const std::string> args,
                                              std::vector<std::string>* positional,
                                              int* exit_code) {
  connection.Register(flags);
  if (!ParseCommandLine(flags, args, positional, exit_code)) return nullptr;
  absl::StatusOr<ClientOptions> options = connection.ToOptions();
  if (!options.ok()) {
    *exit_code = PrintUsageError(std::string(options.status().message()), flags);
    return nullptr;
  }
  absl::StatusOr<std::unique_ptr<BanditClient>> client = BanditClient::Connect(*options);
  if (!client.ok()) {
    *exit_code = PrintError(client.status());
    return nullptr;
  }
  *exit_code = kExitOk;
  return *std::move(client);
}

}  // namespace bandit::client::cli
