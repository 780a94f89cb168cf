#include "server/config.h"

#include <string_view>

#include "absl/strings/str_cat.h"
#include "bandit/absl_compat.h"
#include "server/checkpoint.h"

namespace server {
namespace {

// "host:port", "[v6]:port": a non-empty host and a decimal port in [0, 65535].
bool IsHostPort(std::string_view a) {
  const size_t colon = a.rfind(':');
  if (colon == std::string_view::npos || colon == 0) return false;
  const std::string_view host = a.substr(0, colon), port = a.substr(colon + 1);
  if (host.find(':') != std::string_view::npos &&
      (host.front() != '[' || host.back() != ']' || host.size() < 3))
    return false;
  if (port.empty() || port.size() > 5) return false;
  int value = 0;
  for (char ch : port) {
    if (ch < '0' || ch > '9') return false;
    value = value * 10 + (ch - '0');
  }
  return value <= 65535;
}

}  // namespace

void ApplyConfigDefaults(bandit::server::v1::ServerConfig* c) {
  if (c->listen_address().empty()) c->set_listen_address("127.0.0.1:50051");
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
  if (c->block_cache_mb() == 0) c->set_block_cache_mb(64);
  // 16 in both sync_writes modes (bench/server_load_notes.md: why not 0 without it).
  if (!c->has_blocking_workers()) c->set_blocking_workers(16);
  if (!c->has_learner_batch_delay_us()) c->set_learner_batch_delay_us(2000);
  if (!c->has_admission_delay_target_us()) c->set_admission_delay_target_us(20000);
  if (!c->has_admission_delay_floor()) c->set_admission_delay_floor(8);
  if (c->has_replicated_log()) {
    auto* r = c->mutable_replicated_log();
    if (r->stream().empty()) r->set_stream("BANDIT_EVENTS");
    if (r->stream_replicas() == 0) r->set_stream_replicas(3);
    if (r->publish_timeout_ms() == 0) r->set_publish_timeout_ms(2000);
    if (r->tick_interval_ms() == 0) r->set_tick_interval_ms(100);
    if (r->apply_timeout_ms() == 0) r->set_apply_timeout_ms(5000);
    if (r->max_publisher_lead_ms() == 0) r->set_max_publisher_lead_ms(5000);
    if (r->duplicate_window_s() == 0) r->set_duplicate_window_s(120);
    if (r->import_chunk_bytes() == 0) r->set_import_chunk_bytes(512 << 10);
    if (r->import_buffer_bytes() == 0) r->set_import_buffer_bytes(int64_t{256} << 20);
    if (r->import_span_records() == 0) r->set_import_span_records(100000);
  }
  if (c->metrics_address().empty() && c->metrics_port() > 0 && c->metrics_port() <= 65535) {
    c->set_metrics_address(absl::StrCat("127.0.0.1:", c->metrics_port()));
    c->clear_metrics_port();
  }
}

bool IsLoopbackAddress(std::string_view address) {
  // Unix-domain sockets are reachable only through the file system.
  if (address.substr(0, 5) == "unix:" || address.substr(0, 14) == "unix-abstract:") return true;
  const size_t colon = address.rfind(':');
  std::string_view host = colon == std::string_view::npos ? address : address.substr(0, colon);
  if (host.size() >= 2 && host.front() == '[' && host.back() == ']') {
    host = host.substr(1, host.size() - 2);
  }
  if (host == "localhost" || host == "::1") return true;
  // 127.0.0.0/8, written as a dotted quad; names and other forms count as non-loopback.
  if (host.substr(0, 4) != "127.") return false;
  int dots = 0;
  for (char ch : host) {
    if (ch == '.') {
      ++dots;
    } else if (ch < '0' || ch > '9') {
      return false;
    }
  }
  return dots == 3;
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
  if (c.metrics_port() != 0) {
    if (c.metrics_port() < 0 || c.metrics_port() > 65535)
      return bad("metrics_port", "must be a port");
    return bad("metrics_port",
               "must not be set together with metrics_address (use metrics_address)");
  }
  if (!c.metrics_address().empty() && !IsHostPort(c.metrics_address()))
    return bad("metrics_address", "must be host:port (port in [0, 65535], IPv6 in brackets)");
  if (c.tls_cert().empty() != c.tls_key().empty())
    return bad(c.tls_cert().empty() ? "tls_cert" : "tls_key",
               "must be set together with config.tls_cert / config.tls_key");
  if (!c.tls_client_ca().empty() && c.tls_cert().empty())
    return bad("tls_client_ca", "needs config.tls_cert and config.tls_key (mutual TLS is TLS)");
  const bool protected_listener =
      !c.tls_cert().empty() || !c.tokens_file().empty() || c.api_tokens_size() > 0;
  if (!protected_listener && !c.allow_insecure() && !IsLoopbackAddress(c.listen_address())) {
    return bad("listen_address",
               absl::StrCat("\"", c.listen_address(),
                            "\" is not loopback: without TLS (tls_cert/tls_key) or tokens "
                            "(tokens_file/api_tokens) anyone who reaches it can administer every "
                            "model; configure one, or set allow_insecure: true "
                            "(--allow_insecure) to accept that"));
  }
  if (c.max_inflight_choose() < 1) return bad("max_inflight_choose", "must be >= 1");
  if (c.max_inflight_rewards() < 1) return bad("max_inflight_rewards", "must be >= 1");
  if (c.max_reward_streams() < 1) return bad("max_reward_streams", "must be >= 1");
  if (c.max_inflight_other() < 1) return bad("max_inflight_other", "must be >= 1");
  if (c.max_concurrent_streams() < 1) return bad("max_concurrent_streams", "must be >= 1");
  if (c.admission_delay_target_us() < 0 || c.admission_delay_target_us() > 10000000)
    return bad("admission_delay_target_us", "must be in [0, 10000000] (0: off)");
  if (c.admission_delay_floor() < 1 || c.admission_delay_floor() > 1000000)
    return bad("admission_delay_floor", "must be in [1, 1000000]");
  if (c.rpc_memory_limit_mb() < 16) return bad("rpc_memory_limit_mb", "must be >= 16");
  if (c.shutdown_grace_ms() < 1 || c.shutdown_grace_ms() > 3600000)
    return bad("shutdown_grace_ms", "must be in [1, 3600000]");
  if (c.blocking_workers() < 0 || c.blocking_workers() > 1024)
    return bad("blocking_workers", "must be in [0, 1024]");
  if (c.learner_batch_delay_us() < 0 || c.learner_batch_delay_us() > 1000000)
    return bad("learner_batch_delay_us", "must be in [0, 1000000]");
  if (c.memtable_budget_mb() < 8) return bad("memtable_budget_mb", "must be >= 8");
  if (c.has_replicated_log()) {
    const auto& r = c.replicated_log();
    if (r.nats_urls().empty()) return bad("replicated_log.nats_urls", "must name >= 1 URL");
    for (const std::string& u : r.nats_urls()) {
      if (u.empty()) return bad("replicated_log.nats_urls", "holds an empty URL");
    }
    for (char ch : r.stream()) {
      if (ch == ' ' || ch == '.' || ch == '*' || ch == '>')
        return bad("replicated_log.stream", "must not contain ' ', '.', '*' or '>'");
    }
    if (r.stream_replicas() < 1 || r.stream_replicas() > 5)
      return bad("replicated_log.stream_replicas", "must be in [1, 5]");
    if (r.publish_timeout_ms() < 1) return bad("replicated_log.publish_timeout_ms", "must be >= 1");
    if (r.tick_interval_ms() < 1) return bad("replicated_log.tick_interval_ms", "must be >= 1");
    if (r.apply_timeout_ms() < 1) return bad("replicated_log.apply_timeout_ms", "must be >= 1");
    if (r.max_publisher_lead_ms() < 0)
      return bad("replicated_log.max_publisher_lead_ms", "must be >= 0");
    if (r.duplicate_window_s() < 1) return bad("replicated_log.duplicate_window_s", "must be >= 1");
    // At most what nats-server's default max_payload (1 MiB, headers + data) takes, with 2 KiB
    // kept for a chunk's headers and stream name; a replica also checks it against its server's
    // actual max_payload at start (server/replicated/import_chunks.h, CheckChunkFitsMaxPayload).
    if (r.import_chunk_bytes() < 256 || r.import_chunk_bytes() > (1 << 20) - 2048)
      return bad("replicated_log.import_chunk_bytes",
                 "must be in [256, 1046528] (one NATS message of at most 1 MiB with its headers)");
    if (r.import_buffer_bytes() < r.import_chunk_bytes())
      return bad("replicated_log.import_buffer_bytes", "must be >= import_chunk_bytes");
    if (r.import_span_records() < 1)
      return bad("replicated_log.import_span_records", "must be >= 1");
    if (r.stream_max_messages() < 0)
      return bad("replicated_log.stream_max_messages", "must be >= 0 (0: no limit)");
    if (r.stream_max_bytes() < 0)
      return bad("replicated_log.stream_max_bytes", "must be >= 0 (0: no limit)");
    if (r.stream_max_age_s() < 0)
      return bad("replicated_log.stream_max_age_s", "must be >= 0 (0: no limit)");
  }
  if (c.block_cache_mb() < 8 || c.block_cache_mb() > (1 << 20))
    return bad("block_cache_mb", "must be in [8, 1048576]");
  if (absl::Status s = ValidateCheckpointRoot(c.checkpoint_root(), c.data_dir()); !s.ok()) return s;
  return absl::OkStatus();
}

storage::StoreOptions StoreOptionsOf(const bandit::server::v1::ServerConfig& c) {
  storage::StoreOptions o;
  o.path = c.data_dir();
  o.sync_writes = c.sync_writes();
  o.memtable_budget_bytes = static_cast<int64_t>(c.memtable_budget_mb()) << 20;
  o.block_cache_bytes = static_cast<int64_t>(c.block_cache_mb()) << 20;
  return o;
}

bandit::RegretOptions RegretOptionsOf(const bandit::server::v1::ServerConfig& c) {
  bandit::RegretOptions o;
  o.reservoir_size = c.regret_reservoir();
  o.recent_window = c.regret_recent_window();
  return o;
}

}  // namespace server
