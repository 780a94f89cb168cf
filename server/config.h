// The typed server config (proto/bandit/server/v1/server_config.proto): its defaults, its
// validation (once, at start), and the options of each component derived from it.
//
// Threading: pure functions.
#ifndef SERVER_CONFIG_H_
#define SERVER_CONFIG_H_

#include "absl/status/status.h"
#include "bandit/regret.h"
#include "bandit/server/v1/server_config.pb.h"
#include "storage/store.h"

namespace server {

// Fills unset ServerConfig fields with their documented defaults.
void ApplyConfigDefaults(bandit::server::v1::ServerConfig* config);

// OK, or INVALID_ARGUMENT naming the field ("config.learner_batch_size must be in ...").
// REQUIRES: defaults applied.
absl::Status ValidateConfig(const bandit::server::v1::ServerConfig& config);

storage::StoreOptions StoreOptionsOf(const bandit::server::v1::ServerConfig& config);
bandit::RegretOptions RegretOptionsOf(const bandit::server::v1::ServerConfig& config);

}  // namespace server

#endif  // SERVER_CONFIG_H_
