#include "storage/store.h"

#include <cstdlib>
#include <map>

#include <rocksdb/cache.h>
#include <rocksdb/convenience.h>
#include <rocksdb/db.h>
#include <rocksdb/env.h>
#include <rocksdb/filter_policy.h>
#include <rocksdb/listener.h>
#include <rocksdb/options.h>
#include <rocksdb/slice.h>
#include <rocksdb/table.h>
#include <rocksdb/utilities/checkpoint.h>
#include <rocksdb/write_batch.h>

#include <atomic>
#include <cstdarg>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <optional>
#include <thread>

#include "absl/base/thread_annotations.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "bandit/absl_compat.h"
#include "google/protobuf/message_lite.h"

namespace storage {
namespace {

// Column family order; never reorder (Open maps names, but the indices are used in code).
enum Cf {
  kDefault = 0,
  kModels,
  kArms,
  kPending,
  kDeadlines,
  kEvents,
  kOutcomes,
  kDecisions,
  kCounters,
  kRegret,
  kMeta,
  kGroups,  // added after format 1: opening an older directory creates it empty
  kNumCf
};
const char* const kCfNames[kNumCf] = {"default",  "models",   "arms",      "pending",
                                      "deadlines", "events",  "outcomes",  "decisions",
                                      "counters", "regret",   "meta",      "groups"};

constexpr char kValueVersion = 1;
constexpr std::string_view kCursorKey = "learner_cursor";
constexpr std::string_view kNextModelIdKey = "next_model_id";
constexpr std::string_view kReplicaCursorKey = "replica_stream_cursor";
constexpr std::string_view kReplicaClockKey = "replica_log_clock";
constexpr std::string_view kQuarantinePrefix = "quarantine/";
constexpr std::string_view kReplicaImportPrefix = "replica_import/";
constexpr std::string_view kReplicaRejectionsPrefix = "replica_rejections/";
constexpr char kRejectionsVersion = 1;

void AppendBe64(std::string* out, uint64_t v) {
  for (int i = 7; i >= 0; --i) out->push_back(static_cast<char>((v >> (8 * i)) & 0xFF));
}
void AppendBe32(std::string* out, uint32_t v) {
  for (int i = 3; i >= 0; --i) out->push_back(static_cast<char>((v >> (8 * i)) & 0xFF));
}
uint64_t ReadBe64(std::string_view s) {
  uint64_t v = 0;
  for (int i = 0; i < 8; ++i) v = (v << 8) | static_cast<uint8_t>(s[i]);
  return v;
}
uint32_t ReadBe32(std::string_view s) {
  uint32_t v = 0;
  for (int i = 0; i < 4; ++i) v = (v << 8) | static_cast<uint8_t>(s[i]);
  return v;
}
std::string Be64(uint64_t v) {
  std::string s;
  AppendBe64(&s, v);
  return s;
}
// Signed microseconds map to unsigned order-preserving keys.
uint64_t TimeKey(int64_t us) { return static_cast<uint64_t>(us) ^ (1ULL << 63); }

std::string ModelKey(uint64_t model_id, std::string_view rest) {
  std::string k = Be64(model_id);
  k.append(rest.data(), rest.size());
  return k;
}
std::string DeadlineKey(int64_t deadline_us, std::string_view event_id) {
  std::string k = Be64(TimeKey(deadline_us));
  k.append(event_id.data(), event_id.size());
  return k;
}
std::string DecisionKey(uint64_t model_id, int64_t finalize_us, std::string_view event_id) {
  std::string k = Be64(model_id);
  AppendBe64(&k, TimeKey(finalize_us));
  k.append(event_id.data(), event_id.size());
  return k;
}
std::string RegretKey(uint64_t model_id, RegretPart part, int slot) {
  std::string k = Be64(model_id);
  k.push_back(static_cast<char>(part));
  AppendBe32(&k, static_cast<uint32_t>(slot));
  return k;
}

std::string Encode(const google::protobuf::MessageLite& m) {
  std::string s(1, kValueVersion);
  m.AppendToString(&s);
  return s;
}
template <typename T>
absl::Status Decode(std::string_view bytes, T* out, std::string_view what) {
  if (bytes.empty() || bytes[0] != kValueVersion) {
    return absl::DataLossError(absl::StrCat(bandit::Sv(what), ": unknown value version"));
  }
  if (!out->ParseFromArray(bytes.data() + 1, static_cast<int>(bytes.size() - 1))) {
    return absl::DataLossError(absl::StrCat(bandit::Sv(what), ": corrupt value"));
  }
  return absl::OkStatus();
}

absl::Status ToStatus(const rocksdb::Status& s) {
  if (s.ok()) return absl::OkStatus();
  if (s.IsNotFound()) return absl::NotFoundError(s.ToString());
  if (s.IsCorruption()) return absl::DataLossError(s.ToString());
  if (s.IsIOError() || s.IsBusy() || s.IsTryAgain()) return absl::UnavailableError(s.ToString());
  return absl::InternalError(s.ToString());
}

rocksdb::Slice S(std::string_view v) { return rocksdb::Slice(v.data(), v.size()); }

// RocksDB's info log (the LOG file in the directory, as RocksDB would write it) with one
// addition: it keeps the first corruption report of the WAL replay at open. RocksDB's status for
// a damaged WAL record says only "checksum mismatch"; its log line names the file:
// "<dir>/000004.log: dropping 1234 bytes; Corruption: checksum mismatch".
class RecoveryLogTap : public rocksdb::Logger {
 public:
  explicit RecoveryLogTap(std::shared_ptr<rocksdb::Logger> base)
      : rocksdb::Logger(base->GetInfoLogLevel()), base_(std::move(base)) {
    // RocksDB's background threads receive this logger through RocksDB's own locks, which
    // ThreadSanitizer cannot see in the uninstrumented library; this release, acquired by
    // base(), makes the construction visible to it (a no-op ordering otherwise).
    constructed_.store(true, std::memory_order_release);
  }
  // Likewise at the end: the last Logv on a RocksDB thread happens before the DB's close returns
  // (RocksDB joins its threads), which TSan sees through the release in Logv.
  ~RecoveryLogTap() override { (void)uses_.load(std::memory_order_acquire); }

