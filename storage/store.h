// RocksDB-backed state of the bandit server. The data directory is the only state.
//
// Column families, key layouts and value encodings are documented in storage/FORMAT.md: records
// (records.proto, storage's own messages) behind a version byte, posteriors and regret samples in
// their own versioned encodings, and fixed-layout meta and deadline values.
//
// Atomicity: each Batch commits as one RocksDB WriteBatch (all or nothing, also across a crash).
// Durability: with sync_writes the WAL is fsynced per commit; without it a commit survives a
// process crash (the WAL write reached the OS) but a power loss may drop the last writes.
//
// Threading: a Store is thread-safe (RocksDB is); a Batch is not (build it on one thread).
#ifndef STORAGE_STORE_H_
#define STORAGE_STORE_H_

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/posterior.h"
#include "bandit/regret.h"
#include "bandit/storage/v1/records.pb.h"

namespace rocksdb {
class DB;
class Env;
class ColumnFamilyHandle;
class WriteBatch;
}  // namespace rocksdb

namespace storage {

using bandit::storage::v1::DecisionLogRecord;
using bandit::storage::v1::LogEvent;
using bandit::storage::v1::ModelCounters;
using bandit::storage::v1::OutcomeRecord;
using bandit::storage::v1::PendingDecision;
using bandit::storage::v1::StoredModel;

struct StoreOptions {
  std::string path;          // data directory; created if missing. Required.
  bool sync_writes = false;  // fsync the WAL on every commit
  int64_t block_cache_bytes = 64 << 20;  // RocksDB block cache
  // Memory of all column families' memtables together (RocksDB db_write_buffer_size): past
  // it the largest is flushed. Without it each of the 11 column families may hold up to
  // 2 x 64 MiB. 0 = no overall bound.
  int64_t memtable_budget_bytes = 128 << 20;
  // Environment (file system, clock) under the database; null = RocksDB's default. Tests pass
  // a fault-injecting one. Not owned; must outlive the Store.
  rocksdb::Env* env = nullptr;
};

// Which part of a model's regret state a slot belongs to.
enum class RegretPart : uint8_t { kReservoir = 0, kRecent = 1 };

class Store;

// A set of writes committed atomically by Store::Commit.
class Batch {
 public:
  ~Batch();
  Batch(Batch&&) noexcept;

  void PutModel(const StoredModel& model);
  void DeleteModelRow(std::string_view name);
  void PutArm(uint64_t model_id, std::string_view arm, const bandit::Posterior& posterior);
  void PutPending(const PendingDecision& pending);  // also writes the deadline index entry
  void DeletePending(const PendingDecision& pending);  // and its deadline index entry
  void PutEvent(uint64_t seq, const LogEvent& event);
  void PutOutcome(std::string_view event_id, const OutcomeRecord& outcome);
  void DeleteOutcome(std::string_view event_id);
  void PutDecisionRecord(uint64_t model_id, int64_t finalize_time_us,
                         const DecisionLogRecord& record);
  void DeleteDecisionRecord(uint64_t model_id, int64_t finalize_time_us, std::string_view event_id);
  void PutCounters(uint64_t model_id, const ModelCounters& counters);
  void PutRegretSlot(uint64_t model_id, RegretPart part, int slot,
                     const bandit::RegretSample& sample);
  void SetLearnerCursor(uint64_t seq);
  void SetNextModelId(uint64_t id);
  // Deletes the applied events with seq in [begin, end), one point delete each. Not a range
  // delete: every read of the events column family would re-fragment a growing pile of range
  // tombstones in the memtable (it cost ~40% of the server's CPU under Choose load), while
  // point tombstones below the learner's cursor are never visited (its scans seek past them)
  // and compaction drops them.
  void TrimEvents(uint64_t begin, uint64_t end);
  // Deletes every row keyed by the model id (arms, decisions, counters, regret).
  void DeleteModelData(uint64_t model_id);

