// The replicated log as the server core sees it (issue 12; server/replicated/README.md): what
// Choose (also on a task group), Reward, Activate, model and task-group administration
// (ImportModel included) and Drain do instead of writing the embedded event log when the
// server runs on a JetStream stream. Header-only, so server_core builds
// without libnats; the implementation is server/replicated/replica.h.
//
// Threading: every method is thread-safe and may block (a publish, then a wait for this
// replica's applier).
#ifndef SERVER_REPLICATED_SHARED_LOG_H_
#define SERVER_REPLICATED_SHARED_LOG_H_

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/time/time.h"
#include "bandit/v1/bandit.pb.h"
#include "server/event_log.h"
#include "server/model_registry.h"
#include "storage/store.h"

namespace server {

// Where a replica is with respect to serving (CheckServing's reasons; metric
// bandit_replica_state).
enum class ReplicaState { kServing, kCatchingUp, kDisconnected, kOutOfRange };

// How far a replica's posteriors are behind the stream (server/replicated/README.md, "Learner
// lag on a replica"). A replica knows of the stream what it has read and what its publishes
// (Choose, Reward, its ticks, Drain's barrier) were acknowledged at; it does not ask the stream
// per call.
struct ReplicaLag {
  // Records the replica knows the stream holds (its highest sequence read or acknowledged, or
  // the catch-up target) and its applier has not applied.
  uint64_t stream_records = 0;
  // Local events its applier logged that its learner has not applied yet.
  uint64_t local_events = 0;
  // While stream_records > 0: the wall clock minus the log clock at the applier's position
  // (about the age of the oldest record not applied); else 0.
  int64_t apply_age_us = 0;
  // The lag in events: each stream record counts as one (a decision, reward or activation
  // becomes one local event; a tick becomes the expiries it derives, often none).
  uint64_t events() const { return stream_records + local_events; }
};

// The lag rule of Choose, Reward and Activate on a replica, the embedded log's own
// (EventLog::AppendDecision): OK while lag.events() < max_learner_lag, so this replica's calls
// never take it past max_learner_lag (other replicas' publishes may: then it refuses until
// its applier and learner caught up); else RESOURCE_EXHAUSTED naming max_learner_lag, the lag
// and its two parts. Checked before anything is published.
inline absl::Status CheckReplicaLag(const ReplicaLag& lag, int64_t max_learner_lag,
                                    const std::string& stream) {
  if (max_learner_lag <= 0 || lag.events() < static_cast<uint64_t>(max_learner_lag)) {
    return absl::OkStatus();
  }
  return absl::ResourceExhaustedError(absl::StrCat(
      "max_learner_lag (", max_learner_lag, "): this replica's learner is ", lag.events(),
      " events behind stream ", stream, " (", lag.stream_records, " records not applied, ",
      lag.local_events, " local events not learned); nothing was published; retry with backoff "
      "or on another replica"));
}

class SharedLog {
 public:
  virtual ~SharedLog() = default;

  // Choose: appends the decision (the whole pending row, scored here) to the stream and returns
  // once the stream acknowledged it (stored on a quorum); every replica's applier then stores it
  // with the log clock's decision time and deadline. Errors: RESOURCE_EXHAUSTED when this
  // replica lags (CheckReplicaLag; nothing published); ALREADY_EXISTS when `client_id`
  // and the event id is known here or the stream already holds a decision with it (a retry
  // within the duplicate window); UNAVAILABLE when no acknowledgement came (no quorum, the
  // connection down): outcome unknown, a retry with the same event id is deduplicated.
  virtual absl::Status PublishDecision(const storage::PendingDecision& pending, bool client_id) = 0;
  // Choose on a task of a task group: one record with every task's row (server/task_groups.h),
  // under the client-visible event id `event_id`; each replica's applier stores the rows that
  // the group's tasks still have at that position, alike. Errors as PublishDecision's.
  virtual absl::Status PublishGroupDecision(const std::vector<storage::PendingDecision>& rows,
                                            std::string_view event_id, bool client_id) = 0;

  // Reward / Activate: appends the record, waits until this replica's applier has applied it,
  // and returns the verdict given at its position (the same on every replica). A retry the
  // stream deduplicates answers the first copy's verdict, kAccepted turned into kDuplicate.
  // `model`: the model the request named (null: none). Not counted: the applier counts every
  // record's verdict once, on every replica. Errors: RESOURCE_EXHAUSTED (CheckReplicaLag,
  // nothing published; a reward outside the range of a decision held here is answered
  // kInvalid first); UNAVAILABLE (no acknowledgement, or not applied here within the apply
  // timeout: retry with the same event id).
  virtual absl::StatusOr<RewardVerdict> PublishReward(std::string_view event_id, double reward,
                                                      const ModelState* model) = 0;
  virtual absl::StatusOr<RewardVerdict> PublishActivate(std::string_view event_id,
                                                        const ModelState* model) = 0;

  // Model administration through the stream: applied by every replica at the same position.
  // Answers what the local application answered (ModelAdmin's contract), or UNAVAILABLE as
  // above.
  virtual absl::StatusOr<bandit::v1::Model> CreateModel(
      const bandit::v1::CreateModelRequest& req) = 0;
  virtual absl::StatusOr<bandit::v1::Model> UpdateModel(
      const bandit::v1::UpdateModelRequest& req) = 0;
  virtual absl::Status DeleteModel(const bandit::v1::DeleteModelRequest& req) = 0;
  // ImportModel: the request in chunks (server/replicated/import_chunks.h), applied by every
  // replica at the position of the last chunk. Answers ModelAdmin's result there, or ABORTED
  // when the replicas dropped the import (a chunk missing, the import buffer full: retry), or
  // UNAVAILABLE as above (a retry publishes a new import; applying one twice leaves the same
  // state, but its version is counted twice).
  virtual absl::StatusOr<bandit::v1::ImportModelResponse> ImportModel(
      const bandit::v1::ImportModelRequest& req) = 0;
  // Task groups (GroupAdmin's contracts), as model administration.
  virtual absl::StatusOr<bandit::v1::TaskGroup> CreateGroup(
      const bandit::v1::CreateGroupRequest& req) = 0;
  virtual absl::Status DeleteGroup(const bandit::v1::DeleteGroupRequest& req) = 0;

  // The Drain RPC: waits at most max_wait until this replica has applied everything the stream
  // held at the call (and its learner every local event that produced). Returns whether it did.
  // "Held at the call": up to a tick it publishes, so it may take up to the publish timeout
  // beyond max_wait, and answers false without a quorum.
  virtual bool WaitCaughtUp(absl::Duration max_wait) = 0;

  // Whether this replica may serve (Choose, Reward, Activate, model admin; also its health):
  // OK once it has applied the stream's last sequence as of its start and while connected;
  // UNAVAILABLE otherwise, saying why: "replica catching up: applied X of Y", the NATS
  // connection down, or the stream no longer holding its position (OUT_OF_RANGE: it serves
  // again only when restored from a checkpoint). Cheap (atomics); any thread.
  virtual absl::Status CheckServing() const = 0;
  virtual ReplicaState State() const = 0;
  // This replica's lag (metrics: bandit_learner_lag_events is lag.events() on a replica).
  // Cheap (atomics and two short locks); any thread.
  virtual ReplicaLag Lag() const = 0;
};

// What a serving RPC checks first: OK without a replicated log.
inline absl::Status CheckReplicaServing(const SharedLog* log) {
  return log == nullptr ? absl::OkStatus() : log->CheckServing();
}

}  // namespace server

#endif  // SERVER_REPLICATED_SHARED_LOG_H_