  using rocksdb::Logger::Logv;
  void Logv(const char* format, va_list ap) override {
    Logv(rocksdb::InfoLogLevel::INFO_LEVEL, format, ap);
  }
  void Logv(const rocksdb::InfoLogLevel level, const char* format, va_list ap) override {
    if (level >= rocksdb::InfoLogLevel::WARN_LEVEL) {
      char line[1024];
      va_list copy;
      va_copy(copy, ap);
      std::vsnprintf(line, sizeof(line), format, copy);
      va_end(copy);
      if (std::strstr(line, ": dropping ") != nullptr) {
        // Without the "[db/db_impl/db_impl_open.cc:982] " source-location prefix.
        const char* text = line;
        if (const char* end = std::strstr(line, "] "); line[0] == '[' && end != nullptr) {
          text = end + 2;
        }
        absl::MutexLock lock(&mu_);
        if (first_dropped_.empty()) first_dropped_ = text;
      }
    }
    base().Logv(level, format, ap);
    uses_.fetch_add(1, std::memory_order_release);
  }
  void LogHeader(const char* format, va_list ap) override { base().LogHeader(format, ap); }
  void Flush() override { base().Flush(); }
  size_t GetLogFileSize() const override { return base().GetLogFileSize(); }
  void SetInfoLogLevel(const rocksdb::InfoLogLevel level) override {
    rocksdb::Logger::SetInfoLogLevel(level);
    base().SetInfoLogLevel(level);
  }

  std::string first_dropped() const {
    absl::MutexLock lock(&mu_);
    return first_dropped_;
  }

 protected:
  rocksdb::Status CloseImpl() override { return base().Close(); }

 private:
  rocksdb::Logger& base() const {
    (void)constructed_.load(std::memory_order_acquire);
    return *base_;
  }

  const std::shared_ptr<rocksdb::Logger> base_;
  std::atomic<bool> constructed_{false};
  std::atomic<uint64_t> uses_{0};
  mutable absl::Mutex mu_;
  std::string first_dropped_ ABSL_GUARDED_BY(mu_);
};

}  // namespace

const char* StoreFaultName(StoreFault fault) {
  switch (fault) {
    case StoreFault::kWriteFailed:
      return "write_failed";
    case StoreFault::kReadFailed:
      return "read_failed";
    case StoreFault::kCorruption:
      return "corruption";
    case StoreFault::kBackground:
      return "background";
    case StoreFault::kResumed:
      return "resumed";
  }
  return "unknown";
}

// Whether writes are stopped, and RocksDB's background-error hooks. Shared with the DB (its
// listener list), so it lives as long as either.
//
// Why the downgrade: with paranoid_checks (which the corruption checks need) RocksDB 7.8 rates a
// plain I/O error on the write path, in a flush or in a compaction as *fatal*, and DB::Resume
// refuses fatal errors, so one transient EIO would stop writes until a restart. ResumeImpl
// flushes every memtable to new SST files and starts a new WAL, which is exactly what recovering
// from a failed WAL or SST write needs (the damaged file is never written again and becomes
// obsolete), so I/O errors are rated *hard* instead: writes stop, and Resume may clear them.
// ENOSPC is hard already. Corruption stays unrecoverable.
class Store::Health : public rocksdb::EventListener {
 public:
  explicit Health(std::function<void(StoreFault)> on_fault) : on_fault_(std::move(on_fault)) {}

  const char* Name() const override { return "BanditStoreHealth"; }

  // Runs on the failing thread, without the DB mutex.
  void OnBackgroundError(rocksdb::BackgroundErrorReason reason, rocksdb::Status* error) override {
    if (error->ok()) return;
    stopped.store(true);
    // A failed commit is reported by Commit; everything else only here.
    if (reason != rocksdb::BackgroundErrorReason::kWriteCallback) Report(StoreFault::kBackground);
    if (error->IsIOError() && !error->IsIOFenced() &&
        error->severity() > rocksdb::Status::Severity::kHardError) {
      *error = rocksdb::Status(*error, rocksdb::Status::Severity::kHardError);
    }
  }
  // No automatic recovery thread (it retries on RocksDB's own timer, e.g. every 5 s for ENOSPC);
  // the next Commit resumes instead, which also makes recovery testable without waiting.
  void OnErrorRecoveryBegin(rocksdb::BackgroundErrorReason, rocksdb::Status,
                            bool* auto_recovery) override {
    *auto_recovery = false;
  }

  void Report(StoreFault fault) const {
    if (on_fault_) on_fault_(fault);
  }

  std::atomic<bool> stopped{false};  // a failure stopped writes; the next Commit resumes
  absl::Mutex resume_mu;             // one resume at a time

 private:
  const std::function<void(StoreFault)> on_fault_;
};

// The background checksum pass: its thread, its outcome, and the stop flag the destructor sets.
class Store::Verification {
 public:
  ~Verification() { Join(); }
  void Join() {
    {
      absl::MutexLock lock(&mu);
      stop = true;
    }
    // Started (under mu) before stop was set, or never: no start can race with this join.
    if (thread.joinable()) thread.join();
  }

