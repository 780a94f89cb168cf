// The ordered log of decision, reward and expiry events (RocksDB column family "events") and the
// rules that decide, at append time, what a reward is: accepted, duplicate, unknown or late.
//
// The learner is a pure consumer of this log (learner.h): it applies events in sequence order
// and moves its cursor in the same WriteBatch as their effects, so every event is applied
// exactly once across crashes. A later distributed log (several replicas consuming the same
// events) replaces this class, not the learner.
//
// Ordering argument: a reward and the expiry of the same decision are both decided under
// `mu_` against one clock, so a reward accepted before the deadline is logged before any
// EXPIRE of that decision, and an EXPIRE is never logged for a decision with a logged reward.
//
// Threading: thread-safe. Rewards, expiries and activations are decided under one mutex (their
// order is the ordering argument above: a reward is marked in `rewarded_` under it before its
// write starts, so no EXPIRE of that decision is decided while the reward is in flight).
// Decisions, rewards and activations only reserve their sequence number under it and write
// outside it, so concurrent callers share RocksDB's group commit (one WAL write, and one fsync
// with sync_writes, per group); expiries are written under it. Writes may then commit out of
// sequence order, so the learner reads only below visible_seq(), the first sequence number
// whose write is still in flight (a failed write leaves a hole, which the learner skips, and
// undoes its marks). A second reward or activation of an event waits for the outcome of one in
// flight before it is decided.
#ifndef SERVER_EVENT_LOG_H_
#define SERVER_EVENT_LOG_H_

#include <cstdint>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <string_view>
#include <unordered_set>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "server/model_registry.h"
#include "storage/store.h"

namespace server {

// What a reward turned out to be. Decided in one place (EventLog::AppendReward, after the
// request checks of server/rewards.cc) and counted once (server/rewards.cc).
enum class RewardVerdictKind {
  kAccepted,   // logged durably; the learner will apply it
  kDuplicate,  // a reward for this event was already accepted; nothing changed
  kUnknown,    // no such event (or its model was deleted)
  kLate,       // the reward window had ended; the default reward applies
  kInvalid,    // the request is wrong (bad field, out of the model's range, wrong model)
};

struct RewardVerdict {
  RewardVerdictKind kind = RewardVerdictKind::kInvalid;
  // Why, naming the field or the event, for every kind but kAccepted.
  std::string message;
  // The event's model when known (counted per model), else null.
  std::shared_ptr<const ModelState> model;
};

class EventLog {
 public:
  // max_lag: events logged but not yet applied beyond which appends are RESOURCE_EXHAUSTED.
  EventLog(storage::Store* store, int64_t max_lag);

  // Rebuilds the sequence counter and in-flight sets from the store. Call once before use.
  absl::Status Recover();

  // Logs a decision and stores it as pending, atomically. `client_id`: the event id came from
  // the client, so a reuse is ALREADY_EXISTS. Errors: RESOURCE_EXHAUSTED when the learner lags;
  // the store's (UNAVAILABLE, DATA_LOSS). Nothing is logged on error.
  absl::Status AppendDecision(const storage::PendingDecision& pending, bool client_id);
  // A task-group decision: one DECISION event and one pending row per task (`rows`, each keyed
  // by its row id, server/task_groups.h), all in one WriteBatch. `client_event_id`: the
  // client-visible id when the client chose it (then a reuse, as a plain event id or as any of
  // the rows, is ALREADY_EXISTS), empty when generated. Errors as AppendDecision.
  absl::Status AppendGroupDecision(const std::vector<storage::PendingDecision>& rows,
                                   std::string_view client_event_id);

  // Decides a reward and logs it when accepted. Returns the verdict: kAccepted once logged
  // durably; kDuplicate when a reward was already accepted; kUnknown for an unknown event or
  // one whose model was deleted; kLate when the window ended (checked against now_us, under the
  // same lock as expiry) and the model rejects late rewards (REJECT_LATE; under LEARN_LATE a
  // late reward for a decision still in the decision log is accepted and logged with late set);
  // kInvalid when the reward is outside the event's model's range or the
  // event belongs to another model than `expected_model` (may be null: not checked). The range
  // is checked first, so an invalid reward is never "duplicate". Counts nothing.
  // Errors (nothing logged): RESOURCE_EXHAUSTED when the learner lags; the store's
  // (UNAVAILABLE, DATA_LOSS).
  absl::StatusOr<RewardVerdict> AppendReward(std::string_view event_id, double reward,
                                             int64_t now_us, const ModelRegistry& models,
                                             const ModelState* expected_model);

  // Decides and logs the activation of a deferred decision (the item was shown), with the
  // verdict kinds of AppendReward: kAccepted once logged durably; kDuplicate when the decision
  // is already active (not deferred, activated, rewarded, or finalised as learned); kUnknown;
  // kLate when its window ended (a dropped decision stays dropped); kInvalid for another model
  // than `expected_model`. Errors as AppendReward.
  absl::StatusOr<RewardVerdict> AppendActivate(std::string_view event_id, int64_t now_us,
                                               const ModelRegistry& models,
                                               const ModelState* expected_model);

  // Logs the expiry of a pending decision whose deadline passed, unless it has a reward or an
  // expiry logged already. Returns whether it logged one. Errors as AppendDecision.
  absl::StatusOr<bool> AppendExpire(std::string_view event_id, uint64_t model_id, int64_t now_us);
  // AppendExpire for many decisions at once: every one that still has a pending row and no
  // reward or expiry logged gets an EXPIRE event, all in one WriteBatch (one commit, one fsync
  // with sync_writes) at consecutive sequence numbers, under one hold of the lock. Returns how
  // many it logged (repeated ids count once). Errors as AppendDecision; then nothing is logged.
  // Holds the lock across one point read per id and the commit: callers pass a bounded chunk
  // (the learner passes at most kMaxExpiryBatch). While staging (below), the events go into the
  // staged batch instead, and an error leaves the ones staged to EndStaging(false).
  struct DueExpiry {
    std::string event_id;
    uint64_t model_id = 0;
  };
  static constexpr size_t kMaxExpiryBatch = 128;
  absl::StatusOr<int> AppendExpiries(const std::vector<DueExpiry>& due, int64_t now_us);

