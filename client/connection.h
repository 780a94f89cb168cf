// The connection flags every server subcommand takes (--server, --timeout, --stream_timeout,
// --token / --token_file, --tls, --tls_ca, --tls_cert, --tls_key, --server_name) and the
// parse-then-connect start those subcommands share.
//
// Not thread-safe; used only from banditctl's main thread.
#ifndef CLIENT_CONNECTION_H_
#define CLIENT_CONNECTION_H_

#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "client/bandit_client.h"
#include "client/flags.h"

namespace bandit::client::cli {

// The connection flags: registered on a FlagSet, turned into ClientOptions.
struct ConnectionFlags {
  std::string server = "localhost:50051";
  std::string timeout = "2s";          // absl duration ("500ms", "2s") or plain seconds
  std::string stream_timeout = "10m";  // whole-stream deadline of reward --file and export
  std::string token;                   // empty: $BANDIT_TOKEN when set, else none
  std::string token_file;              // first line is the token; exclusive with --token
  bool tls = false;                    // TLS with the system's roots (implied by --tls_*)
  std::string tls_ca;                  // PEM file of the CA that verifies the server
  std::string tls_cert;                // PEM client certificate (mutual TLS), with --tls_key
  std::string tls_key;                 // PEM key of --tls_cert
  std::string server_name;             // name to verify in the server certificate
  void Register(FlagSet& flags);
  // InvalidArgument naming the flag for a timeout that is not a duration > 0, --token with
  // --token_file, --tls_cert without --tls_key (or the reverse); NotFound naming the flag for a
  // file that cannot be read.
  absl::StatusOr<ClientOptions> ToOptions() const;
};

// Registers the connection flags, parses (ParseCommandLine), then connects. On failure or
// --help prints as ParseCommandLine does (or the connection error) and returns null with the
// exit code in *exit_code.
std::unique_ptr<BanditClient> ParseAndConnect(FlagSet& flags, ConnectionFlags& connection,
                                              absl::Span<const std::string> args,
                                              std::vector<std::string>* positional, int* exit_code);

}  // namespace bandit::client::cli

#endif  // CLIENT_CONNECTION_H_
