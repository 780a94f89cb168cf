#include "server/metrics.h"

#include <civetweb.h>
#include <prometheus/collectable.h>
#include <prometheus/exposer.h>
#include <prometheus/metric_family.h>
#include <prometheus/registry.h>
#include <prometheus/text_serializer.h>

#include <deque>
#include <exception>
#include <limits>
#include <set>
#include <thread>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "server/counters.h"
#include "server/reports.h"

namespace server {
namespace {

using prometheus::ClientMetric;
using prometheus::MetricFamily;
using prometheus::MetricType;
using Labels = std::vector<ClientMetric::Label>;

// Builds the families of one scrape.
class Families {
 public:
  MetricFamily& Family(std::string name, std::string help, MetricType type) {
    out_.push_back(MetricFamily{std::move(name), std::move(help), type, {}});
    return out_.back();
  }
  void Counter(std::string name, std::string help, double v) {
    Add(Family(std::move(name), std::move(help), MetricType::Counter), {}, v);
  }
  void Gauge(std::string name, std::string help, double v) {
    Add(Family(std::move(name), std::move(help), MetricType::Gauge), {}, v);
  }
  static void Add(MetricFamily& f, Labels labels, double v) {
    ClientMetric m;
    m.label = std::move(labels);
    if (f.type == MetricType::Counter) {
      m.counter.value = v;
    } else {
      m.gauge.value = v;
    }
    f.metric.push_back(std::move(m));
  }
  std::vector<MetricFamily> Take() {
    return {std::make_move_iterator(out_.begin()), std::make_move_iterator(out_.end())};
  }

 private:
  // A deque: Family() hands out references that must survive later Family() calls.
  std::deque<MetricFamily> out_;
};

// The learner-lag histogram (log buckets, 4 per doubling) as a Prometheus histogram with one
// bucket per doubling: 10 us .. ~1.5 h, in seconds.
ClientMetric LagHistogram(const LatencyHistogram& h) {
  ClientMetric m;
  uint64_t cumulative = 0;
  for (int b = 0; b < LatencyHistogram::kBuckets; ++b) {
    cumulative += static_cast<uint64_t>(h.bucket_count(b));
    // The last bucket also holds everything longer; it is only counted in +Inf.
    if (b % 4 == 0 && b < LatencyHistogram::kBuckets - 1) {
      m.histogram.bucket.push_back({cumulative, LatencyHistogram::BucketUpperMicros(b) / 1e6});
    }
  }
  m.histogram.bucket.push_back({cumulative, std::numeric_limits<double>::infinity()});
  m.histogram.sample_count = cumulative;
  m.histogram.sample_sum = static_cast<double>(h.sum_micros()) / 1e6;
  return m;
}

// A scrape's regret estimate is re-scored at most this often per model, never by the scrape.
constexpr int64_t kRegretRefreshUs = 10 * 1000000;

// Re-scores the regret estimates that scrapes found older than kRegretRefreshUs, on its own
// thread (started by the first request), one model at a time: a scrape answers at once with
// the last estimate, and re-scoring competes with Choose for at most one core.
class RegretRefresher {
 public:
  explicit RegretRefresher(BanditCore* core) : core_(core) {}
  ~RegretRefresher() { Stop(); }

  // Asks for `model`'s estimate to be re-scored (once, however often asked meanwhile).
  void Want(const std::string& model) {
    absl::MutexLock lock(&mu_);
    if (stop_) return;
    wanted_.insert(model);
    if (!thread_.joinable()) thread_ = std::thread([this] { Loop(); });
  }
  // Joins the thread (after the re-score in progress). Idempotent; Want does nothing after it.
  void Stop() {
    {
      absl::MutexLock lock(&mu_);
      stop_ = true;
    }
    if (thread_.joinable()) thread_.join();
  }

