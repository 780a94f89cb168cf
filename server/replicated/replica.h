// One bandit-server replica on the JetStream log (issue 12; server/replicated/README.md,
// "Server on the log"): the SharedLog the core's RPC paths call, and the applier that turns the
// stream into this replica's local events.
//
// - RPC paths: Choose publishes the scored decision (a task group's: every task's row in one
//   record) and answers after the PubAck; Reward, Activate, model and group admin publish,
//   then wait until the applier has passed their sequence and answer the verdict (or admin
//   result) recorded there; ImportModel publishes its chunks in order and waits at the last.
// - Applier (one thread): reads the stream in order from the replica's stream cursor. For each
//   record it moves the log clock to T = max(clock, effective publisher time), expires (in
//   (deadline, event id) order) every open decision with deadline < T, then applies the record
//   through the embedded EventLog's own rules with now = T (EventLog::BeginStaging), and
//   commits the local events it produced together with the stream cursor and T in one
//   WriteBatch: a crash neither loses nor doubles a stream record. Verdicts are therefore a pure
//   function of the stream prefix, the same on every replica. The learner applies the local
//   events as on a single server (no expiry thread; finalised at the events' log times).
// - Admin records (model create / update / delete / import, task-group create / delete) wait
//   until the learner has applied every earlier local event (the learner reads model specs at
//   apply time), then apply with the cursor in the change's WriteBatch. An import comes in
//   chunks (import_chunks.h): each buffered chunk is stored (meta row) in the batch that moves
//   the cursor past it, and the whole import applies at its last chunk, deleting those rows.
//   The decision-log retention sweep runs the same way, when the log clock crosses a minute.
// - Ticker (one thread): publishes tick:<floor(now / tick_interval)> each interval.
// - Rejected rewards (duplicate / unknown / late) are counted by the applier only, and their
//   per-model totals committed in the judged record's WriteBatch (restored at start), so they
//   are exact across a crash like every other effect.
// - Readiness: a replica serves (health SERVING; CheckServing OK) once it has applied the
//   stream's last sequence as of its start, while connected, and never after OUT_OF_RANGE
//   (retention removed its position: restore it from another replica's checkpoint).
// - Learner lag (SharedLog::Lag, CheckReplicaLag): the stream records it knows of (read, or
//   acknowledged to any of its publishes, ticks included) but has not applied, plus the local
//   events its learner has not applied. Choose, Reward and Activate are refused with
//   RESOURCE_EXHAUSTED (max_learner_lag) before publishing once it reaches max_learner_lag.
// - Hold (replicated_log.hold_at_sequence): the applier applies nothing past that sequence.
//
// Threading: the SharedLog methods are thread-safe; Start/Stop from one thread.
#ifndef SERVER_REPLICATED_REPLICA_H_
#define SERVER_REPLICATED_REPLICA_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "bandit/server/v1/server_config.pb.h"
#include "server/bandit_core.h"
#include "server/replicated/import_chunks.h"
#include "server/replicated/jetstream_client.h"
#include "server/replicated/shared_log.h"

namespace server::replicated {

// Subjects of the stream (README, "Stream and subject layout").
inline constexpr char kSubjects[] = "bandit.events.>";
inline constexpr char kDecisionSubject[] = "bandit.events.decision";
inline constexpr char kRewardSubject[] = "bandit.events.reward";
inline constexpr char kActivateSubject[] = "bandit.events.activate";
inline constexpr char kCreateModelSubject[] = "bandit.events.admin.create_model";
inline constexpr char kUpdateModelSubject[] = "bandit.events.admin.update_model";
inline constexpr char kDeleteModelSubject[] = "bandit.events.admin.delete_model";
inline constexpr char kTickSubject[] = "bandit.events.tick";
// A task group's decision: every task's row in one record (message id d:<event id>).
inline constexpr char kGroupDecisionSubject[] = "bandit.events.group_decision";
// One chunk of an ImportModelRequest (message id import:<id>:<i>/<n>, import_chunks.h).
inline constexpr char kImportModelSubject[] = "bandit.events.admin.import_model";
inline constexpr char kCreateGroupSubject[] = "bandit.events.admin.create_group";
inline constexpr char kDeleteGroupSubject[] = "bandit.events.admin.delete_group";

// What a replica has done, for metrics, tests and the load tool.
struct ReplicaStats {
  uint64_t applied_sequence = 0;  // the stream cursor
  // The stream's last sequence when this process started (0 until the stream said); serving
  // begins once applied_sequence reaches it.
  uint64_t catch_up_target = 0;
  bool caught_up = false;
  // The stream no longer holds applied_sequence + 1 (retention): restore from a checkpoint.
  bool out_of_range = false;
  uint64_t oldest_held = 0;  // the oldest sequence the stream held when it said so
  int64_t log_clock_us = 0;
  int64_t records_applied = 0;    // by this process
  int64_t expiries = 0;           // derived by this process
  int64_t apply_errors = 0;       // store errors retried, undecodable records skipped
  int64_t ticks_published = 0;
  int64_t open_decisions = 0;
  // The highest stream sequence this replica knows the stream holds (read or acknowledged).
  uint64_t known_sequence = 0;
};

class Replica final : public SharedLog {
 public:
  // Connects to config.nats_urls, creates or checks the stream (retention included), restores
  // the cursor, the log clock, the open decisions and the rejection totals from the core's
  // store, reads the stream's last sequence (the catch-up target), writes the log clock to
  // *log_clock_us (what the core's Clock reads: model times, scoring), and starts the applier
  // and the ticker. It returns before it caught up: serving() says when.
  // The core must have been created with the same config (its learner without expiry thread).
  // Errors: INVALID_ARGUMENT (config); UNAVAILABLE (no NATS server answers, no meta leader);
  // FAILED_PRECONDITION (the stream exists with another configuration); the store's.
  static absl::StatusOr<std::unique_ptr<Replica>> Start(
      BanditCore* core, const bandit::server::v1::ReplicatedLogConfig& config,
      std::atomic<int64_t>* log_clock_us);
  ~Replica() override;  // Stop()

