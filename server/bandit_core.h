// The service's behaviour, independent of gRPC: every RPC as a function from request proto to
// absl::Status / response proto. server/grpc_service.cc adapts it to the wire.
//
// Read path (Choose): model snapshot from the registry, arm snapshots from the hot-arm cache
// (filled from RocksDB on a miss), the policy, then one durable append of the decision. It never
// waits for the learner. Write path (Reward): one durable append, decided by EventLog.
//
// Threading: every method is thread-safe.
#ifndef SERVER_BANDIT_CORE_H_
#define SERVER_BANDIT_CORE_H_

#include <atomic>
#include <functional>
#include <memory>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "bandit/server/v1/server_config.pb.h"
#include "bandit/v1/bandit.pb.h"
#include "server/arm_cache.h"
#include "server/event_log.h"
#include "server/learner.h"
#include "server/model_registry.h"
#include "storage/store.h"

namespace server {

// Fills unset ServerConfig fields with their documented defaults.
void ApplyConfigDefaults(bandit::server::v1::ServerConfig* config);
// InvalidArgument naming the field.
absl::Status ValidateConfig(const bandit::server::v1::ServerConfig& config);

// Server-wide counters for /metrics.
struct ServerCounters {
  std::atomic<int64_t> choose{0};
  std::atomic<int64_t> rewards_accepted{0};
  std::atomic<int64_t> rewards_duplicate{0};
  std::atomic<int64_t> rewards_unknown{0};
  std::atomic<int64_t> rewards_late{0};
  std::atomic<int64_t> invalid_requests{0};
  std::atomic<int64_t> resource_exhausted{0};
};

class BanditCore {
 public:
  // Opens the store, restores models and regret state, applies any unapplied log tail, and
  // starts the learner. REQUIRES: config valid with defaults applied.
  static absl::StatusOr<std::unique_ptr<BanditCore>> Create(
      const bandit::server::v1::ServerConfig& config, Clock clock = WallClockMicros);
  ~BanditCore();

  absl::StatusOr<bandit::v1::Model> CreateModel(const bandit::v1::CreateModelRequest& req);
  absl::StatusOr<bandit::v1::Model> GetModel(const bandit::v1::GetModelRequest& req);
  absl::StatusOr<bandit::v1::ListModelsResponse> ListModels();
  absl::StatusOr<bandit::v1::Model> UpdateModel(const bandit::v1::UpdateModelRequest& req);
  absl::Status DeleteModel(const bandit::v1::DeleteModelRequest& req);
  absl::Status Choose(const bandit::v1::ChooseRequest& req, bandit::v1::ChooseResponse* resp);
  absl::StatusOr<bandit::v1::RewardResponse> Reward(const bandit::v1::RewardRequest& req);
  absl::StatusOr<bandit::v1::GetRegretResponse> GetRegret(const bandit::v1::GetRegretRequest& req);
  absl::StatusOr<bandit::v1::GetArmResponse> GetArm(const bandit::v1::GetArmRequest& req);
  // Calls fn for each record in finalisation-time order; fn returns false to stop.
  absl::Status ExportDecisions(const bandit::v1::ExportDecisionsRequest& req,
                               const std::function<bool(const bandit::v1::DecisionRecord&)>& fn);
  absl::StatusOr<bandit::v1::ImportModelResponse> ImportModel(
      const bandit::v1::ImportModelRequest& req);

  // Applies everything logged so far (tests, shutdown).
  absl::Status Drain() { return learner_->Drain(); }
  // Stops the learner after draining. Idempotent.
  void Shutdown();

  const ServerCounters& counters() const { return counters_; }
  uint64_t learner_lag() const { return log_->end_seq() - log_->applied_seq(); }
  int64_t cached_arms() const { return cache_->size(); }
  std::vector<std::shared_ptr<const ModelState>> models() const { return models_.All(); }

 private:
  BanditCore() = default;
  absl::Status Restore();
  absl::StatusOr<std::shared_ptr<const ModelState>> FindModel(std::string_view name,
                                                              std::string_view field) const;
  absl::StatusOr<bandit::v1::Model> ModelWithArmCount(const ModelState& state);
  std::string NewEventId();

  bandit::server::v1::ServerConfig config_;
  Clock clock_;
  std::unique_ptr<storage::Store> store_;
  ModelRegistry models_;
  std::unique_ptr<ArmCache> cache_;
  std::unique_ptr<EventLog> log_;
  std::unique_ptr<Learner> learner_;
  ServerCounters counters_;
  absl::Mutex admin_mu_;  // serialises model create/update/delete/import
  std::atomic<uint64_t> id_counter_{0};
  uint64_t id_salt_ = 0;
  std::atomic<bool> shut_down_{false};
};

}  // namespace server

#endif  // SERVER_BANDIT_CORE_H_