 private:
  void Loop() {
    for (;;) {
      bandit::v1::GetRegretRequest req;
      {
        absl::MutexLock lock(&mu_);
        auto ready = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
          return stop_ || !wanted_.empty();
        };
        mu_.Await(absl::Condition(&ready));
        if (stop_) return;
        req.set_model(*wanted_.begin());
        wanted_.erase(wanted_.begin());
      }
      // Deleted meanwhile, or a store error: the next scrape asks again.
      (void)core_->reports().GetRegret(
          req, RegretReuse{.max_age_us = kRegretRefreshUs,
                           .max_behind_fraction = std::numeric_limits<double>::infinity()});
    }
  }

  BanditCore* const core_;
  absl::Mutex mu_;
  std::set<std::string> wanted_ ABSL_GUARDED_BY(mu_);
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  std::thread thread_;  // started and joined under the rules above (Want, Stop)
};

}  // namespace

// Reads the core at scrape time. Collect runs on the exposer's threads.
class CoreCollector final : public prometheus::Collectable {
 public:
  CoreCollector(BanditCore* core, const Admission* admission)
      : core_(core), admission_(admission), refresher_(core) {}
  std::vector<MetricFamily> Collect() const override;
  void StopRefresher() { refresher_.Stop(); }

 private:
  BanditCore* const core_;
  const Admission* const admission_;  // null: no admission metrics
  mutable RegretRefresher refresher_;
};