  mutable absl::Mutex mu;
  std::optional<absl::Status> outcome ABSL_GUARDED_BY(mu);
  bool stop ABSL_GUARDED_BY(mu) = false;
  bool started ABSL_GUARDED_BY(mu) = false;
  // Set once the pass found corruption: Commit refuses (the outcome's message).
  std::atomic<bool> corrupt{false};
  rocksdb::Options options;  // to read the files as the DB does (table factory, env)
  std::thread thread;
};

// ---------------------------------------------------------------- Batch

Batch::Batch(Store* store) : store_(store), batch_(std::make_unique<rocksdb::WriteBatch>()) {}
Batch::~Batch() = default;
Batch::Batch(Batch&&) noexcept = default;

size_t Batch::Count() const { return batch_->Count(); }

void Batch::PutModel(const StoredModel& model) {
  batch_->Put(store_->cf(kModels), model.model().spec().name(), Encode(model));
}
void Batch::DeleteModelRow(std::string_view name) { batch_->Delete(store_->cf(kModels), S(name)); }

void Batch::PutArm(uint64_t model_id, std::string_view arm, const bandit::Posterior& posterior) {
  batch_->Put(store_->cf(kArms), ModelKey(model_id, arm), posterior.Encode());
}

void Batch::PutPending(const PendingDecision& p) {
  batch_->Put(store_->cf(kPending), p.event_id(), Encode(p));
  batch_->Put(store_->cf(kDeadlines), DeadlineKey(p.deadline_us(), p.event_id()), "");
}
void Batch::DeletePending(const PendingDecision& p) {
  batch_->Delete(store_->cf(kPending), p.event_id());
  batch_->Delete(store_->cf(kDeadlines), DeadlineKey(p.deadline_us(), p.event_id()));
}
void Batch::PutEvent(uint64_t seq, const LogEvent& event) {
  batch_->Put(store_->cf(kEvents), Be64(seq), Encode(event));
}
void Batch::PutOutcome(std::string_view event_id, const OutcomeRecord& outcome) {
  batch_->Put(store_->cf(kOutcomes), S(event_id), Encode(outcome));
}
void Batch::DeleteOutcome(std::string_view event_id) {
  batch_->Delete(store_->cf(kOutcomes), S(event_id));
}
void Batch::PutDecisionRecord(uint64_t model_id, int64_t finalize_time_us,
                              const DecisionLogRecord& record) {
  batch_->Put(store_->cf(kDecisions), DecisionKey(model_id, finalize_time_us, record.event_id()),
              Encode(record));
}
void Batch::DeleteDecisionRecord(uint64_t model_id, int64_t finalize_time_us,
                                 std::string_view event_id) {
  batch_->Delete(store_->cf(kDecisions), DecisionKey(model_id, finalize_time_us, event_id));
}
void Batch::PutCounters(uint64_t model_id, const ModelCounters& counters) {
  batch_->Put(store_->cf(kCounters), Be64(model_id), Encode(counters));
}
void Batch::PutRegretSlot(uint64_t model_id, RegretPart part, int slot,
                          const bandit::RegretSample& sample) {
  batch_->Put(store_->cf(kRegret), RegretKey(model_id, part, slot), sample.Encode());
}
void Batch::PutGroup(const StoredGroup& group) {
  batch_->Put(store_->cf(kGroups), group.name(), Encode(group));
}
void Batch::DeleteGroup(std::string_view name) { batch_->Delete(store_->cf(kGroups), S(name)); }
void Batch::SetLearnerCursor(uint64_t seq) {
  batch_->Put(store_->cf(kMeta), S(kCursorKey), Be64(seq));
}
void Batch::SetNextModelId(uint64_t id) {
  batch_->Put(store_->cf(kMeta), S(kNextModelIdKey), Be64(id));
}
void Batch::SetReplicaCursor(uint64_t stream_sequence, int64_t log_clock_us) {
  batch_->Put(store_->cf(kMeta), S(kReplicaCursorKey), Be64(stream_sequence));
  batch_->Put(store_->cf(kMeta), S(kReplicaClockKey), Be64(static_cast<uint64_t>(log_clock_us)));
}

namespace {

// meta keys of the replicated log's rows (storage/FORMAT.md).
std::string ReplicaRejectionsKey(uint64_t model_id) {
  std::string key(kReplicaRejectionsPrefix);
  AppendBe64(&key, model_id);
  return key;
}
std::string ReplicaImportChunkKey(std::string_view import_id, uint32_t index) {
  std::string key = absl::StrCat(bandit::Sv(kReplicaImportPrefix), bandit::Sv(import_id), "/");
  AppendBe32(&key, index);
  return key;
}

}  // namespace

void Batch::PutReplicaRejections(uint64_t model_id, const RejectionTotals& totals) {
  std::string value(1, kRejectionsVersion);
  for (int64_t v : {totals.duplicate, totals.unknown, totals.late}) {
    AppendBe64(&value, static_cast<uint64_t>(v));
  }
  batch_->Put(store_->cf(kMeta), ReplicaRejectionsKey(model_id), value);
}
void Batch::PutQuarantined(const QuarantinedEvent& q) {
  std::string key(kQuarantinePrefix);
  AppendBe64(&key, q.seq());
  batch_->Put(store_->cf(kMeta), key, Encode(q));
}
void Batch::PutReplicaImportChunk(const ReplicaImportChunk& chunk) {
  std::string value(1, kValueVersion);
  AppendBe64(&value, chunk.sequence);
  AppendBe32(&value, chunk.count);
  value.append(chunk.data);
  batch_->Put(store_->cf(kMeta), ReplicaImportChunkKey(chunk.import_id, chunk.index), value);
}
void Batch::DeleteReplicaImport(std::string_view import_id, uint32_t count) {
  // Point deletes (see TrimEvents: no range tombstones in a column family read on every call).
  for (uint32_t i = 0; i < count; ++i) {
    batch_->Delete(store_->cf(kMeta), ReplicaImportChunkKey(import_id, i));
  }
}
void Batch::TrimEvents(uint64_t begin, uint64_t end) {
  for (uint64_t seq = begin; seq < end; ++seq) batch_->Delete(store_->cf(kEvents), Be64(seq));
}
void Batch::DeleteModelData(uint64_t model_id) {
  const std::string lo = Be64(model_id), hi = Be64(model_id + 1);
  for (int cf : {kArms, kDecisions, kCounters, kRegret}) {
    batch_->DeleteRange(store_->cf(cf), lo, hi);
  }
  batch_->Delete(store_->cf(kMeta), ReplicaRejectionsKey(model_id));
}

// ---------------------------------------------------------------- Store

Store::Store() = default;

absl::StatusOr<std::unique_ptr<Store>> Store::Open(const StoreOptions& options) {
  if (options.path.empty()) return absl::InvalidArgumentError("data_dir must not be empty");
  auto store = std::unique_ptr<Store>(new Store());
  store->options_ = options;
  store->health_ = std::make_shared<Health>(options.on_fault);

  rocksdb::Options db_options;
  db_options.create_if_missing = true;
  db_options.create_missing_column_families = true;
  db_options.IncreaseParallelism(2);
  db_options.db_write_buffer_size = static_cast<size_t>(options.memtable_budget_bytes);
  if (options.env != nullptr) db_options.env = options.env;
  // Corruption is reported, never skipped (storage/FORMAT.md, "Faults and corruption"): the
  // MANIFEST and every SST footer are checked at open, a failed write stops writes (resumed by
  // Commit) instead of being ignored, and a damaged WAL record fails the open. An incomplete
  // record at the very end of the last WAL (a crash in the middle of a write; never
  // acknowledged) is dropped; kPointInTimeRecovery, the default, would also drop every commit
  // after a damaged record without a word, and kAbsoluteConsistency would refuse to open after
  // a crash that tore the last record.
  db_options.paranoid_checks = true;
  db_options.wal_recovery_mode = rocksdb::WALRecoveryMode::kTolerateCorruptedTailRecords;
  db_options.max_bgerror_resume_count = 0;  // Commit resumes (Health)
  db_options.max_total_wal_size = static_cast<uint64_t>(options.max_total_wal_bytes);
  db_options.listeners.push_back(store->health_);
  std::shared_ptr<rocksdb::Logger> base_log;
  if (rocksdb::Status s = rocksdb::CreateLoggerFromOptions(options.path, db_options, &base_log);
      !s.ok()) {
    return absl::Status(ToStatus(s).code(), absl::StrCat("open ", options.path, ": ", s.ToString()));
  }
  auto log_tap = std::make_shared<RecoveryLogTap>(std::move(base_log));
  db_options.info_log = log_tap;

  rocksdb::ColumnFamilyOptions cf_options;
  rocksdb::BlockBasedTableOptions table;
  table.block_cache = rocksdb::NewLRUCache(static_cast<size_t>(options.block_cache_bytes));
  cf_options.table_factory.reset(rocksdb::NewBlockBasedTableFactory(table));

  // Arms are read by point lookups of random keys (Choose's candidates, most of them misses of
  // the arm cache on a large catalogue): a whole-key Bloom filter per file (10 bits per key,
  // ~1% false positives; ~1.2 MB per million arms, held with the table readers) spares the
  // lookup an index seek and a data block read in every level that does not hold the key, and
  // one on the memtables spares their skip lists; the hash index inside each data block
  // replaces the binary search there. Filters change no stored value: older directories
  // open as they are and files written before get no filter until compacted.
  rocksdb::ColumnFamilyOptions arm_cf_options = cf_options;
  rocksdb::BlockBasedTableOptions arm_table = table;
  arm_table.filter_policy.reset(rocksdb::NewBloomFilterPolicy(10));
  arm_table.data_block_index_type = rocksdb::BlockBasedTableOptions::kDataBlockBinaryAndHash;
  arm_cf_options.table_factory.reset(rocksdb::NewBlockBasedTableFactory(arm_table));
  arm_cf_options.memtable_whole_key_filtering = true;
  arm_cf_options.memtable_prefix_bloom_size_ratio = 0.02;

  std::vector<rocksdb::ColumnFamilyDescriptor> cfs;
  for (int i = 0; i < kNumCf; ++i) {
    cfs.emplace_back(kCfNames[i], i == kArms ? arm_cf_options : cf_options);
  }
  rocksdb::DB* db = nullptr;
  rocksdb::Status s = rocksdb::DB::Open(rocksdb::DBOptions(db_options), options.path, cfs,
                                        &store->handles_, &db);
  if (s.ok()) {
    store->db_.reset(db);
    // ReadOptions verify checksums by default; this reads every block once.
    if (options.verify_checksums_on_open) s = db->VerifyChecksum();
  }
  if (s.ok() && !options.verify_checksums_on_open && options.verify_checksums_in_background) {
    store->verification_ = std::make_unique<Verification>();
    store->verification_->options = rocksdb::Options(db_options, cf_options);
  }
  if (!s.ok()) {
    const absl::Status mapped = store->Check(s, StoreFault::kReadFailed);
    std::string where;
    if (s.IsCorruption()) {
      if (std::string wal = log_tap->first_dropped(); !wal.empty()) {
        where = absl::StrCat(" (WAL replay: ", wal, ")");
      }
    }
    return absl::Status(mapped.code(),
                        absl::StrCat("open ", options.path, ": ", s.ToString(), where));
  }
  return store;
}

Store::~Store() {
  if (verification_ != nullptr) verification_->Join();  // stops after the file it is reading
  if (db_ && options_.flush_on_close && !health_->stopped.load()) {
    // Memtables to SST files, so the next open replays no WAL; on failure the WAL still holds
    // every commit and the next open replays it.
    rocksdb::FlushOptions fo;
    fo.wait = true;
    db_->Flush(fo, handles_).PermitUncheckedError();
  }
  for (auto* h : handles_) {
    if (db_) db_->DestroyColumnFamilyHandle(h);
  }
  if (db_) db_->Close().PermitUncheckedError();
}

absl::Status Store::Check(const rocksdb::Status& s, StoreFault io_kind) const {
  if (s.ok() || s.IsNotFound()) return ToStatus(s);
  health_->Report(s.IsCorruption() ? StoreFault::kCorruption : io_kind);
  return ToStatus(s);
}

absl::Status Store::Corrupt(absl::Status s) const {
  if (absl::IsDataLoss(s)) health_->Report(StoreFault::kCorruption);
  return s;
}

bool Store::writes_stopped() const { return health_->stopped.load(); }

void Store::VerifyFiles(std::vector<std::pair<std::string, uint64_t>> files) {
  Verification& v = *verification_;
  absl::Status result;
  rocksdb::ReadOptions ro;
  ro.fill_cache = false;  // one pass over everything: keep the block cache for serving
  for (const auto& [path, largest_seqno] : files) {
    {
      absl::MutexLock lock(&v.mu);
      if (v.stop) return;  // closing: no outcome
    }
    rocksdb::Status s =
        rocksdb::VerifySstFileChecksum(v.options, rocksdb::EnvOptions(), ro, path, largest_seqno);
    if (s.ok()) continue;
    // Deleted by a compaction since open: its keys were read (and checked) into newer files.
    if (!s.IsCorruption() && v.options.env->FileExists(path).IsNotFound()) continue;
    const absl::Status mapped = Check(s, StoreFault::kReadFailed);
    result = absl::Status(mapped.code(), absl::StrCat("background checksum verification of ",
                                                      path, ": ", s.ToString()));
    break;
  }
  const bool corrupt = absl::IsDataLoss(result);
  if (corrupt) {
    result = absl::DataLossError(
        absl::StrCat(result.message(), "; writes are refused: restore the data directory"));
  }
  absl::MutexLock lock(&v.mu);
  v.outcome = result;
  // After the outcome: a Commit that sees the flag finds the status to return.
  if (corrupt) v.corrupt.store(true);
}

void Store::StartVerification() {
  if (verification_ == nullptr) return;
  Verification& v = *verification_;
  absl::MutexLock lock(&v.mu);
  if (v.started || v.stop) return;
  v.started = true;
  // The files live now; those compaction writes later are written from blocks it has read,
  // and so checked, and files it deletes meanwhile are skipped.
  std::vector<rocksdb::LiveFileMetaData> live;
  db_->GetLiveFilesMetaData(&live);
  std::vector<std::pair<std::string, uint64_t>> files;
  for (const rocksdb::LiveFileMetaData& f : live) {
    files.emplace_back(f.db_path + f.name, f.largest_seqno);
  }
  v.thread = std::thread(
      [this, files = std::move(files)]() mutable { VerifyFiles(std::move(files)); });
}

std::optional<absl::Status> Store::WaitForVerification(absl::Duration timeout) const {
  if (verification_ == nullptr) return absl::OkStatus();
  Verification& v = *verification_;
  absl::MutexLock lock(&v.mu);
  v.mu.AwaitWithTimeout(
      absl::Condition(+[](std::optional<absl::Status>* o) { return o->has_value(); }, &v.outcome),
      timeout);
  return v.outcome;
}

absl::Status Store::ResumeWrites() {
  if (!health_->resume_mu.TryLock()) {
    health_->Report(StoreFault::kWriteFailed);
    return absl::UnavailableError("storage writes are being resumed after a failure; retry");
  }
  absl::Status result;
  if (health_->stopped.load()) {
    const rocksdb::Status s = db_->Resume();
    if (s.ok()) {
      health_->stopped.store(false);
      health_->Report(StoreFault::kResumed);
    } else {
      result = Check(s, StoreFault::kWriteFailed);
      result = absl::Status(result.code(),
                            absl::StrCat("storage writes are stopped by an earlier failure and "
                                         "could not be resumed: ",
                                         result.message()));
    }
  }
  health_->resume_mu.Unlock();
  return result;
}
Batch Store::NewBatch() { return Batch(this); }

absl::Status Store::Commit(Batch& batch) {
  if (verification_ != nullptr && verification_->corrupt.load()) {
    health_->Report(StoreFault::kCorruption);
    return *WaitForVerification(absl::ZeroDuration());  // the DATA_LOSS naming the file
  }
  if (health_->stopped.load()) {
    if (absl::Status s = ResumeWrites(); !s.ok()) return s;
  }
  rocksdb::WriteOptions wo;
  wo.sync = options_.sync_writes;
  const rocksdb::Status s = db_->Write(wo, batch.batch_.get());
  // Any failure may have stopped writes (RocksDB sets its background error on the failing write);
  // the next Commit resumes, and DB::Resume is a no-op when nothing is stopped.
  if (!s.ok() && !s.IsBusy() && !s.IsTryAgain()) health_->stopped.store(true);
  return Check(s, StoreFault::kWriteFailed);
}

absl::StatusOr<std::vector<StoredModel>> Store::ListModels() {
  std::vector<StoredModel> out;
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(rocksdb::ReadOptions(), cf(kModels)));
  for (it->SeekToFirst(); it->Valid(); it->Next()) {
    StoredModel m;
    if (auto s = Decode(it->value().ToStringView(), &m, "model"); !s.ok()) return Corrupt(s);
    out.push_back(std::move(m));
  }
  if (auto s = Check(it->status(), StoreFault::kReadFailed); !s.ok()) return s;
  return out;
}

