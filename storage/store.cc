#include "storage/store.h"

#include <rocksdb/db.h>
#include <rocksdb/options.h>
#include <rocksdb/slice.h>
#include <rocksdb/table.h>
#include <rocksdb/cache.h>
#include <rocksdb/write_batch.h>

#include "absl/strings/str_cat.h"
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
  kNumCf
};
const char* const kCfNames[kNumCf] = {"default",  "models",   "arms",      "pending",
                                      "deadlines", "events",  "outcomes",  "decisions",
                                      "counters", "regret",   "meta"};

constexpr char kValueVersion = 1;
constexpr std::string_view kCursorKey = "learner_cursor";
constexpr std::string_view kNextModelIdKey = "next_model_id";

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

}  // namespace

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
void Batch::SetLearnerCursor(uint64_t seq) {
  batch_->Put(store_->cf(kMeta), S(kCursorKey), Be64(seq));
}
void Batch::SetNextModelId(uint64_t id) {
  batch_->Put(store_->cf(kMeta), S(kNextModelIdKey), Be64(id));
}
void Batch::TrimEvents(uint64_t begin, uint64_t end) {
  for (uint64_t seq = begin; seq < end; ++seq) batch_->Delete(store_->cf(kEvents), Be64(seq));
}
void Batch::DeleteModelData(uint64_t model_id) {
  const std::string lo = Be64(model_id), hi = Be64(model_id + 1);
  for (int cf : {kArms, kDecisions, kCounters, kRegret}) {
    batch_->DeleteRange(store_->cf(cf), lo, hi);
  }
}

// ---------------------------------------------------------------- Store

absl::StatusOr<std::unique_ptr<Store>> Store::Open(const StoreOptions& options) {
  if (options.path.empty()) return absl::InvalidArgumentError("data_dir must not be empty");
  rocksdb::Options db_options;
  db_options.create_if_missing = true;
  db_options.create_missing_column_families = true;
  db_options.IncreaseParallelism(2);
  db_options.db_write_buffer_size = static_cast<size_t>(options.memtable_budget_bytes);
  if (options.env != nullptr) db_options.env = options.env;
  rocksdb::ColumnFamilyOptions cf_options;
  rocksdb::BlockBasedTableOptions table;
  table.block_cache = rocksdb::NewLRUCache(static_cast<size_t>(options.block_cache_bytes));
  cf_options.table_factory.reset(rocksdb::NewBlockBasedTableFactory(table));

  std::vector<rocksdb::ColumnFamilyDescriptor> cfs;
  for (const char* name : kCfNames) cfs.emplace_back(name, cf_options);
  auto store = std::unique_ptr<Store>(new Store());
  store->options_ = options;
  rocksdb::DB* db = nullptr;
  rocksdb::Status s = rocksdb::DB::Open(rocksdb::DBOptions(db_options), options.path, cfs,
                                        &store->handles_, &db);
  if (!s.ok()) {
    const absl::Status mapped = ToStatus(s);
    return absl::Status(mapped.code(), absl::StrCat("open ", options.path, ": ", s.ToString()));
  }
  store->db_.reset(db);
  return store;
}

Store::~Store() {
  for (auto* h : handles_) db_->DestroyColumnFamilyHandle(h);
  if (db_) db_->Close().PermitUncheckedError();
}

Batch Store::NewBatch() { return Batch(this); }

absl::Status Store::Commit(Batch& batch) {
  rocksdb::WriteOptions wo;
  wo.sync = options_.sync_writes;
  return ToStatus(db_->Write(wo, batch.batch_.get()));
}

absl::StatusOr<std::vector<StoredModel>> Store::ListModels() {
  std::vector<StoredModel> out;
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(rocksdb::ReadOptions(), cf(kModels)));
  for (it->SeekToFirst(); it->Valid(); it->Next()) {
    StoredModel m;
    if (auto s = Decode(it->value().ToStringView(), &m, "model"); !s.ok()) return s;
    out.push_back(std::move(m));
  }
  if (auto s = ToStatus(it->status()); !s.ok()) return s;
  return out;
}

namespace {
template <typename T>
absl::StatusOr<std::optional<T>> GetProto(rocksdb::DB* db, rocksdb::ColumnFamilyHandle* cf,
                                          std::string_view key, std::string_view what) {
  std::string value;
  rocksdb::Status s = db->Get(rocksdb::ReadOptions(), cf, S(key), &value);
  if (s.IsNotFound()) return std::optional<T>();
  if (!s.ok()) return ToStatus(s);
  T m;
  if (auto st = Decode(value, &m, what); !st.ok()) return st;
  return std::optional<T>(std::move(m));
}
}  // namespace

absl::StatusOr<std::optional<StoredModel>> Store::GetModel(std::string_view name) {
  return GetProto<StoredModel>(db_.get(), cf(kModels), name, "model");
}

absl::StatusOr<std::optional<bandit::Posterior>> Store::GetArm(uint64_t model_id,
                                                               std::string_view arm) {
  std::string value;
  rocksdb::Status s = db_->Get(rocksdb::ReadOptions(), cf(kArms), ModelKey(model_id, arm), &value);
  if (s.IsNotFound()) return std::optional<bandit::Posterior>();
  if (!s.ok()) return ToStatus(s);
  absl::StatusOr<bandit::Posterior> p = bandit::Posterior::Decode(value);
  if (!p.ok()) return absl::DataLossError(p.status().message());
  return std::optional<bandit::Posterior>(*std::move(p));
}

