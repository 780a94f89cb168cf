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
// Faults (storage/FORMAT.md, "Faults and corruption", says what each costs):
//   - A failed commit (an I/O error or ENOSPC on the WAL, a failed WAL sync) returns UNAVAILABLE;
//     RocksDB then refuses writes (a background error), and so does a failed background flush or
//     compaction. The next Commit first calls DB::Resume(), which flushes the memtables to new
//     files and starts a new WAL, then commits: once the disk is healthy the store writes again
//     on its own, no reopen. I/O errors are made resumable (RocksDB would call a plain I/O error
//     on the write path fatal; the store downgrades it to a hard error, see store.cc). Reads keep
//     working throughout. A failed synced commit means "outcome unknown": the batch had reached
//     the OS and may be replayed, whole, by a later open; a failed unsynced one is never visible.
//   - A read that fails with an I/O error is UNAVAILABLE, never "absent"; it succeeds once the
//     fault clears.
//   - Corruption is DATA_LOSS, never served: block checksums are verified on every read and, in
//     the background after Open (or at Open: StoreOptions), over every SST file; once the
//     background pass finds a damaged file every Commit is DATA_LOSS. A damaged WAL record fails
//     Open (WALRecoveryMode::kTolerateCorruptedTailRecords), except an incomplete record at the very
//     end of the last WAL, which is what a crash in the middle of a write leaves and was never
//     acknowledged. Messages name the damaged file. Corruption RocksDB meets in the background
//     stops writes for good (DATA_LOSS) until the directory is restored.
//   - Every failed call is reported once to StoreOptions::on_fault, by kind.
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
#include "absl/time/time.h"
#include "absl/types/span.h"
#include "bandit/posterior.h"
#include "bandit/regret.h"
#include "bandit/storage/v1/records.pb.h"

namespace rocksdb {
class DB;
class Env;
class ColumnFamilyHandle;
class Status;
class WriteBatch;
}  // namespace rocksdb

