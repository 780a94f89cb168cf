#include "client/connection.h"

#include <cstdlib>

#include "absl/time/time.h"
#include "client/output.h"

namespace bandit::client::cli {

void ConnectionFlags::Register(FlagSet& flags) {
  flags.String("server", &server, "server address host:port");
  flags.String("timeout", &timeout, "per-call deadline, e.g. 500ms, 2s, or seconds");
  flags.String("stream_timeout", &stream_timeout,
               "deadline of a whole stream (export, reward --file)");
  flags.String("token", &token, "bearer token (default $BANDIT_TOKEN)");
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
  if (options.bearer_token.empty()) {
    if (const char* env = std::getenv("BANDIT_TOKEN"); env != nullptr) options.bearer_token = env;
  }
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