absl::StatusOr<std::vector<StoredGroup>> Store::ListGroups() {
  std::vector<StoredGroup> out;
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(rocksdb::ReadOptions(), cf(kGroups)));
  for (it->SeekToFirst(); it->Valid(); it->Next()) {
    StoredGroup g;
    if (auto s = Decode(it->value().ToStringView(), &g, "group"); !s.ok()) return Corrupt(s);
    out.push_back(std::move(g));
  }
  if (auto s = Check(it->status(), StoreFault::kReadFailed); !s.ok()) return s;
  return out;
}

template <typename T>
absl::StatusOr<std::optional<T>> Store::GetProto(int cf_index, std::string_view key,
                                                 std::string_view what) {
  std::string value;
  rocksdb::Status s = db_->Get(rocksdb::ReadOptions(), cf(cf_index), S(key), &value);
  if (s.IsNotFound()) return std::optional<T>();
  if (!s.ok()) return Check(s, StoreFault::kReadFailed);
  T m;
  if (auto st = Decode(value, &m, what); !st.ok()) return Corrupt(st);
  return std::optional<T>(std::move(m));
}

absl::StatusOr<std::optional<StoredModel>> Store::GetModel(std::string_view name) {
  return GetProto<StoredModel>(kModels, name, "model");
}

