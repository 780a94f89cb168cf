// The typed server config (proto/bandit/server/v1/server_config.proto): its defaults, its
// validation (once, at start), and the options of each component derived from it.
//
// Threading: pure functions.
#ifndef SERVER_CONFIG_H_
#define SERVER_CONFIG_H_

#include <string_view>

#include "absl/status/status.h"
#include "bandit/regret.h"
#include "bandit/server/v1/server_config.pb.h"
#include "storage/store.h"

namespace server {

// Fills unset ServerConfig fields with their documented defaults.
void ApplyConfigDefaults(bandit::server::v1::ServerConfig* config);

// OK, or INVALID_ARGUMENT naming the field ("config.learner_batch_size must be in ...").
// Includes the listener rule: a non-loopback listen_address needs TLS, tokens or
// allow_insecure. Does not read files (tls_*, tokens_file): server/tls.h and server/auth.h do.
// REQUIRES: defaults applied.
absl::Status ValidateConfig(const bandit::server::v1::ServerConfig& config);

// True when a listen address ("host:port", "[v6]:port", "unix:path") is reachable only from this
// machine: 127.0.0.0/8 as a dotted quad, "localhost", "[::1]", a Unix-domain socket. Everything
// else, including "0.0.0.0", "[::]", an empty host and other names, is not.
bool IsLoopbackAddress(std::string_view address);

storage::StoreOptions StoreOptionsOf(const bandit::server::v1::ServerConfig& config);
bandit::RegretOptions RegretOptionsOf(const bandit::server::v1::ServerConfig& config);

}  // namespace server

#endif  // SERVER_CONFIG_H_