std::vector<MetricFamily> CoreCollector::Collect() const {
  const ServerCounters& c = core_->counters();
  Families f;
  f.Counter("bandit_decisions_total", "Choose decisions answered since the server started.",
            c.choose.load());
  MetricFamily& rewards = f.Family(
      "bandit_rewards_total",
      "Reward calls since the server started, by verdict (accepted, duplicate, unknown, late, "
      "invalid).",
      MetricType::Counter);
  Families::Add(rewards, {{"verdict", "accepted"}}, c.rewards_accepted.load());
  Families::Add(rewards, {{"verdict", "duplicate"}}, c.rewards_duplicate.load());
  Families::Add(rewards, {{"verdict", "unknown"}}, c.rewards_unknown.load());
  Families::Add(rewards, {{"verdict", "late"}}, c.rewards_late.load());
  Families::Add(rewards, {{"verdict", "invalid"}}, c.rewards_invalid.load());
  f.Counter("bandit_activations_total", "Deferred decisions activated since the server started.",
            c.activations.load());
  MetricFamily& errors =
      f.Family("bandit_errors_total",
               "Internal errors of the background loops by kind (retried, or the event dropped).",
               MetricType::Counter);
  for (int k = 0; k < static_cast<int>(ErrorKind::kNumKinds); ++k) {
    const auto kind = static_cast<ErrorKind>(k);
    Families::Add(errors, {{"kind", ErrorKindName(kind)}}, c.error_count(kind));
  }

  // On a replica the lag starts at the stream: records it knows of but has not applied count too
  // (server/replicated/shared_log.h, ReplicaLag), as they do for max_learner_lag there.
  const SharedLog* shared_log = core_->context().shared_log;
  f.Gauge("bandit_learner_lag_events",
          "Events logged but not yet applied by the learner (on a replica: plus the stream "
          "records it knows of but has not applied).",
          static_cast<double>(shared_log != nullptr ? shared_log->Lag().events()
                                                    : core_->learner_lag()));
  MetricFamily& lag = f.Family(
      "bandit_learner_lag_seconds",
      "Time from a decision to the posterior that includes it (when the learner applies it).",
      MetricType::Histogram);
  lag.metric.push_back(LagHistogram(c.learner_lag));

  if (const SharedLog* log = shared_log; log != nullptr) {
    f.Gauge("bandit_replica_apply_lag_seconds",
            "How far this replica's applier is behind the stream in time: the wall clock minus "
            "the log clock at its position, while it knows of records it has not applied (else "
            "0). bandit_learner_lag_seconds is in log time on a replica: it adds to this.",
            static_cast<double>(log->Lag().apply_age_us) * 1e-6);
    // One series per state, 1 for the current one (a replica's health says only SERVING or
    // NOT_SERVING; this says why).
    MetricFamily& state = f.Family(
        "bandit_replica_state",
        "This replica's state on the replicated log: serving, catching_up (applying the stream "
        "up to its last sequence as of the start), disconnected (from NATS), out_of_range (the "
        "stream's retention removed its position: restore it from a checkpoint).",
        MetricType::Gauge);
    const ReplicaState now = log->State();
    for (auto [name, s] : {std::pair{"serving", ReplicaState::kServing},
                           std::pair{"catching_up", ReplicaState::kCatchingUp},
                           std::pair{"disconnected", ReplicaState::kDisconnected},
                           std::pair{"out_of_range", ReplicaState::kOutOfRange}}) {
      Families::Add(state, {{"state", name}}, now == s ? 1.0 : 0.0);
    }
  }
  f.Gauge("bandit_arm_cache_entries", "Arm posteriors held in the hot-arm cache.",
          static_cast<double>(core_->cached_arms()));
  const ArmCache::Lookups lookups = core_->arm_cache_lookups();
  MetricFamily& cache =
      f.Family("bandit_arm_cache_lookups_total",
               "Hot-arm cache lookups since the server started, by result.", MetricType::Counter);
  Families::Add(cache, {{"result", "hit"}}, lookups.hits);
  Families::Add(cache, {{"result", "miss"}}, lookups.misses);
  const int64_t total = lookups.hits + lookups.misses;
  f.Gauge("bandit_arm_cache_hit_ratio",
          "Hits / lookups of the hot-arm cache since the server started (0 before any lookup).",
          total > 0 ? static_cast<double>(lookups.hits) / static_cast<double>(total) : 0.0);

  // Per model: the persisted totals of GetRegret (they survive restarts) and the estimate.
  MetricFamily& decisions =
      f.Family("bandit_model_decisions_total", "Decisions answered per model (persisted).",
               MetricType::Counter);
  MetricFamily& outcomes = f.Family(
      "bandit_model_rewards_total",
      "Per model (persisted): rewards learned (accepted), decisions finalised with the default "
      "reward because none came within the window (defaulted), and rejected rewards "
      "(duplicate, unknown, late).",
      MetricType::Counter);
  MetricFamily& dropped = f.Family(
      "bandit_model_dropped_decisions_total",
      "Deferred decisions never activated, dropped unlearned (persisted).", MetricType::Counter);
  MetricFamily& pending =
      f.Family("bandit_pending_decisions", "Decisions waiting for a reward or their window's end.",
               MetricType::Gauge);
  MetricFamily& regret =
      f.Family("bandit_regret_cumulative",
               "Estimated cumulative regret per model (bandit/regret.h: re-scored reservoir).",
               MetricType::Gauge);
  MetricFamily& regret_interval =
      f.Family("bandit_regret_cumulative_interval",
               "Bounds of the cumulative regret estimate's interval (bound=lower|upper).",
               MetricType::Gauge);
  MetricFamily& rate =
      f.Family("bandit_regret_recent_rate", "Estimated regret per decision over the recent window.",
               MetricType::Gauge);
  MetricFamily& rate_interval = f.Family(
      "bandit_regret_recent_rate_interval",
      "Bounds of the recent regret rate's interval (bound=lower|upper).", MetricType::Gauge);
  MetricFamily& regret_age = f.Family(
      "bandit_regret_estimate_age_seconds",
      "Age of the regret estimate this scrape reports (re-scored in the background once older "
      "than 10 s).",
      MetricType::Gauge);
  // Counters are read now; the regret estimate is the last one made (re-scored here only when
  // the model has none yet), and a stale one is re-scored by the refresher for later scrapes.
  const RegretReuse any_age{.max_age_us = std::numeric_limits<int64_t>::max(),
                            .max_behind_fraction = std::numeric_limits<double>::infinity()};
  for (const auto& model : core_->models()) {
    bandit::v1::GetRegretRequest req;
    req.set_model(model->name());
    int64_t age_us = 0;
    absl::StatusOr<bandit::v1::GetRegretResponse> r =
        core_->reports().GetRegret(req, any_age, &age_us);
    if (!r.ok()) continue;  // deleted meanwhile, or a store error: absent from this scrape
    const std::string& name = model->name();
    if (age_us > kRegretRefreshUs) refresher_.Want(name);
    Families::Add(regret_age, {{"model", name}}, static_cast<double>(age_us) / 1e6);
    Families::Add(decisions, {{"model", name}}, r->decisions());
    Families::Add(outcomes, {{"model", name}, {"verdict", "accepted"}}, r->rewards_received());
    Families::Add(outcomes, {{"model", name}, {"verdict", "defaulted"}}, r->defaulted());
    Families::Add(outcomes, {{"model", name}, {"verdict", "duplicate"}}, r->duplicate_rewards());
    Families::Add(outcomes, {{"model", name}, {"verdict", "unknown"}}, r->unknown_rewards());
    Families::Add(outcomes, {{"model", name}, {"verdict", "late"}}, r->late_rewards());
    Families::Add(dropped, {{"model", name}}, r->dropped());
    Families::Add(pending, {{"model", name}}, r->pending());
    Families::Add(regret, {{"model", name}}, r->cumulative_regret());
    Families::Add(regret_interval, {{"bound", "lower"}, {"model", name}},
                  r->cumulative_regret_lo());
    Families::Add(regret_interval, {{"bound", "upper"}, {"model", name}},
                  r->cumulative_regret_hi());
    Families::Add(rate, {{"model", name}}, r->recent_regret_rate());
    Families::Add(rate_interval, {{"bound", "lower"}, {"model", name}}, r->recent_regret_rate_lo());
    Families::Add(rate_interval, {{"bound", "upper"}, {"model", name}}, r->recent_regret_rate_hi());
  }

  const storage::StoreStats st = core_->store_stats();
  f.Gauge("bandit_rocksdb_live_data_bytes", "RocksDB's estimate of live data.", st.live_data_bytes);
  f.Gauge("bandit_rocksdb_sst_files_bytes", "Size of all RocksDB SST files.", st.sst_files_bytes);
  f.Gauge("bandit_rocksdb_memtable_bytes", "Size of RocksDB's memtables.", st.memtable_bytes);
  f.Gauge("bandit_rocksdb_pending_compaction_bytes",
          "Bytes RocksDB estimates compaction must rewrite to reach its target shape.",
          st.pending_compaction_bytes);
  f.Gauge("bandit_rocksdb_writes_stopped", "1 while RocksDB stops writes (a write stall).",
          st.writes_stopped ? 1 : 0);
  f.Gauge("bandit_rocksdb_delayed_write_rate_bytes",
          "Rate in bytes/s RocksDB throttles writes to during a slowdown (0: none).",
          st.delayed_write_rate);
  MetricFamily& stalls =
      f.Family("bandit_rocksdb_write_stalls_total",
               "Write stalls RocksDB entered since the server started, by kind (stop, slowdown).",
               MetricType::Counter);
  Families::Add(stalls, {{"kind", "stop"}}, st.write_stops);
  Families::Add(stalls, {{"kind", "slowdown"}}, st.write_slowdowns);
  f.Counter("bandit_storage_resumes_total",
            "Times storage writes resumed (RocksDB DB::Resume) after a write or background fault.",
            c.storage_resumes.load());

  if (admission_ != nullptr) {
    MetricFamily& in_flight = f.Family(
        "bandit_admission_in_flight",
        "Admitted calls in flight per RPC class (class), bounded by the config field (limit).",
        MetricType::Gauge);
    MetricFamily& limit = f.Family("bandit_admission_limit",
                                   "The in-flight bound of each RPC class (the config field).",
                                   MetricType::Gauge);
    MetricFamily& shed = f.Family(
        "bandit_admission_shed_total",
        "Calls refused with RESOURCE_EXHAUSTED because their class was at its limit (or, "
        "limit admission_delay_target_us, its oldest call in flight was older than the target).",
        MetricType::Counter);
    for (int i = 0; i < static_cast<int>(RpcClass::kNumClasses); ++i) {
      const auto rc = static_cast<RpcClass>(i);
      const Labels labels = {{"class", RpcClassLabel(rc)}, {"limit", RpcClassLimitField(rc)}};
      Families::Add(in_flight, labels, static_cast<double>(admission_->in_flight(rc)));
      Families::Add(limit, labels, static_cast<double>(admission_->limit(rc)));
      // By rule: the count limit (limit = its field), the queueing delay (limit =
      // admission_delay_target_us, Choose and Reward/Activate only).
      const int64_t for_delay = admission_->shed_for_delay(rc);
      Families::Add(shed, labels, static_cast<double>(admission_->shed(rc) - for_delay));
      if (admission_->delay_rule(rc)) {
        Families::Add(shed,
                      {{"class", RpcClassLabel(rc)}, {"limit", "admission_delay_target_us"}},
                      static_cast<double>(for_delay));
      }
    }
    f.Counter("bandit_admission_refused_draining_total",
              "Calls refused with UNAVAILABLE during a graceful shutdown.",
              static_cast<double>(admission_->refused_draining()));
  }
  return f.Take();
}