absl::StatusOr<std::optional<bandit::Posterior>> Store::GetArm(uint64_t model_id,
                                                               std::string_view arm) {
  std::string value;
  rocksdb::Status s = db_->Get(rocksdb::ReadOptions(), cf(kArms), ModelKey(model_id, arm), &value);
  if (s.IsNotFound()) return std::optional<bandit::Posterior>();
  if (!s.ok()) return Check(s, StoreFault::kReadFailed);
  absl::StatusOr<bandit::Posterior> p = bandit::Posterior::Decode(value);
  if (!p.ok()) return Corrupt(absl::DataLossError(p.status().message()));
  return std::optional<bandit::Posterior>(*std::move(p));
}

absl::Status Store::GetArms(uint64_t model_id, absl::Span<const std::string_view> arms,
                            std::vector<std::optional<bandit::Posterior>>* out) {
  // Per-thread buffers: a Choose's misses cost no allocation here beyond the decoded values.
  thread_local std::vector<std::string> keys;
  thread_local std::vector<rocksdb::Slice> slices;
  thread_local std::vector<rocksdb::PinnableSlice> values;
  thread_local std::vector<rocksdb::Status> statuses;
  const size_t n = arms.size();
  if (keys.size() < n) keys.resize(n);
  slices.resize(n);
  if (values.size() < n) values.resize(n);
  statuses.resize(n);
  for (size_t i = 0; i < n; ++i) {
    keys[i].clear();
    AppendBe64(&keys[i], model_id);
    keys[i].append(arms[i].data(), arms[i].size());
    slices[i] = S(keys[i]);
  }
  db_->MultiGet(rocksdb::ReadOptions(), cf(kArms), n, slices.data(), values.data(),
                statuses.data());
  out->clear();
  out->resize(n);
  absl::Status result;
  for (size_t i = 0; i < n; ++i) {
    if (result.ok()) {
      if (statuses[i].ok()) {
        absl::StatusOr<bandit::Posterior> p = bandit::Posterior::Decode(values[i].ToStringView());
        if (p.ok()) {
          (*out)[i] = *std::move(p);
        } else {
          result = Corrupt(absl::DataLossError(p.status().message()));
        }
      } else if (!statuses[i].IsNotFound()) {
        result = Check(statuses[i], StoreFault::kReadFailed);
      }
    }
    values[i].Reset();  // releases the pinned block
  }
  return result;
}