  // Stops the ticker and the applier (a record being applied is finished or not committed).
  // Idempotent. Call before the core shuts down.
  void Stop();

  // Whether this replica can serve: it has applied the stream's last sequence as of its start,
  // is connected to NATS, and its stream position is still held by the stream (false for good
  // after OUT_OF_RANGE: it must be restored from a checkpoint). CheckServing says why not.
  bool serving() const;
  ReplicaStats stats() const;

  // SharedLog (server/replicated/shared_log.h).
  absl::Status PublishDecision(const storage::PendingDecision& pending, bool client_id) override;
  absl::StatusOr<RewardVerdict> PublishReward(std::string_view event_id, double reward,
                                              const ModelState* model) override;
  absl::StatusOr<RewardVerdict> PublishActivate(std::string_view event_id,
                                                const ModelState* model) override;
  absl::StatusOr<bandit::v1::Model> CreateModel(const bandit::v1::CreateModelRequest& req) override;
  absl::StatusOr<bandit::v1::Model> UpdateModel(const bandit::v1::UpdateModelRequest& req) override;
  absl::Status DeleteModel(const bandit::v1::DeleteModelRequest& req) override;
  absl::Status PublishGroupDecision(const std::vector<storage::PendingDecision>& rows,
                                    std::string_view event_id, bool client_id) override;
  absl::StatusOr<bandit::v1::ImportModelResponse> ImportModel(
      const bandit::v1::ImportModelRequest& req) override;
  absl::StatusOr<bandit::v1::TaskGroup> CreateGroup(
      const bandit::v1::CreateGroupRequest& req) override;
  absl::Status DeleteGroup(const bandit::v1::DeleteGroupRequest& req) override;
  bool WaitCaughtUp(absl::Duration max_wait) override;
  absl::Status CheckServing() const override;
  ReplicaState State() const override;
  ReplicaLag Lag() const override;

 private:
  // What the applier recorded for a record a caller may be waiting for.
  struct Result {
    absl::Status status;                  // admin: the local application's status
    std::optional<RewardVerdict> verdict;  // reward / activate
    std::optional<bandit::v1::Model> model;
    std::optional<bandit::v1::ImportModelResponse> import;
    std::optional<bandit::v1::TaskGroup> group;
  };
  Replica(BanditCore* core, bandit::server::v1::ReplicatedLogConfig config,
          std::atomic<int64_t>* log_clock_us, std::unique_ptr<JetStreamClient> js);