MetricsExporter::MetricsExporter(BanditCore* core, const Admission* admission)
    : rpc_registry_(std::make_shared<prometheus::Registry>()),
      rpc_metrics_(std::make_unique<RpcMetrics>(*rpc_registry_)),
      core_collector_(std::make_shared<CoreCollector>(core, admission)),
      health_registry_(std::make_shared<prometheus::Registry>()) {}

MetricsExporter::~MetricsExporter() { Stop(); }

std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>
MetricsExporter::NewInterceptorFactory() {
  return rpc_metrics_->NewInterceptorFactory();
}

bool HttpServerHasIpv6() {
  // civetweb's feature bit 8: "IPv6 support".
  return mg_check_feature(8) != 0;
}

absl::StatusOr<int> MetricsExporter::Serve(const std::string& address) {
  if (exposer_ != nullptr) return absl::FailedPreconditionError("metrics already served");
  if (!address.empty() && address.front() == '[' && !HttpServerHasIpv6()) {
    // civetweb would only say "null context when constructing CivetServer".
    return absl::UnavailableError(absl::StrCat(
        "metrics_address ", address,
        " is IPv6, and this build's HTTP server (civetweb, under prometheus-cpp's Exposer) has no "
        "IPv6 support (Debian 12's libcivetweb 1.15 is built without USE_IPV6): use an IPv4 "
        "address, e.g. 127.0.0.1:9090, or 0.0.0.0:9090 where the scraper cannot reach "
        "loopback"));
  }
  try {
    // civetweb's "listening_ports" syntax: "127.0.0.1:9090", "[::1]:9090".
    exposer_ = std::make_unique<prometheus::Exposer>(address, /*num_threads=*/2);
  } catch (const std::exception& e) {
    return absl::UnavailableError(
        absl::StrCat("metrics_address ", address, " cannot be served: ", e.what()));
  }
  exposer_->RegisterCollectable(rpc_registry_);
  exposer_->RegisterCollectable(core_collector_);
  // GET /healthz: 200 from the same HTTP threads without collecting the core (Docker's
  // HEALTHCHECK); the body is only the exposer's own counters for that path.
  exposer_->RegisterCollectable(health_registry_, "/healthz");
  const std::vector<int> ports = exposer_->GetListeningPorts();
  if (ports.empty()) {
    exposer_.reset();
    return absl::UnavailableError(
        absl::StrCat("metrics_address ", address, ": the HTTP server reports no port"));
  }
  return ports.front();
}

void MetricsExporter::Stop() {
  exposer_.reset();
  core_collector_->StopRefresher();
}

std::string MetricsExporter::Render() const {
  std::vector<MetricFamily> families = rpc_registry_->Collect();
  std::vector<MetricFamily> core = core_collector_->Collect();
  families.insert(families.end(), std::make_move_iterator(core.begin()),
                  std::make_move_iterator(core.end()));
  return prometheus::TextSerializer().Serialize(families);
}

}  // namespace server