absl::StatusOr<int64_t> Store::CountArms(uint64_t model_id) {
  const std::string lo = Be64(model_id), hi = Be64(model_id + 1);
  rocksdb::ReadOptions ro;
  rocksdb::Slice upper(hi);
  ro.iterate_upper_bound = &upper;
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(ro, cf(kArms)));
  int64_t n = 0;
  for (it->Seek(lo); it->Valid(); it->Next()) ++n;
  if (auto s = Check(it->status(), StoreFault::kReadFailed); !s.ok()) return s;
  return n;
}

absl::StatusOr<std::optional<PendingDecision>> Store::GetPending(std::string_view event_id) {
  return GetProto<PendingDecision>(kPending, event_id, "pending decision");
}

absl::StatusOr<std::optional<DecisionLogRecord>> Store::GetDecisionRecord(
    uint64_t model_id, int64_t finalize_time_us, std::string_view event_id) {
  return GetProto<DecisionLogRecord>(kDecisions,
                                     DecisionKey(model_id, finalize_time_us, event_id),
                                     "decision record");
}

absl::StatusOr<std::optional<OutcomeRecord>> Store::GetOutcome(std::string_view event_id) {
  return GetProto<OutcomeRecord>(kOutcomes, event_id, "outcome");
}

absl::StatusOr<ModelCounters> Store::GetCounters(uint64_t model_id) {
  auto c = GetProto<ModelCounters>(kCounters, Be64(model_id), "counters");
  if (!c.ok()) return c.status();
  return c->has_value() ? **c : ModelCounters();
}

absl::StatusOr<uint64_t> Store::GetU64(std::string_view key, uint64_t fallback) {
  std::string value;
  rocksdb::Status s = db_->Get(rocksdb::ReadOptions(), cf(kMeta), S(key), &value);
  if (s.IsNotFound()) return fallback;
  if (!s.ok()) return Check(s, StoreFault::kReadFailed);
  if (value.size() != 8) return Corrupt(absl::DataLossError(absl::StrCat("meta ", bandit::Sv(key), ": bad size")));
  return ReadBe64(value);
}

absl::StatusOr<uint64_t> Store::GetLearnerCursor() {
  return GetU64(kCursorKey, 0);
}
absl::StatusOr<uint64_t> Store::GetNextModelId() {
  return GetU64(kNextModelIdKey, 1);
}
absl::StatusOr<Store::ReplicaCursor> Store::GetReplicaCursor() {
  absl::StatusOr<uint64_t> seq = GetU64(kReplicaCursorKey, 0);
  if (!seq.ok()) return seq.status();
  absl::StatusOr<uint64_t> clock = GetU64(kReplicaClockKey, 0);
  if (!clock.ok()) return clock.status();
  return ReplicaCursor{*seq, static_cast<int64_t>(*clock)};
}

absl::StatusOr<std::optional<Batch::RejectionTotals>> Store::GetReplicaRejections(
    uint64_t model_id) {
  std::string value;
  rocksdb::Status s =
      db_->Get(rocksdb::ReadOptions(), cf(kMeta), ReplicaRejectionsKey(model_id), &value);
  if (s.IsNotFound()) return std::optional<Batch::RejectionTotals>();
  if (!s.ok()) return Check(s, StoreFault::kReadFailed);
  if (value.size() != 25 || value[0] != kRejectionsVersion) {
    return Corrupt(absl::DataLossError(
        absl::StrCat("meta replica_rejections of model ", model_id, ": bad size or version")));
  }
  const std::string_view v(value);
  return std::optional<Batch::RejectionTotals>(Batch::RejectionTotals{
      static_cast<int64_t>(ReadBe64(v.substr(1))), static_cast<int64_t>(ReadBe64(v.substr(9))),
      static_cast<int64_t>(ReadBe64(v.substr(17)))});
}