absl::StatusOr<int64_t> Store::CountArms(uint64_t model_id) {
  const std::string lo = Be64(model_id), hi = Be64(model_id + 1);
  rocksdb::ReadOptions ro;
  rocksdb::Slice upper(hi);
  ro.iterate_upper_bound = &upper;
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(ro, cf(kArms)));
  int64_t n = 0;
  for (it->Seek(lo); it->Valid(); it->Next()) ++n;
  if (auto s = ToStatus(it->status()); !s.ok()) return s;
  return n;
}

absl::StatusOr<std::optional<PendingDecision>> Store::GetPending(std::string_view event_id) {
  return GetProto<PendingDecision>(db_.get(), cf(kPending), event_id, "pending decision");
}

absl::StatusOr<std::optional<DecisionLogRecord>> Store::GetDecisionRecord(
    uint64_t model_id, int64_t finalize_time_us, std::string_view event_id) {
  return GetProto<DecisionLogRecord>(db_.get(), cf(kDecisions),
                                     DecisionKey(model_id, finalize_time_us, event_id),
                                     "decision record");
}

absl::StatusOr<std::optional<OutcomeRecord>> Store::GetOutcome(std::string_view event_id) {
  return GetProto<OutcomeRecord>(db_.get(), cf(kOutcomes), event_id, "outcome");
}

absl::StatusOr<ModelCounters> Store::GetCounters(uint64_t model_id) {
  auto c = GetProto<ModelCounters>(db_.get(), cf(kCounters), Be64(model_id), "counters");
  if (!c.ok()) return c.status();
  return c->has_value() ? **c : ModelCounters();
}

namespace {
absl::StatusOr<uint64_t> GetU64(rocksdb::DB* db, rocksdb::ColumnFamilyHandle* cf,
                                std::string_view key, uint64_t fallback) {
  std::string value;
  rocksdb::Status s = db->Get(rocksdb::ReadOptions(), cf, S(key), &value);
  if (s.IsNotFound()) return fallback;
  if (!s.ok()) return ToStatus(s);
  if (value.size() != 8) return absl::DataLossError(absl::StrCat("meta ", bandit::Sv(key), ": bad size"));
  return ReadBe64(value);
}
}  // namespace

absl::StatusOr<uint64_t> Store::GetLearnerCursor() {
  return GetU64(db_.get(), cf(kMeta), kCursorKey, 0);
}
absl::StatusOr<uint64_t> Store::GetNextModelId() {
  return GetU64(db_.get(), cf(kMeta), kNextModelIdKey, 1);
}

absl::StatusOr<int> Store::ScanEvents(uint64_t from, int limit,
                                      const std::function<bool(uint64_t, const LogEvent&)>& fn) {
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(rocksdb::ReadOptions(), cf(kEvents)));
  int n = 0;
  for (it->Seek(Be64(from)); it->Valid() && n < limit; it->Next()) {
    LogEvent e;
    if (auto s = Decode(it->value().ToStringView(), &e, "event"); !s.ok()) return s;
    ++n;
    if (!fn(ReadBe64(it->key().ToStringView()), e)) break;
  }
  if (auto s = ToStatus(it->status()); !s.ok()) return s;
  return n;
}

absl::StatusOr<uint64_t> Store::EndOfEvents() {
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(rocksdb::ReadOptions(), cf(kEvents)));
  it->SeekToLast();
  if (!it->Valid()) {
    if (auto s = ToStatus(it->status()); !s.ok()) return s;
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
    if (k.size() < 8) return absl::DataLossError("deadline key too short");
    ++n;
    const int64_t us = static_cast<int64_t>(ReadBe64(k) ^ (1ULL << 63));
    if (!fn(us, k.substr(8))) break;
  }
  if (auto s = ToStatus(it->status()); !s.ok()) return s;
  return n;
}

absl::Status Store::ScanPending(const std::function<bool(const PendingDecision&)>& fn) {
  std::unique_ptr<rocksdb::Iterator> it(db_->NewIterator(rocksdb::ReadOptions(), cf(kPending)));
  for (it->SeekToFirst(); it->Valid(); it->Next()) {
    PendingDecision p;
    if (auto s = Decode(it->value().ToStringView(), &p, "pending decision"); !s.ok()) return s;
    if (!fn(p)) break;
  }
  return ToStatus(it->status());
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
    if (auto s = Decode(it->value().ToStringView(), &r, "decision record"); !s.ok()) return s;
    if (!fn(r)) break;
  }
  return ToStatus(it->status());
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
    if (k.size() != 13) return absl::DataLossError("regret key has the wrong size");
    absl::StatusOr<bandit::RegretSample> sample =
        bandit::RegretSample::Decode(it->value().ToStringView());
    if (!sample.ok()) return absl::DataLossError(sample.status().message());
    if (!fn(static_cast<int>(ReadBe32(k.substr(9))), *std::move(sample))) break;
  }
  return ToStatus(it->status());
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
    if (!p.ok()) return absl::DataLossError(p.status().message());
    if (!fn(it->key().ToStringView().substr(8), *std::move(p))) break;
  }
  return ToStatus(it->status());
}

}  // namespace storage
