// The learner: the single consumer of the event log. It applies events in sequence order, in
// batches; each batch's effects (posterior updates, pending rows removed, outcomes and decision
// log records written, counters and regret samples, and the new cursor) commit in one RocksDB
// WriteBatch, so each decision updates its arm exactly once, also across crashes.
//
// It also runs the expiry scan: pending decisions whose deadline passed get an EXPIRE event
// (through EventLog, which orders it against rewards), and the decision-log retention sweep.
//
// Updates are applied by decision time (Posterior::Update's `time`), so with forgetting the
// result does not depend on the order in which rewards arrived.
//
// Threading: Start() launches two threads (apply, expiry); Stop() joins them. Other methods are
// thread-safe.
#ifndef SERVER_LEARNER_H_
#define SERVER_LEARNER_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <thread>

#include "absl/status/status.h"
#include "server/arm_cache.h"
#include "server/event_log.h"
#include "server/model_registry.h"
#include "storage/store.h"

namespace server {

struct LearnerOptions {
  int batch_size = 512;              // events per WriteBatch
  int expiry_interval_ms = 100;      // expiry scan period
  int64_t retention_us = 7LL * 86400 * 1000000;  // decision-log retention
};

// Microseconds since the Unix epoch; injectable for tests.
using Clock = std::function<int64_t()>;
int64_t WallClockMicros();

class Learner {
 public:
  Learner(storage::Store* store, ModelRegistry* models, ArmCache* cache, EventLog* log,
          const LearnerOptions& options, Clock clock);
  ~Learner();

  void Start();
  void Stop();

  // Applies every event logged so far (tests and shutdown). Returns the first error.
  absl::Status Drain();

  // The current posterior of an arm: cache, then store, else the model's prior.
  static std::shared_ptr<const bandit::Posterior> LoadArm(storage::Store* store, ArmCache* cache,
                                                          const ModelState& model,
                                                          std::string_view arm);

  // Runs fn while no batch is being applied (model delete and import replace arm state).
  absl::Status RunExclusive(const std::function<absl::Status()>& fn) {
    absl::MutexLock lock(&apply_mu_);
    return fn();
  }

  int64_t batches_applied() const { return batches_.load(); }
  int64_t events_applied() const { return events_.load(); }

 private:
  // Applies up to batch_size events from the cursor; returns how many.
  absl::StatusOr<int> ApplyBatch();
  void ApplyLoop();
  void ExpiryLoop();
  absl::Status ExpireDue();
  absl::Status SweepRetention();

  storage::Store* const store_;
  ModelRegistry* const models_;
  ArmCache* const cache_;
  EventLog* const log_;
  const LearnerOptions options_;
  const Clock clock_;

  absl::Mutex apply_mu_;  // one batch at a time (ApplyLoop and Drain)
  std::atomic<bool> stop_{false};
  std::thread apply_thread_;
  std::thread expiry_thread_;
  std::atomic<int64_t> batches_{0};
  std::atomic<int64_t> events_{0};
  int64_t last_sweep_us_ = 0;
};

}  // namespace server

#endif  // SERVER_LEARNER_H_