absl::StatusOr<int> Store::ScanEvents(uint64_t from, int limit,
                                      const std::function<bool(uint64_t, const LogEvent&)>& fn) {
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(rocksdb::ReadOptions(), cf(kEvents)));
  int n = 0;
  for (it->Seek(Be64(from)); it->Valid() && n < limit; it->Next()) {
    LogEvent e;
    if (auto s = Decode(it->value().ToStringView(), &e, "event"); !s.ok()) return Corrupt(s);
    ++n;
    if (!fn(ReadBe64(it->key().ToStringView()), e)) break;
  }
  if (auto s = Check(it->status(), StoreFault::kReadFailed); !s.ok()) return s;
  return n;
}

absl::StatusOr<uint64_t> Store::EndOfEvents() {
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(rocksdb::ReadOptions(), cf(kEvents)));
  it->SeekToLast();
  if (!it->Valid()) {
    if (auto s = Check(it->status(), StoreFault::kReadFailed); !s.ok()) return s;
    return uint64_t{0};
  }
  return ReadBe64(it->key().ToStringView()) + 1;
}

absl::StatusOr<int> Store::ScanDeadlines(
    int64_t before_us, int limit, const std::function<bool(int64_t, std::string_view)>& fn) {
  const std::string upper_key = Be64(TimeKey(before_us));
  rocksdb::ReadOptions ro;
  rocksdb::Slice upper(upper_key);
  ro.iterate_upper_bound = &upper;
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(ro, cf(kDeadlines)));
  int n = 0;
  for (it->SeekToFirst(); it->Valid() && n < limit; it->Next()) {
    std::string_view k = it->key().ToStringView();
    if (k.size() < 8) return Corrupt(absl::DataLossError("deadline key too short"));
    ++n;
    const int64_t us = static_cast<int64_t>(ReadBe64(k) ^ (1ULL << 63));
    if (!fn(us, k.substr(8))) break;
  }
  if (auto s = Check(it->status(), StoreFault::kReadFailed); !s.ok()) return s;
  return n;
}

absl::Status Store::ScanPending(const std::function<bool(const PendingDecision&)>& fn) {
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(rocksdb::ReadOptions(), cf(kPending)));
  for (it->SeekToFirst(); it->Valid(); it->Next()) {
    PendingDecision p;
    if (auto s = Decode(it->value().ToStringView(), &p, "pending decision"); !s.ok()) return Corrupt(s);
    if (!fn(p)) break;
  }
  return Check(it->status(), StoreFault::kReadFailed);
}

absl::Status Store::ScanQuarantined(const std::function<bool(const QuarantinedEvent&)>& fn) {
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(rocksdb::ReadOptions(), cf(kMeta)));
  for (it->Seek(S(kQuarantinePrefix));
       it->Valid() && it->key().starts_with(S(kQuarantinePrefix)); it->Next()) {
    QuarantinedEvent q;
    if (auto s = Decode(it->value().ToStringView(), &q, "quarantined event"); !s.ok()) return Corrupt(s);
    if (!fn(q)) break;
  }
  return Check(it->status(), StoreFault::kReadFailed);
}

absl::Status Store::ScanReplicaImportChunks(
    const std::function<bool(const ReplicaImportChunk&)>& fn) {
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(rocksdb::ReadOptions(), cf(kMeta)));
  for (it->Seek(S(kReplicaImportPrefix));
       it->Valid() && it->key().starts_with(S(kReplicaImportPrefix)); it->Next()) {
    std::string_view key = it->key().ToStringView().substr(kReplicaImportPrefix.size());
    std::string_view value = it->value().ToStringView();
    const size_t slash = key.rfind('/');
    if (slash == std::string_view::npos || key.size() - slash != 5 || value.size() < 13 ||
        value[0] != kValueVersion) {
      return Corrupt(absl::DataLossError("replica import chunk: corrupt row"));
    }
    ReplicaImportChunk c;
    c.import_id = std::string(key.substr(0, slash));
    c.index = ReadBe32(key.substr(slash + 1));
    c.sequence = ReadBe64(value.substr(1));
    c.count = ReadBe32(value.substr(9));
    c.data = std::string(value.substr(13));
    if (!fn(c)) break;
  }
  return Check(it->status(), StoreFault::kReadFailed);
}

absl::Status Store::ScanDecisions(
    uint64_t model_id, int64_t start_us, int64_t end_us,
    const std::function<bool(const DecisionLogRecord&)>& fn) {
  std::string lo = Be64(model_id), hi = Be64(model_id);
  AppendBe64(&lo, TimeKey(start_us));
  AppendBe64(&hi, TimeKey(end_us));
  rocksdb::ReadOptions ro;
  rocksdb::Slice upper(hi);
  ro.iterate_upper_bound = &upper;
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(ro, cf(kDecisions)));
  for (it->Seek(lo); it->Valid(); it->Next()) {
    DecisionLogRecord r;
    if (auto s = Decode(it->value().ToStringView(), &r, "decision record"); !s.ok()) return Corrupt(s);
    if (!fn(r)) break;
  }
  return Check(it->status(), StoreFault::kReadFailed);
}