  size_t Count() const;

 private:
  friend class Store;
  explicit Batch(Store* store);
  Store* store_;
  std::unique_ptr<rocksdb::WriteBatch> batch_;
};

class Store {
 public:
  // Opens (creating if needed) the database at options.path. Errors: INVALID_ARGUMENT for an
  // empty path; DATA_LOSS when RocksDB reports corruption (a damaged WAL, SST or MANIFEST: the
  // directory is not served); UNAVAILABLE for I/O errors and a directory locked by another
  // process; INTERNAL otherwise. The message names the path.
  static absl::StatusOr<std::unique_ptr<Store>> Open(const StoreOptions& options);
  ~Store();

  Batch NewBatch();
  absl::Status Commit(Batch& batch);

  absl::StatusOr<std::vector<StoredModel>> ListModels();
  absl::StatusOr<std::optional<StoredModel>> GetModel(std::string_view name);
  // nullopt: no stored posterior (the arm is at its prior).
  absl::StatusOr<std::optional<bandit::Posterior>> GetArm(uint64_t model_id, std::string_view arm);
  // Number of stored arms of a model (a prefix scan; O(arms)).
  absl::StatusOr<int64_t> CountArms(uint64_t model_id);
  absl::StatusOr<std::optional<PendingDecision>> GetPending(std::string_view event_id);
  absl::StatusOr<std::optional<OutcomeRecord>> GetOutcome(std::string_view event_id);
  absl::StatusOr<ModelCounters> GetCounters(uint64_t model_id);  // zeros when absent
  absl::StatusOr<uint64_t> GetLearnerCursor();   // 0 when absent: next seq to apply is cursor
  absl::StatusOr<uint64_t> GetNextModelId();     // 1 when absent

  // Calls fn(seq, event) for events with seq >= from in order, at most `limit`; returns the
  // number visited. fn returns false to stop early.
  absl::StatusOr<int> ScanEvents(uint64_t from, int limit,
                                 const std::function<bool(uint64_t, const LogEvent&)>& fn);
  // The largest stored event seq + 1, or 0 if there is none.
  absl::StatusOr<uint64_t> EndOfEvents();
  // Calls fn(deadline_us, event_id) for deadline entries with deadline_us < before_us, in
  // deadline order, at most `limit`.
  absl::StatusOr<int> ScanDeadlines(int64_t before_us, int limit,
                                    const std::function<bool(int64_t, std::string_view)>& fn);
  // Every pending decision (startup uses it to rebuild in-memory state).
  absl::Status ScanPending(const std::function<bool(const PendingDecision&)>& fn);
  // One decision record; nullopt when absent (never finalised, or swept by retention).
  absl::StatusOr<std::optional<DecisionLogRecord>> GetDecisionRecord(uint64_t model_id,
                                                                     int64_t finalize_time_us,
                                                                     std::string_view event_id);
  // Decision records of a model with finalize time in [start_us, end_us), in time order.
  absl::Status ScanDecisions(uint64_t model_id, int64_t start_us, int64_t end_us,
                             const std::function<bool(const DecisionLogRecord&)>& fn);
  // Regret samples of a model for `part`, in slot order.
  absl::Status ScanRegretSlots(uint64_t model_id, RegretPart part,
                               const std::function<bool(int, bandit::RegretSample)>& fn);
  // Every stored arm of a model.
  absl::Status ScanArms(uint64_t model_id,
                        const std::function<bool(std::string_view, bandit::Posterior)>& fn);

 private:
  friend class Batch;
  Store() = default;

  StoreOptions options_;
  std::unique_ptr<rocksdb::DB> db_;
  std::vector<rocksdb::ColumnFamilyHandle*> handles_;
  rocksdb::ColumnFamilyHandle* cf(int i) const { return handles_[i]; }
};

}  // namespace storage

#endif  // STORAGE_STORE_H_
