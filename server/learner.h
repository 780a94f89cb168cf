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
// Base state: each batch reads the arms it updates from the store (never from the readers'
// cache), and a read error fails the whole batch (nothing is committed, the cursor does not
// move, the batch is retried), so a posterior the learner did not load is never persisted.
// After the commit it publishes the new posteriors to the cache. Errors of the background loops
// are counted by kind (ServerCounters::errors) and retried.
//
// Poison events: a batch whose events fail to apply with DATA_LOSS or INVALID_ARGUMENT (an arm
// row that does not decode or has the wrong dimension, or an update that would leave an arm's
// posterior non-finite: LearnerBatch::CheckArms) would fail the same way on every retry and stop
// learning for every model. Such a batch is bisected instead: the longest prefix that applies is
// committed, and an event that fails alone is quarantined: written to the store with the reason
// (storage::QuarantinedEvent) in the batch that moves the cursor past it, so it is never applied,
// also after a restart; counted as ErrorKind::kLearnerPoison and logged. Every other event is
// still applied exactly once. The quarantined event's decision is dropped in the same commit
// (its pending row deleted, counted as dropped; a DECISION still counts as a decision), so no
// later event or expiry applies it against state that lacks the poison. Store errors outside
// applying (the scan, a commit: UNAVAILABLE, or DATA_LOSS when RocksDB stops writes) are not
// the events' fault and are retried as before.
//
// Threading: Start() launches two threads (apply, expiry); Stop() joins them. Drain,
// RunExclusive and the accessors are thread-safe; batches never run concurrently.
#ifndef SERVER_LEARNER_H_
#define SERVER_LEARNER_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <thread>

#include "absl/status/status.h"
#include "server/arm_cache.h"
#include "server/clock.h"
#include "server/counters.h"
#include "server/event_log.h"
#include "server/model_registry.h"
#include "storage/store.h"

namespace server {

struct LearnerOptions {
  int batch_size = 512;                          // events per WriteBatch
  // After the first new event, how long the apply loop waits for a full batch before applying
  // what is there: a batch reads, updates and writes each touched arm once, so one event per
  // batch (what an idle wait-then-apply loop gets under load) costs the whole batch overhead
  // per event. Adds at most this to the learner lag; 0 applies at once.
  int64_t batch_delay_us = 2000;
  int expiry_interval_ms = 100;                  // expiry scan period
  int64_t retention_us = 7LL * 86400 * 1000000;  // decision-log retention
  // On a replicated log (server/replicated/replica.h): no expiry thread (the replica's applier
  // derives expiries from the log clock and runs the retention sweep at log positions), and a
  // decision is finalised at its REWARD / EXPIRE event's time (the log clock there), not at
  // this replica's clock when it applies the batch, so every replica stores the same state.
  bool replicated = false;
};

class Learner {
 public:
  // The pointers must outlive the learner.
  Learner(storage::Store* store, ModelRegistry* models, ArmCache* cache, EventLog* log,
          ServerCounters* counters, const LearnerOptions& options, Clock clock);
  ~Learner();  // Stop()

  // Starts the apply and expiry threads. Stop() joins them; idempotent.
  void Start();
  void Stop();

  // Applies every event logged so far, on the calling thread (tests, restore and shutdown).
  // Returns the first batch error (the store's: UNAVAILABLE, DATA_LOSS); what was committed
  // before it stays committed.
  absl::Status Drain();

  // Logs an EXPIRE for every pending decision whose deadline is before clock() (what the
  // expiry thread does each interval), on the calling thread. Returns the store's error.
  absl::Status ExpireDue();

  // Runs fn while no batch is being applied (model delete and import replace arm state).
  absl::Status RunExclusive(const std::function<absl::Status()>& fn) {
    absl::MutexLock lock(&apply_mu_);
    return fn();
  }

  // Deletes the decision records (and outcomes) finalised before cutoff_us, what the expiry
  // thread does once a minute with cutoff = clock - retention. Returns the store's error.
  absl::Status SweepRetentionBefore(int64_t cutoff_us);

  int64_t batches_applied() const { return batches_.load(); }
  int64_t events_applied() const { return events_.load(); }
  // Events quarantined by this process (the store keeps every one ever: ScanQuarantined).
  int64_t events_quarantined() const { return quarantined_.load(); }

 private:
  // One attempt at committing up to `limit` events from the cursor.
  struct Attempt {
    absl::Status status;    // OK: committed
    bool poison = false;    // failed applying the events (DATA_LOSS / INVALID_ARGUMENT)
    int events = 0;         // events committed (OK)
    uint64_t first_seq = 0;           // the first event read (a failed attempt of one event
    storage::LogEvent first;          // is the poison)
  };
  // Applies up to batch_size events from the cursor, bisecting a poisoned batch (above);
  // returns how many events it consumed (applied or quarantined). `fold_all` stores every
  // model's rejection totals (Drain), not only the changed ones.
  absl::StatusOr<int> ApplyBatch(bool fold_all);
  Attempt TryBatch(bool fold_all, int limit) ABSL_EXCLUSIVE_LOCKS_REQUIRED(apply_mu_);
  // Records `e` as quarantined for `why` and moves the cursor past it, in one commit.
  absl::Status Quarantine(uint64_t seq, const storage::LogEvent& e, const absl::Status& why)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(apply_mu_);
  void ApplyLoop();
  void ExpiryLoop();
  absl::Status SweepRetention();

  storage::Store* const store_;
  ModelRegistry* const models_;
  ArmCache* const cache_;
  EventLog* const log_;
  ServerCounters* const counters_;
  const LearnerOptions options_;
  const Clock clock_;

  absl::Mutex apply_mu_;  // one batch at a time (ApplyLoop and Drain)
  std::atomic<bool> stop_{false};
  absl::Mutex stop_mu_;  // wakes the expiry thread's wait on Stop()
  bool stopping_ ABSL_GUARDED_BY(stop_mu_) = false;
  std::thread apply_thread_;
  std::thread expiry_thread_;
  std::atomic<int64_t> batches_{0};
  std::atomic<int64_t> events_{0};
  std::atomic<int64_t> quarantined_{0};
  int64_t last_sweep_us_ = 0;
};

}  // namespace server

#endif  // SERVER_LEARNER_H_