absl::Status Store::ScanRegretSlots(uint64_t model_id, RegretPart part,
                                    const std::function<bool(int, bandit::RegretSample)>& fn) {
  std::string lo = Be64(model_id);
  lo.push_back(static_cast<char>(part));
  std::string hi = Be64(model_id);
  hi.push_back(static_cast<char>(static_cast<uint8_t>(part) + 1));
  rocksdb::ReadOptions ro;
  rocksdb::Slice upper(hi);
  ro.iterate_upper_bound = &upper;
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(ro, cf(kRegret)));
  for (it->Seek(lo); it->Valid(); it->Next()) {
    std::string_view k = it->key().ToStringView();
    if (k.size() != 13) return Corrupt(absl::DataLossError("regret key has the wrong size"));
    absl::StatusOr<bandit::RegretSample> sample =
        bandit::RegretSample::Decode(it->value().ToStringView());
    if (!sample.ok()) return Corrupt(absl::DataLossError(sample.status().message()));
    if (!fn(static_cast<int>(ReadBe32(k.substr(9))), *std::move(sample))) break;
  }
  return Check(it->status(), StoreFault::kReadFailed);
}

absl::Status Store::ScanArms(uint64_t model_id,
                             const std::function<bool(std::string_view, bandit::Posterior)>& fn) {
  const std::string lo = Be64(model_id), hi = Be64(model_id + 1);
  rocksdb::ReadOptions ro;
  rocksdb::Slice upper(hi);
  ro.iterate_upper_bound = &upper;
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(ro, cf(kArms)));
  for (it->Seek(lo); it->Valid(); it->Next()) {
    absl::StatusOr<bandit::Posterior> p = bandit::Posterior::Decode(it->value().ToStringView());
    if (!p.ok()) return Corrupt(absl::DataLossError(p.status().message()));
    if (!fn(it->key().ToStringView().substr(8), *std::move(p))) break;
  }
  return Check(it->status(), StoreFault::kReadFailed);
}

absl::StatusOr<CheckpointInfo> Store::CreateCheckpoint(const std::string& directory) {
  namespace fs = std::filesystem;
  const fs::path dir(directory);
  if (directory.empty() || !dir.is_absolute()) {
    return absl::InvalidArgumentError(
        absl::StrCat("checkpoint directory \"", directory, "\" must be an absolute path"));
  }
  std::error_code ec;
  // RocksDB writes "<dir>.tmp" and renames it; either existing would make it fail late.
  for (const fs::path& p : {dir, fs::path(directory + ".tmp")}) {
    if (fs::symlink_status(p, ec).type() != fs::file_type::not_found) {
      return absl::AlreadyExistsError(absl::StrCat("checkpoint directory ", p.string(),
                                                   " already exists"));
    }
  }
  if (!fs::is_directory(dir.parent_path(), ec)) {
    return absl::NotFoundError(absl::StrCat("checkpoint directory ", directory,
                                            ": parent directory does not exist"));
  }
  if (verification_ != nullptr && verification_->corrupt.load()) {
    // A backup must not carry the damage on.
    return *WaitForVerification(absl::ZeroDuration());
  }
  absl::StatusOr<uint64_t> before = GetLearnerCursor();
  if (!before.ok()) return before.status();

  rocksdb::Checkpoint* raw = nullptr;
  rocksdb::Status s = rocksdb::Checkpoint::Create(db_.get(), &raw);
  std::unique_ptr<rocksdb::Checkpoint> checkpoint(raw);
  // log_size_for_flush = 0: flush always, so the copy replays (almost) no WAL when opened.
  if (s.ok()) s = checkpoint->CreateCheckpoint(directory, /*log_size_for_flush=*/0);
  if (!s.ok()) {
    const absl::Status mapped = Check(s, StoreFault::kWriteFailed);
    return absl::Status(mapped.code(),
                        absl::StrCat("checkpoint to ", directory, ": ", s.ToString()));
  }
  absl::StatusOr<uint64_t> after = GetLearnerCursor();
  if (!after.ok() || *after != *before) {
    fs::remove_all(dir, ec);
    if (!after.ok()) return after.status();
    return absl::AbortedError(absl::StrCat("checkpoint to ", directory,
                                           ": the learner cursor moved during the checkpoint (",
                                           *before, " -> ", *after, "); removed it"));
  }
  CheckpointInfo info;
  info.directory = directory;
  info.learner_cursor = *before;
  for (fs::directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
    if (!it->is_regular_file(ec)) continue;
    const uintmax_t size = it->file_size(ec);
    if (ec) break;
    info.size_bytes += static_cast<int64_t>(size);
    ++info.files;
  }
  if (ec) {
    return absl::UnavailableError(absl::StrCat("checkpoint to ", directory,
                                               ": written, but listing it failed: ", ec.message()));
  }
  return info;
}

StoreStats Store::Stats() const {
  StoreStats st;
  auto sum = [&](const std::string& property) -> int64_t {
    uint64_t v = 0;
    return db_->GetAggregatedIntProperty(property, &v) ? static_cast<int64_t>(v) : 0;
  };
  st.live_data_bytes = sum(rocksdb::DB::Properties::kEstimateLiveDataSize);
  st.sst_files_bytes = sum(rocksdb::DB::Properties::kTotalSstFilesSize);
  st.memtable_bytes = sum(rocksdb::DB::Properties::kCurSizeAllMemTables);
  st.pending_compaction_bytes = sum(rocksdb::DB::Properties::kEstimatePendingCompactionBytes);
  uint64_t v = 0;
  st.writes_stopped = db_->GetIntProperty(rocksdb::DB::Properties::kIsWriteStopped, &v) && v != 0;
  if (db_->GetIntProperty(rocksdb::DB::Properties::kActualDelayedWriteRate, &v)) {
    st.delayed_write_rate = static_cast<int64_t>(v);
  }
  // Stall counts exist only in the per-family map property.
  for (rocksdb::ColumnFamilyHandle* h : handles_) {
    std::map<std::string, std::string> stats;
    if (!db_->GetMapProperty(h, rocksdb::DB::Properties::kCFStats, &stats)) continue;
    auto add = [&](const char* key, int64_t* out) {
      auto it = stats.find(key);
      if (it != stats.end()) *out += std::strtoll(it->second.c_str(), nullptr, 10);
    };
    add("io_stalls.total_stop", &st.write_stops);
    add("io_stalls.total_slowdown", &st.write_slowdowns);
  }
  return st;
}

}  // namespace storage