namespace storage {

using bandit::storage::v1::DecisionLogRecord;
using bandit::storage::v1::LogEvent;
using bandit::storage::v1::ModelCounters;
using bandit::storage::v1::OutcomeRecord;
using bandit::storage::v1::PendingDecision;
using bandit::storage::v1::QuarantinedEvent;
using bandit::storage::v1::StoredGroup;
using bandit::storage::v1::StoredModel;

// What a failed store call was (StoreOptions::on_fault; the server counts them by kind).
enum class StoreFault : uint8_t {
  kWriteFailed,  // a commit failed: I/O error, ENOSPC, failed sync, or writes stopped after one
  kReadFailed,   // a read failed with an I/O error
  kCorruption,   // a checksum, format or value check failed (DATA_LOSS)
  kBackground,   // a background flush or compaction failed; writes stop until resumed
  kResumed,      // not a fault: writes resumed (DB::Resume succeeded) after one
};
const char* StoreFaultName(StoreFault fault);

struct StoreOptions {
  std::string path;          // data directory; created if missing. Required.
  bool sync_writes = false;  // fsync the WAL on every commit
  int64_t block_cache_bytes = 64 << 20;  // RocksDB block cache
  // Every block of every SST file is read once to check its checksum, so a damaged file is
  // found even if nothing reads it. At open (DB::VerifyChecksum) a damaged file stops the start,
  // but the start waits for one read of the whole directory (86 s on a 1.4 GB directory of a
  // million arms on a loaded 2-core machine); in the background (the default) the store serves
  // at once and, from StartVerification, a thread checks the live files one by one: what it finds is
  // DATA_LOSS from WaitForVerification and from every later Commit (writes stop for good), and
  // kCorruption to on_fault. Reads check the blocks they touch either way. At open wins if both.
  bool verify_checksums_on_open = false;
  bool verify_checksums_in_background = true;
  // WAL bytes kept across all column families (RocksDB max_total_wal_size): past it, the
  // column families whose memtables pin the oldest WAL are flushed. Bounds what a start after a
  // crash replays. 0 = RocksDB's default (4 x the memtables' total, unbounded with a budget).
  int64_t max_total_wal_bytes = 128 << 20;
  // A clean close (the destructor) flushes every memtable first, so the next open replays no
  // WAL. Tests of WAL recovery turn it off: a close without it leaves what a crash leaves.
  bool flush_on_close = true;
  // Memory of all column families' memtables together (RocksDB db_write_buffer_size): past
  // it the largest is flushed. Without it each of the 11 column families may hold up to
  // 2 x 64 MiB. 0 = no overall bound.
  int64_t memtable_budget_bytes = 128 << 20;
  // Environment (file system, clock) under the database; null = RocksDB's default. Tests pass
  // a fault-injecting one. Not owned; must outlive the Store.
  rocksdb::Env* env = nullptr;
  // Called once per failed call, on the failing thread (a caller's, or one of RocksDB's
  // background threads for kBackground), and once per successful resume. Must be cheap, must not
  // call the Store, and what it captures must outlive the Store. Empty: not reported.
  std::function<void(StoreFault)> on_fault;
};

// RocksDB's own gauges, summed over the column families (for the server's metrics). Sizes in
// bytes; the stall counts are RocksDB's since the database was opened.
struct StoreStats {
  int64_t live_data_bytes = 0;           // rocksdb.estimate-live-data-size
  int64_t sst_files_bytes = 0;           // rocksdb.total-sst-files-size
  int64_t memtable_bytes = 0;            // rocksdb.cur-size-all-mem-tables
  int64_t pending_compaction_bytes = 0;  // rocksdb.estimate-pending-compaction-bytes
  bool writes_stopped = false;           // rocksdb.is-write-stopped
  int64_t delayed_write_rate = 0;        // rocksdb.actual-delayed-write-rate (bytes/s; 0: none)
  int64_t write_stops = 0;               // rocksdb.cfstats io_stalls.total_stop
  int64_t write_slowdowns = 0;           // rocksdb.cfstats io_stalls.total_slowdown
};

// What Store::CreateCheckpoint wrote.
struct CheckpointInfo {
  std::string directory;        // the checkpoint's directory (absolute)
  uint64_t learner_cursor = 0;  // meta learner_cursor inside it (GetLearnerCursor's meaning)
  int64_t size_bytes = 0;       // bytes of its files (hard-linked SST files count whole)
  int64_t files = 0;            // files in it
};

// Which part of a model's regret state a slot belongs to.
enum class RegretPart : uint8_t { kReservoir = 0, kRecent = 1 };

class Store;

// A set of writes committed atomically by Store::Commit.
// One chunk of an ImportModel request on the replicated log, as Batch::PutReplicaImportChunk
// stores it (storage/FORMAT.md: u8 version 1, u64 sequence, u32 count, then the bytes).
struct ReplicaImportChunk {
  std::string import_id;
  uint32_t index = 0;
  uint32_t count = 0;     // chunks of the whole import
  uint64_t sequence = 0;  // the stream sequence that carried it
  std::string data;
};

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
  void PutGroup(const StoredGroup& group);  // column family "groups", keyed by name
  void DeleteGroup(std::string_view name);
  void SetLearnerCursor(uint64_t seq);
  void SetNextModelId(uint64_t id);
  // The replicated log (server/replicated/): the last stream sequence this directory reflects
  // and the log clock there, committed with the local events that record produced.
  void SetReplicaCursor(uint64_t stream_sequence, int64_t log_clock_us);
  // A replica's per-model rejected-reward totals (duplicate / unknown / late), as its applier
  // judged the stream's records: committed with the record judged, so they are exact across a
  // crash (meta "replica_rejections/" + u64 model id; storage/FORMAT.md).
  struct RejectionTotals {
    int64_t duplicate = 0;
    int64_t unknown = 0;
    int64_t late = 0;
  };
  void PutReplicaRejections(uint64_t model_id, const RejectionTotals& totals);
  // An event the learner will never apply (meta "quarantine/" + seq; storage/FORMAT.md).
  void PutQuarantined(const QuarantinedEvent& q);
  // The replicated log's open ImportModel chunks (server/replicated/import_chunks.h): one row per
  // chunk (meta "replica_import/" + import id + "/" + u32 index), written in the batch that
  // moves the stream cursor past it, deleted (every row of the import) in the batch that
  // applies or drops the import (rows of indexes [0, count)). REQUIRES: import_id holds no '/'.
  void PutReplicaImportChunk(const ReplicaImportChunk& chunk);
  void DeleteReplicaImport(std::string_view import_id, uint32_t count);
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
  // Corruption found at Open names the damaged file: a WAL record (kTolerateCorruptedTailRecords
  // reports any damage but an incomplete last record), a MANIFEST, or an SST block (every block
  // is checked when verify_checksums_on_open; otherwise the background pass reports it).
  static absl::StatusOr<std::unique_ptr<Store>> Open(const StoreOptions& options);
  ~Store();