  // Called by the learner after committing events up to (excluding) `end_seq`, with the event
  // ids it finalised, so they leave the in-flight sets.
  void MarkApplied(uint64_t end_seq, const std::vector<std::string>& finalized_ids);

  // Whether `id` has a pending row or an outcome in the store (a client event id reused, also
  // by the replicated log's publishers); errors: the store's. Thread-safe: reads the store only.
  absl::StatusOr<bool> Stored(const std::string& id) const;

  // ---- The replicated log (server/replicated/replica.h). Its applier thread is then the only
  // appender: it turns each stream record into local events and commits them, with its stream
  // cursor, in one WriteBatch of its own. Between BeginStaging and EndStaging (on that one
  // thread), AppendReward, AppendActivate, AppendExpire and StageDecision put their events into
  // `batch` instead of committing, skip the lag check (a verdict must not depend on how far this
  // replica's learner is behind), and keep their sequence numbers in flight (invisible to the
  // learner) until EndStaging.
  void BeginStaging(storage::Batch* batch);
  // `committed`: whether the caller's commit of the batch succeeded. If not, the staged marks
  // are undone (the events never existed; their sequence numbers become holes).
  void EndStaging(bool committed);
  // Stages a decision: its DECISION event and pending row. ALREADY_EXISTS when `client_id` and
  // the event id is pending or finalised. REQUIRES: between BeginStaging and EndStaging.
  absl::Status StageDecision(const storage::PendingDecision& pending, bool client_id);

  uint64_t end_seq() const;  // next sequence number to be assigned
  // Every event below this is committed (or a hole): what the learner may apply.
  uint64_t visible_seq() const;
  uint64_t applied_seq() const;  // learner cursor
  // Blocks until applied_seq() >= target or the timeout passes; returns applied_seq().
  uint64_t WaitForApplied(uint64_t target, absl::Duration timeout) const;
  // Blocks until visible_seq() > seq or the timeout passes; returns visible_seq().
  uint64_t WaitForEventsAfter(uint64_t seq, absl::Duration timeout) const;

 private:
  absl::Status CheckLagLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  uint64_t VisibleLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // What the store knows of an event: its pending row, else its outcome; `rejected` is set
  // when the event is unknown, belongs to another model than `expected_model`, or is pending
  // for a deleted model.
  struct Lookup {
    std::optional<storage::PendingDecision> pending;
    std::optional<storage::OutcomeRecord> outcome;
    std::shared_ptr<const ModelState> model;
    std::optional<RewardVerdict> rejected;
  };
  absl::StatusOr<Lookup> LookupLocked(const std::string& id, const ModelRegistry& models,
                                      const ModelState* expected_model)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Looks the event up; returns its rejection, else decide(id, lookup)'s verdict.
  template <typename Decide>
  absl::StatusOr<RewardVerdict> DecideLocked(std::string_view event_id, const ModelRegistry& models,
                                             const ModelState* expected_model, Decide decide)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // The decisions of AppendReward / AppendActivate once the event is found and not rejected.
  absl::StatusOr<RewardVerdict> RewardLocked(const std::string& id, const Lookup& l, double reward,
                                             int64_t now_us) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  absl::StatusOr<RewardVerdict> ActivateLocked(const std::string& id, const Lookup& l,
                                               int64_t now_us) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Appends the reward or activation `event` at a reserved sequence number, releasing mu_
  // during the write (its event id is in writing_ meanwhile). The caller's marks (rewarded_,
  // activated_) are set before and undone on error.
  absl::Status WriteUnlocked(const storage::LogEvent& event) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  storage::Store* const store_;
  const int64_t max_lag_;
  mutable absl::Mutex mu_;
  uint64_t next_seq_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t applied_seq_ ABSL_GUARDED_BY(mu_) = 0;
  // Event ids whose reward (resp. expiry) is logged but not applied yet.
  std::unordered_set<std::string> rewarded_ ABSL_GUARDED_BY(mu_);
  std::unordered_set<std::string> expired_ ABSL_GUARDED_BY(mu_);
  // Decisions whose write is in flight: their sequence numbers, and their client event ids (a
  // concurrent reuse of one is ALREADY_EXISTS before either is in the store).
  std::set<uint64_t> in_flight_ ABSL_GUARDED_BY(mu_);
  std::unordered_set<std::string> in_flight_ids_ ABSL_GUARDED_BY(mu_);
  // Deferred decisions whose activation is logged (until they are finalised).
  std::unordered_set<std::string> activated_ ABSL_GUARDED_BY(mu_);
  // Events whose reward or activation write is in flight (at most one per event).
  std::unordered_set<std::string> writing_ ABSL_GUARDED_BY(mu_);
  // Staging (replicated log): the caller's batch, and what was staged into it.
  struct Staged {
    uint64_t seq;
    ::bandit::storage::v1::EventType type;  // which mark EndStaging undoes on a failed commit
    std::string event_id;
  };
  // Stages `event` at the next sequence number. REQUIRES: stage_ != nullptr.
  void StageLocked(const storage::LogEvent& event) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  storage::Batch* stage_ ABSL_GUARDED_BY(mu_) = nullptr;
  std::vector<Staged> staged_ ABSL_GUARDED_BY(mu_);
};

}  // namespace server

#endif  // SERVER_EVENT_LOG_H_
