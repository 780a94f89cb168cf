#include "server/config.h"

#include <string_view>

#include "absl/strings/str_cat.h"
#include "bandit/absl_compat.h"

namespace server {

void ApplyConfigDefaults(bandit::server::v1::ServerConfig* c) {
  if (c->listen_address().empty()) c->set_listen_address("0.0.0.0:50051");
  if (c->data_dir().empty()) c->set_data_dir("./data");
  if (c->arm_cache_capacity() == 0) c->set_arm_cache_capacity(100000);
  if (c->max_learner_lag() == 0) c->set_max_learner_lag(200000);
  if (c->learner_batch_size() == 0) c->set_learner_batch_size(512);
  if (c->expiry_interval_ms() == 0) c->set_expiry_interval_ms(100);
  if (c->decision_log_retention_s() == 0) c->set_decision_log_retention_s(7 * 86400);
  if (c->regret_reservoir() == 0) c->set_regret_reservoir(4096);
  if (c->regret_recent_window() == 0) c->set_regret_recent_window(1000);
  // Overload and shutdown (admission.h).
  if (c->max_inflight_choose() == 0) c->set_max_inflight_choose(64);
  if (c->max_inflight_rewards() == 0) c->set_max_inflight_rewards(64);
  if (c->max_reward_streams() == 0) c->set_max_reward_streams(64);
  if (c->max_inflight_other() == 0) c->set_max_inflight_other(64);
  if (c->max_concurrent_streams() == 0) c->set_max_concurrent_streams(1000);
  if (c->rpc_memory_limit_mb() == 0) c->set_rpc_memory_limit_mb(1024);
  if (c->shutdown_grace_ms() == 0) c->set_shutdown_grace_ms(10000);
  if (c->memtable_budget_mb() == 0) c->set_memtable_budget_mb(128);
}

absl::Status ValidateConfig(const bandit::server::v1::ServerConfig& c) {
  auto bad = [](std::string_view field, std::string_view rule) {
    return absl::InvalidArgumentError(
        absl::StrCat("config.", bandit::Sv(field), " ", bandit::Sv(rule)));
  };
  if (c.arm_cache_capacity() < 16) return bad("arm_cache_capacity", "must be >= 16");
  if (c.max_learner_lag() < 1) return bad("max_learner_lag", "must be >= 1");
  if (c.learner_batch_size() < 1 || c.learner_batch_size() > 100000)
    return bad("learner_batch_size", "must be in [1, 100000]");
  if (c.expiry_interval_ms() < 1) return bad("expiry_interval_ms", "must be >= 1");
  if (c.decision_log_retention_s() < 1) return bad("decision_log_retention_s", "must be >= 1");
  if (c.regret_reservoir() < 1 || c.regret_reservoir() > 1000000)
    return bad("regret_reservoir", "must be in [1, 1000000]");
  if (c.regret_recent_window() < 1 || c.regret_recent_window() > 1000000)
    return bad("regret_recent_window", "must be in [1, 1000000]");
  if (c.metrics_port() < 0 || c.metrics_port() > 65535)
    return bad("metrics_port", "must be a port");
  if (c.max_inflight_choose() < 1) return bad("max_inflight_choose", "must be >= 1");
  if (c.max_inflight_rewards() < 1) return bad("max_inflight_rewards", "must be >= 1");
  if (c.max_reward_streams() < 1) return bad("max_reward_streams", "must be >= 1");
  if (c.max_inflight_other() < 1) return bad("max_inflight_other", "must be >= 1");
  if (c.max_concurrent_streams() < 1) return bad("max_concurrent_streams", "must be >= 1");
  if (c.rpc_memory_limit_mb() < 16) return bad("rpc_memory_limit_mb", "must be >= 16");
  if (c.shutdown_grace_ms() < 1 || c.shutdown_grace_ms() > 3600000)
    return bad("shutdown_grace_ms", "must be in [1, 3600000]");
  if (c.memtable_budget_mb() < 8) return bad("memtable_budget_mb", "must be >= 8");
  return absl::OkStatus();
}

storage::StoreOptions StoreOptionsOf(const bandit::server::v1::ServerConfig& c) {
  storage::StoreOptions o;
  o.path = c.data_dir();
  o.sync_writes = c.sync_writes();
  o.memtable_budget_bytes = static_cast<int64_t>(c.memtable_budget_mb()) << 20;
  return o;
}

bandit::RegretOptions RegretOptionsOf(const bandit::server::v1::ServerConfig& c) {
  bandit::RegretOptions o;
  o.reservoir_size = c.regret_reservoir();
  o.recent_window = c.regret_recent_window();
  return o;
}

}  // namespace server