  Batch NewBatch();
  // Commits the batch atomically. If an earlier failure stopped writes, first resumes them
  // (DB::Resume). Errors: UNAVAILABLE (I/O error, ENOSPC, failed sync, or the resume failed or
  // is in progress on another thread: retry later); DATA_LOSS when RocksDB met corruption (writes
  // stay stopped). On error nothing of the batch is visible, but after a failed *synced* write
  // the batch may reappear, whole, after a reopen.
  absl::Status Commit(Batch& batch);

  absl::StatusOr<std::vector<StoredModel>> ListModels();
  absl::StatusOr<std::optional<StoredModel>> GetModel(std::string_view name);
  // Every task group, by name. DATA_LOSS for an undecodable row.
  absl::StatusOr<std::vector<StoredGroup>> ListGroups();
  // nullopt: no stored posterior (the arm is at its prior).
  absl::StatusOr<std::optional<bandit::Posterior>> GetArm(uint64_t model_id, std::string_view arm);
  // The stored posteriors of several arms of one model, read with one RocksDB MultiGet (one
  // snapshot, the lookups batched per file): (*out)[i] is arms[i]'s, nullopt when not stored.
  // `out` is resized to arms.size(). Errors as GetArm's, for the first arm that fails (out is
  // then unspecified). Arms may repeat.
  absl::Status GetArms(uint64_t model_id, absl::Span<const std::string_view> arms,
                       std::vector<std::optional<bandit::Posterior>>* out);
  // Number of stored arms of a model (a prefix scan; O(arms)).
  absl::StatusOr<int64_t> CountArms(uint64_t model_id);
  absl::StatusOr<std::optional<PendingDecision>> GetPending(std::string_view event_id);
  absl::StatusOr<std::optional<OutcomeRecord>> GetOutcome(std::string_view event_id);
  absl::StatusOr<ModelCounters> GetCounters(uint64_t model_id);  // zeros when absent
  absl::StatusOr<uint64_t> GetLearnerCursor();   // 0 when absent: next seq to apply is cursor
  absl::StatusOr<uint64_t> GetNextModelId();     // 1 when absent
  // What Batch::SetReplicaCursor stored; zeros when absent (a fresh replica: read from 1).
  struct ReplicaCursor {
    uint64_t stream_sequence = 0;
    int64_t log_clock_us = 0;
  };
  absl::StatusOr<ReplicaCursor> GetReplicaCursor();
  // What Batch::PutReplicaRejections stored for the model; nullopt when absent (no rejection
  // judged yet, or a directory from before they were kept). DATA_LOSS for a malformed value.
  absl::StatusOr<std::optional<Batch::RejectionTotals>> GetReplicaRejections(uint64_t model_id);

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
  // Every quarantined event, in seq order.
  absl::Status ScanQuarantined(const std::function<bool(const QuarantinedEvent&)>& fn);
  // Every stored ImportModel chunk of the replicated log, by import id then index. DATA_LOSS
  // for an undecodable row.
  absl::Status ScanReplicaImportChunks(const std::function<bool(const ReplicaImportChunk&)>& fn);
  // Every stored arm of a model.
  absl::Status ScanArms(uint64_t model_id,
                        const std::function<bool(std::string_view, bandit::Posterior)>& fn);
  // Writes an openable copy of the whole database to `directory` (a RocksDB Checkpoint: memtables
  // are flushed first, SST files are hard-linked when `directory` is on the data directory's
  // file system and copied otherwise, MANIFEST and live WAL are copied). The copy is a data
  // directory like any other: Store::Open (a server's data_dir) opens it, and it shares no state
  // with this store (a later compaction here only drops its own links). It holds every commit
  // that returned before the call, none that started after it returned, and any commit in
  // between whole or not at all.
  // REQUIRES: nothing moves the learner cursor during the call (the server holds
  // Learner::RunExclusive), so the reported cursor is the one inside the checkpoint; a cursor
  // that moved anyway is ABORTED (the directory is removed).
  // Errors: INVALID_ARGUMENT for an empty or relative path; ALREADY_EXISTS when `directory` (or
  // RocksDB's "<directory>.tmp") exists; NOT_FOUND when its parent directory does not exist;
  // UNAVAILABLE for an I/O error or full disk (nothing is left behind) and while writes are
  // stopped (the flush cannot run); DATA_LOSS once corruption stopped writes. Thread-safe.
  absl::StatusOr<CheckpointInfo> CreateCheckpoint(const std::string& directory);