  absl::Status Restore();
  void ApplyLoop();
  void TickLoop();
  // Applies one record (retried by the loop on a store error: nothing of it was committed).
  absl::Status ApplyMessage(const LogMessage& m);
  absl::Status ApplyAdmin(const LogMessage& m, int64_t t);
  // The last chunk of an import (import_chunks.h): the whole request applied at its position,
  // with the cursor and the removal of the import's buffered chunks in one WriteBatch.
  absl::Status ApplyImport(const LogMessage& m, int64_t t, const ChunkId& id);
  // Rebuilds the ImportAssembler from the chunks the store holds (at start, after Restore).
  absl::Status RestoreImports();
  // The end of an admin record: `r` recorded for the caller. `hooked`: the change's own batch
  // (with the cursor) was committed or failed; otherwise a batch with the cursor and `also` is
  // committed here (the record was refused alike everywhere), unless the refusal is a store
  // error of this replica (returned: the record is retried).
  absl::Status FinishAdmin(const LogMessage& m, int64_t t, Result r, bool hooked,
                           const std::function<void(storage::Batch&)>& also);
  // Forgets a dropped import, keeping why for its caller.
  void NoteDroppedImport(const std::string& import_id, std::string reason);
  // Group decision records: the rows, decoded (empty: undecodable).
  static std::vector<storage::PendingDecision> DecodeGroupRows(const std::string& data);
  absl::Status SweepIfDue(int64_t t);
  // Puts the model's rejection totals after verdict `v` (duplicate / unknown / late) into the
  // record's batch; nothing for other verdicts.
  void StageRejection(const RewardVerdict& v, storage::Batch& batch);
  // Blocks until the learner has applied every local event logged so far (or stop).
  void WaitForLearner();
  // js_->Publish on this replica's stream, except for a "duplicate of sequence 0" PubAck: the
  // stream leader records a message id when it *proposes* the message, with sequence 0 until
  // the proposal commits (nats-server 2.9), so a publish whose proposal was lost with the quorum
  // leaves its id behind for the duplicate window, and every retry would be answered
  // "duplicate" although nothing was stored (a lost decision or reward). Such an ack is
  // republished under a derived id `<id>~<n>` when `derive` (decisions, rewards, activations:
  // the applier's own rules make a second copy a no-op, should the lost proposal still commit),
  // else answered UNAVAILABLE. Thread-safe.
  absl::StatusOr<PublishAck> Publish(std::string_view subject, const std::string& message_id,
                                     std::string_view data, bool derive);
  // ALREADY_EXISTS (naming `named`) when this replica holds a decision or outcome under `id`.
  absl::Status CheckUnused(std::string_view id, std::string_view named);
  // Publish of a decision record (`d:<event id>`, derived ids allowed) that answers a
  // duplicate PubAck with ALREADY_EXISTS.
  absl::Status PublishDecisionRecord(std::string_view subject, std::string_view event_id,
                                     std::string_view data);
  // An admin record (`m:<random>`) published and applied: the applier's result, or its error
  // status, or ABORTED when the result is no longer known (`rpc` names the call).
  absl::StatusOr<Result> PublishAdmin(std::string_view subject, std::string_view rpc,
                                      const std::string& data);
  // Publishes and waits for the applier's result at the acknowledged sequence.
  absl::StatusOr<std::pair<PublishAck, std::optional<Result>>> PublishAndWait(
      std::string_view subject, std::string message_id, const std::string& data);
  void Record(uint64_t seq, std::optional<Result> r);
  // Reads the stream's last sequence as the catch-up target, once (false: the stream did not
  // answer; asked again before the next fetch).
  bool LearnCatchUpTarget();
  void NoteCaughtUpLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void NoteOutOfRange(const absl::Status& s);
  // The stream holds at least `seq` (a publish of this replica acknowledged there, a record
  // read, a tick's or barrier's acknowledgement, the catch-up target): raises known_.
  void NoteKnown(uint64_t seq);
  // CheckReplicaLag on Lag() with the core's max_learner_lag.
  absl::Status CheckLag() const;
  // The sequence the applier stops at: the hold, else the largest.
  uint64_t HoldSequence() const;
  // Waits until the applier's sleep would end or Stop is called; false once stopping.
  bool Pause(absl::Duration d);
  absl::Status PreCheckReward(std::string_view event_id, double reward, bool activate,
                              const ModelState* named,
                              std::optional<RewardVerdict>* rejected);

  BanditCore* const core_;
  CoreContext& c_;
  const bandit::server::v1::ReplicatedLogConfig config_;
  std::atomic<int64_t>* const log_clock_us_;
  std::unique_ptr<JetStreamClient> js_;

  // Applier thread only.
  std::unique_ptr<StreamReader> reader_;
  int64_t clock_us_ = 0;
  // Open decisions: (deadline, event id) in expiry order, and by id (deadline, model id).
  std::set<std::pair<int64_t, std::string>> open_;
  absl::flat_hash_map<std::string, std::pair<int64_t, uint64_t>> open_ids_;
  // Chunks of imports not complete yet (mirrored in the store's replica_import rows).
  ImportAssembler imports_;
  // Why recent imports were dropped, for the caller waiting on their last chunk (memory only,
  // bounded; after a restart the caller is told "not open").
  std::map<std::string, std::string> dropped_imports_;

  mutable absl::Mutex mu_;
  uint64_t applied_seq_ ABSL_GUARDED_BY(mu_) = 0;
  std::map<uint64_t, Result> results_ ABSL_GUARDED_BY(mu_);  // bounded: kMaxResults newest
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  std::atomic<bool> out_of_range_{false};
  std::atomic<uint64_t> oldest_held_{0};
  // Readiness: the stream's last sequence at start (known once target_known_), reached.
  std::atomic<bool> target_known_{false};
  std::atomic<uint64_t> catch_up_target_{0};
  std::atomic<bool> caught_up_{false};
  uint64_t start_sequence_ = 0;  // the cursor at start (for the catch-up log line)
  absl::Time start_time_;
  // The highest sequence this replica knows the stream holds (NoteKnown): the lag (Lag()), and
  // what Drain waits for (never below a publish of this replica that was acknowledged).
  std::atomic<uint64_t> known_{0};
  std::atomic<int64_t> records_{0}, expiries_{0}, errors_{0}, ticks_{0}, open_count_{0};
  std::thread apply_thread_;
  std::thread tick_thread_;
};

}  // namespace server::replicated

#endif  // SERVER_REPLICATED_REPLICA_H_
