// The server's behaviour, independent of gRPC, wired in one place. Each concept has its own
// class and file: ModelAdmin (model_admin.h), Decisions (decisions.h, Choose), Rewards
// (rewards.h), Reports (reports.h: regret, arms, the decision log), GroupAdmin (group_admin.h:
// task groups), CheckpointWriter (checkpoint.h: copies of the data directory).
// server/grpc_service.cc adapts them to the wire.
//
// Threading: every method is thread-safe.
#ifndef SERVER_BANDIT_CORE_H_
#define SERVER_BANDIT_CORE_H_

#include <atomic>
#include <memory>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/server/v1/server_config.pb.h"
#include "server/checkpoint.h"
#include "server/clock.h"
#include "server/core_context.h"
#include "server/decisions.h"
#include "server/group_admin.h"
#include "server/model_admin.h"
#include "server/reports.h"
#include "server/rewards.h"

namespace server {

class BanditCore {
 public:
  // Opens the store (config.data_dir, or options.path of `store_options` when given for tests),
  // restores models and regret state, applies any unapplied log tail, and starts the learner's
  // threads. Errors: the store's (DATA_LOSS for a corrupt directory, UNAVAILABLE for I/O or a
  // directory locked by another process). REQUIRES: config validated with defaults applied.
  static absl::StatusOr<std::unique_ptr<BanditCore>> Create(
      const bandit::server::v1::ServerConfig& config, Clock clock = WallClockMicros,
      const storage::StoreOptions* store_options = nullptr);
  ~BanditCore();  // Shutdown()

  ModelAdmin& admin() { return *admin_; }
  Decisions& decisions() { return *decisions_; }
  Rewards& rewards() { return *rewards_; }
  Reports& reports() { return *reports_; }
  GroupAdmin& groups() { return *groups_; }
  CheckpointWriter& checkpoints() { return *checkpoints_; }

  // Applies everything logged so far (tests, shutdown); the learner's first error.
  absl::Status Drain() { return core_.learner->Drain(); }
  // The Drain RPC: waits (at most req.max_wait, default and cap 1 s; the learner thread does
  // the work) until every event logged before the call is applied and, with after_applied, one
  // past it. Never fails; caught_up says whether the first condition held.
  bandit::v1::DrainResponse WaitForLearner(const bandit::v1::DrainRequest& req);
  // Logs the expiry of every decision due by the clock (tests with a manual clock).
  absl::Status ExpireDue() { return core_.learner->ExpireDue(); }
  // Stops the learner after draining. Idempotent.
  void Shutdown();

  ServerCounters& counters() { return core_.counters; }
  const ServerCounters& counters() const { return core_.counters; }
  uint64_t learner_lag() const { return core_.log->end_seq() - core_.log->applied_seq(); }
  int64_t cached_arms() const { return core_.cache->size(); }
  ArmCache::Lookups arm_cache_lookups() const { return core_.cache->lookups(); }
  storage::StoreStats store_stats() const { return core_.store->Stats(); }
  // The store's background checksum pass (storage::Store::WaitForVerification): nullopt while
  // it runs (waiting at most `timeout`), else OK or the DATA_LOSS naming the damaged file.
  std::optional<absl::Status> WaitForStorageVerification(absl::Duration timeout) const {
    return core_.store->WaitForVerification(timeout);
  }
  std::vector<std::shared_ptr<const ModelState>> models() const { return core_.models.All(); }

  // The replicated log (config.replicated_log): its replica reads and writes the core's parts
  // (server/replicated/replica.h) and, once attached, Choose, Reward, Activate, model admin and
  // Drain go through it. REQUIRES: before serving; `log` outlives the core's use of it.
  CoreContext& context() { return core_; }
  void AttachSharedLog(SharedLog* log) { core_.shared_log = log; }

 private:
  BanditCore() = default;
  absl::Status Restore();

  CoreContext core_;
  std::unique_ptr<ModelAdmin> admin_;
  std::unique_ptr<Decisions> decisions_;
  std::unique_ptr<Rewards> rewards_;
  std::unique_ptr<Reports> reports_;
  std::unique_ptr<GroupAdmin> groups_;
  std::unique_ptr<CheckpointWriter> checkpoints_;
  std::atomic<bool> shut_down_{false};
};

}  // namespace server

#endif  // SERVER_BANDIT_CORE_H_