  // RocksDB's in-memory statistics; reads no data, never fails (a property RocksDB does not
  // report stays 0). Thread-safe.
  StoreStats Stats() const;

  // Every read method above returns UNAVAILABLE for an I/O error and DATA_LOSS for corruption
  // (a failed checksum, or a value that does not decode), never a default value.

  // Whether writes are stopped by an earlier failure (the next Commit tries to resume them).
  bool writes_stopped() const;

  // Starts the background checksum pass (StoreOptions::verify_checksums_in_background) over
  // the SST files live now; a no-op when the pass is off or already started. The server calls
  // it once it has restored its state, so what the pass finds never races with start-up writes:
  // it turns a serving server NOT_SERVING. Thread-safe.
  void StartVerification();
  // The background checksum pass, waiting at most `timeout` for it to end: nullopt until it
  // has started and ended, else its outcome: OK when every SST file checked clean (also at
  // once when the pass is off), DATA_LOSS naming the first damaged file, UNAVAILABLE when a
  // file could not be read (an I/O error; not retried). Thread-safe.
  std::optional<absl::Status> WaitForVerification(absl::Duration timeout) const;

 private:
  friend class Batch;
  class Health;
  Store();

  // Maps a RocksDB status and reports a failure to on_fault (`io_kind` for I/O errors).
  absl::Status Check(const rocksdb::Status& s, StoreFault io_kind) const;
  // Reports a value that failed to decode (a DATA_LOSS status) and passes it on.
  absl::Status Corrupt(absl::Status s) const;
  template <typename T>
  absl::StatusOr<std::optional<T>> GetProto(int cf, std::string_view key, std::string_view what);
  absl::StatusOr<uint64_t> GetU64(std::string_view key, uint64_t fallback);
  absl::Status ResumeWrites();
  // The background checksum pass over `files` (paths, with each file's largest seqno).
  void VerifyFiles(std::vector<std::pair<std::string, uint64_t>> files);

  StoreOptions options_;
  std::shared_ptr<Health> health_;            // shared with RocksDB's listener
  std::unique_ptr<rocksdb::DB> db_;
  std::vector<rocksdb::ColumnFamilyHandle*> handles_;
  class Verification;
  std::unique_ptr<Verification> verification_;  // the background checksum pass, if any
  rocksdb::ColumnFamilyHandle* cf(int i) const { return handles_[i]; }
};

}  // namespace storage

#endif  // STORAGE_STORE_H_
