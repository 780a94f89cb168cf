#include "server/replicated/replica.h"

#include <algorithm>
#include <cstdio>
#include <limits>
#include <random>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "bandit/absl_compat.h"
#include "google/protobuf/io/zero_copy_stream_impl_lite.h"
#include "google/protobuf/util/delimited_message_util.h"
#include "server/clock.h"
#include "server/group_admin.h"
#include "server/model_admin.h"
#include "server/rewards.h"
#include "server/task_groups.h"

namespace server::replicated {
namespace {

namespace records = ::bandit::storage::v1;

// Results kept for callers waiting on a sequence (a caller waits at most apply_timeout, so a
// result older than this many records is for nobody; a later duplicate PubAck for it answers
// "duplicate").
constexpr size_t kMaxResults = 1 << 16;
// The decision-log retention sweep runs when the log clock crosses a multiple of this.
constexpr int64_t kSweepPeriodUs = 60LL * 1'000'000;
constexpr int kFetchBatch = 256;
// Attempts of one import chunk's publish (same message id: the stream keeps one copy).
constexpr int kChunkPublishAttempts = 3;
// Reasons of dropped imports kept for their callers.
constexpr size_t kMaxDroppedReasons = 64;

std::string RandomId() {
  static thread_local std::mt19937_64 rng(std::random_device{}() ^
                                          static_cast<uint64_t>(WallClockMicros()));
  return absl::StrFormat("%016x%016x", rng(), rng());
}

bool IsStoreRetry(const absl::Status& s) { return absl::IsUnavailable(s) || absl::IsDataLoss(s); }

}  // namespace

Replica::Replica(BanditCore* core, bandit::server::v1::ReplicatedLogConfig config,
                 std::atomic<int64_t>* log_clock_us, std::unique_ptr<JetStreamClient> js)
    : core_(core),
      c_(core->context()),
      config_(std::move(config)),
      log_clock_us_(log_clock_us),
      js_(std::move(js)),
      imports_(ImportLimits{config_.import_buffer_bytes(),
                            static_cast<uint64_t>(config_.import_span_records())}) {}

absl::StatusOr<std::unique_ptr<Replica>> Replica::Start(
    BanditCore* core, const bandit::server::v1::ReplicatedLogConfig& config,
    std::atomic<int64_t>* log_clock_us) {
  if (config.nats_urls().empty()) {
    return absl::InvalidArgumentError("replicated_log.nats_urls must name >= 1 URL");
  }
  JetStreamOptions jo;
  jo.urls.assign(config.nats_urls().begin(), config.nats_urls().end());
  jo.connection_name = "bandit-server replica";
  absl::StatusOr<std::unique_ptr<JetStreamClient>> js = JetStreamClient::Connect(jo);
  if (!js.ok()) return js.status();
  if (absl::Status s = CheckChunkFitsMaxPayload(config.import_chunk_bytes(), config.stream(),
                                                (*js)->max_payload());
      !s.ok()) {
    return s;
  }
  StreamSpec spec;
  spec.name = config.stream();
  spec.subjects = {kSubjects};
  spec.replicas = config.stream_replicas();
  spec.duplicate_window = absl::Seconds(config.duplicate_window_s());
  // Retention (0: no limit). A replica whose position it removed stops serving until restored
  // from a checkpoint, so keep it above the checkpoint interval plus a restore.
  spec.max_age = absl::Seconds(config.stream_max_age_s());
  spec.max_bytes = config.stream_max_bytes() > 0 ? config.stream_max_bytes() : -1;
  spec.max_messages = config.stream_max_messages() > 0 ? config.stream_max_messages() : -1;
  if (absl::Status s = (*js)->EnsureStream(spec); !s.ok()) return s;
  auto replica = std::unique_ptr<Replica>(new Replica(core, config, log_clock_us, *std::move(js)));
  if (absl::Status s = replica->Restore(); !s.ok()) return s;
  if (absl::Status s = replica->RestoreImports(); !s.ok()) return s;
  // Serving waits until the stream's last sequence as of now is applied (else the replica
  // would answer from state the others left behind: models it has not read are NOT_FOUND).
  replica->start_time_ = absl::Now();
  if (config.hold_at_sequence() > 0) {
    std::fprintf(stderr,
                 "replica: holding at stream sequence %llu (replicated_log.hold_at_sequence): "
                 "nothing after it is applied\n",
                 static_cast<unsigned long long>(config.hold_at_sequence()));
  }
  replica->LearnCatchUpTarget();
  replica->apply_thread_ = std::thread([r = replica.get()] { r->ApplyLoop(); });
  replica->tick_thread_ = std::thread([r = replica.get()] { r->TickLoop(); });
  return replica;
}

Replica::~Replica() { Stop(); }

void Replica::Stop() {
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
  }
  if (tick_thread_.joinable()) tick_thread_.join();
  if (apply_thread_.joinable()) apply_thread_.join();
  reader_.reset();
}

absl::Status Replica::Restore() {
  absl::StatusOr<storage::Store::ReplicaCursor> cursor = c_.store->GetReplicaCursor();
  if (!cursor.ok()) return cursor.status();
  {
    absl::MutexLock lock(&mu_);
    applied_seq_ = cursor->stream_sequence;
  }
  clock_us_ = cursor->log_clock_us;
  log_clock_us_->store(clock_us_);
  // BanditCore::Create applied the local tail, so every pending row is an open decision.
  absl::Status s = c_.store->ScanPending([this](const storage::PendingDecision& p) {
    open_.emplace(p.deadline_us(), p.event_id());
    open_ids_[p.event_id()] = {p.deadline_us(), p.model_id()};
    return true;
  });
  open_count_ = static_cast<int64_t>(open_.size());
  if (!s.ok()) return s;
  // The rejection totals as the applier committed them (BanditCore restored the counters
  // row's, which the learner stores a batch later: a SIGKILL in between lost some).
  for (const auto& model : c_.models.All()) {
    absl::StatusOr<std::optional<storage::Batch::RejectionTotals>> t =
        c_.store->GetReplicaRejections(model->id());
    if (!t.ok()) return t.status();
    if (!t->has_value()) continue;
    RuntimeCounters& rc = *model->runtime;
    rc.duplicate = (*t)->duplicate;
    rc.unknown = (*t)->unknown;
    rc.late = (*t)->late;
    rc.dirty = true;  // the learner's next batch stores them in the counters row too
  }
  return absl::OkStatus();
}

void Replica::StageRejection(const RewardVerdict& v, storage::Batch& batch) {
  // Only the applier counts a model's rejections on a replica (SharedLog::PublishReward), so
  // the totals after this record are the runtime ones plus this verdict.
  if (v.model == nullptr) return;
  const RuntimeCounters& rc = *v.model->runtime;
  storage::Batch::RejectionTotals t{rc.duplicate.load(), rc.unknown.load(), rc.late.load()};
  switch (v.kind) {
    case RewardVerdictKind::kDuplicate:
      ++t.duplicate;
      break;
    case RewardVerdictKind::kUnknown:
      ++t.unknown;
      break;
    case RewardVerdictKind::kLate:
      ++t.late;
      break;
    default:
      return;
  }
  batch.PutReplicaRejections(v.model->id(), t);
}

bool Replica::Pause(absl::Duration d) {
  absl::MutexLock lock(&mu_);
  auto stopping = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return stopping_; };
  mu_.AwaitWithTimeout(absl::Condition(&stopping), d);
  return !stopping_;
}

void Replica::NoteKnown(uint64_t seq) {
  uint64_t seen = known_.load();
  while (seen < seq && !known_.compare_exchange_weak(seen, seq)) {
  }
}

uint64_t Replica::HoldSequence() const {
  return config_.hold_at_sequence() > 0 ? config_.hold_at_sequence()
                                        : std::numeric_limits<uint64_t>::max();
}

ReplicaLag Replica::Lag() const {
  uint64_t applied = 0;
  {
    absl::MutexLock lock(&mu_);
    applied = applied_seq_;
  }
  ReplicaLag lag;
  const uint64_t known = known_.load();
  lag.stream_records = known > applied ? known - applied : 0;
  // The learner's own backlog: what the applier logged locally and the learner has not applied.
  const uint64_t learned = c_.log->applied_seq();
  const uint64_t logged = c_.log->end_seq();
  lag.local_events = logged > learned ? logged - learned : 0;
  if (lag.stream_records > 0) {
    lag.apply_age_us = std::max<int64_t>(0, WallClockMicros() - log_clock_us_->load());
  }
  return lag;
}

absl::Status Replica::CheckLag() const {
  return CheckReplicaLag(Lag(), c_.config.max_learner_lag(), config_.stream());
}

bool Replica::serving() const { return State() == ReplicaState::kServing; }

ReplicaState Replica::State() const {
  if (out_of_range_.load()) return ReplicaState::kOutOfRange;
  if (!caught_up_.load()) return ReplicaState::kCatchingUp;
  if (!js_->connected()) return ReplicaState::kDisconnected;
  return ReplicaState::kServing;
}

absl::Status Replica::CheckServing() const {
  if (out_of_range_.load()) {
    uint64_t applied = 0;
    {
      absl::MutexLock lock(&mu_);
      applied = applied_seq_;
    }
    return absl::UnavailableError(absl::StrCat(
        "replica out of range: stream ", config_.stream(), " no longer holds sequence ",
        applied + 1, " (oldest held: ", oldest_held_.load(),
        "); restore this replica from a checkpoint of another one"));
  }
  if (!caught_up_.load()) {
    uint64_t applied = 0;
    {
      absl::MutexLock lock(&mu_);
      applied = applied_seq_;
    }
    return absl::UnavailableError(
        target_known_.load()
            ? absl::StrCat("replica catching up: applied ", applied, " of ",
                           catch_up_target_.load(), " (stream ", config_.stream(), ")")
            : absl::StrCat("replica catching up: applied ", applied,
                           ", the stream's last sequence not yet known (stream ", config_.stream(),
                           ")"));
  }
  if (!js_->connected()) {
    return absl::UnavailableError(
        absl::StrCat("replica: not connected to NATS (stream ", config_.stream(), "); retry"));
  }
  return absl::OkStatus();
}

bool Replica::LearnCatchUpTarget() {
  if (target_known_.load()) return true;
  absl::StatusOr<StreamState> state = js_->GetStreamState(config_.stream());
  if (!state.ok()) return false;
  absl::MutexLock lock(&mu_);
  catch_up_target_ = state->last_sequence;
  target_known_ = true;
  NoteKnown(state->last_sequence);
  start_sequence_ = applied_seq_;
  if (state->first_sequence > applied_seq_ + 1 && state->last_sequence > applied_seq_) {
    // Retention removed this replica's position already: the reader will say OUT_OF_RANGE.
    std::fprintf(stderr, "replica: starting at sequence %llu; the stream holds %llu..%llu\n",
                 static_cast<unsigned long long>(applied_seq_ + 1),
                 static_cast<unsigned long long>(state->first_sequence),
                 static_cast<unsigned long long>(state->last_sequence));
  }
  NoteCaughtUpLocked();
  if (!caught_up_.load()) {
    std::fprintf(stderr,
                 "replica: behind the stream at start: applied %llu of %llu: NOT_SERVING until "
                 "caught up\n",
                 static_cast<unsigned long long>(applied_seq_),
                 static_cast<unsigned long long>(catch_up_target_.load()));
  }
  return true;
}

void Replica::NoteCaughtUpLocked() {
  // A held replica serves once it reached its hold (replicated_log.hold_at_sequence).
  if (caught_up_.load() || !target_known_.load() ||
      applied_seq_ < std::min(catch_up_target_.load(), HoldSequence())) {
    return;
  }
  caught_up_ = true;
  const double seconds = absl::ToDoubleSeconds(absl::Now() - start_time_);
  const uint64_t records = applied_seq_ - start_sequence_;
  // The figures of a restart (server/replicated/README.md): records applied and how fast.
  std::fprintf(stderr,
               "replica: caught up with stream %s: applied sequence %llu (the stream's last at "
               "start: %llu), %llu records in %.3f s (%.0f records/s): serving%s\n",
               config_.stream().c_str(), static_cast<unsigned long long>(applied_seq_),
               static_cast<unsigned long long>(catch_up_target_.load()),
               static_cast<unsigned long long>(records), seconds,
               seconds > 0 ? static_cast<double>(records) / seconds : 0.0,
               applied_seq_ < catch_up_target_.load() ? " (held: hold_at_sequence)" : "");
}

void Replica::NoteOutOfRange(const absl::Status& s) {
  if (!absl::IsOutOfRange(s)) return;
  if (absl::StatusOr<StreamState> state = js_->GetStreamState(config_.stream()); state.ok()) {
    oldest_held_ = state->first_sequence;
  }
  // Logged before the state changes, so whoever sees the state finds the line.
  if (!out_of_range_.load()) {
    std::fprintf(stderr,
                 "replica: OUT_OF_RANGE: %s: the oldest sequence stream %s holds is %llu; "
                 "NOT_SERVING until this replica is restored from a checkpoint (CreateCheckpoint "
                 "on another replica, then start on a copy of it: server/replicated/README.md)\n",
                 std::string(s.message()).c_str(), config_.stream().c_str(),
                 static_cast<unsigned long long>(oldest_held_.load()));
    out_of_range_ = true;
  }
}

ReplicaStats Replica::stats() const {
  ReplicaStats s;
  {
    absl::MutexLock lock(&mu_);
    s.applied_sequence = applied_seq_;
  }
  s.catch_up_target = catch_up_target_.load();
  s.caught_up = caught_up_.load();
  s.out_of_range = out_of_range_.load();
  s.oldest_held = oldest_held_.load();
  s.log_clock_us = log_clock_us_->load();
  s.records_applied = records_.load();
  s.expiries = expiries_.load();
  s.apply_errors = errors_.load();
  s.ticks_published = ticks_.load();
  s.open_decisions = open_count_.load();
  s.known_sequence = known_.load();
  return s;
}

// ---------------------------------------------------------------- applier

void Replica::ApplyLoop() {
  // A pull fetch returns once it has its whole batch or its wait ran out, so an idle replica
  // asks for one message (delivered the moment it is stored: what a waiting Reward needs) and
  // a replica behind asks for full batches with a short wait.
  bool behind = true;
  const uint64_t hold = HoldSequence();
  for (;;) {
    uint64_t applied = 0;
    {
      absl::MutexLock lock(&mu_);
      if (stopping_) return;
      applied = applied_seq_;
    }
    if (applied >= hold) {
      // Held (replicated_log.hold_at_sequence): nothing more until Stop.
      Pause(absl::InfiniteDuration());
      return;
    }
    if (reader_ == nullptr) {
      uint64_t next = 0;
      {
        absl::MutexLock lock(&mu_);
        next = applied_seq_ + 1;
      }
      absl::StatusOr<std::unique_ptr<StreamReader>> r =
          js_->OpenReader(config_.stream(), kSubjects, next);
      if (!r.ok()) {
        NoteOutOfRange(r.status());
        errors_.fetch_add(1);
        if (!Pause(absl::Milliseconds(200))) return;
        continue;
      }
      reader_ = *std::move(r);
    }
    if (!target_known_.load()) LearnCatchUpTarget();  // the stream did not answer at start
    const int want = static_cast<int>(
        std::min<uint64_t>(behind ? kFetchBatch : 1, hold - applied));
    absl::StatusOr<std::vector<LogMessage>> msgs =
        reader_->Next(want, behind ? absl::Milliseconds(2) : absl::Milliseconds(200));
    if (!msgs.ok()) {
      NoteOutOfRange(msgs.status());
      errors_.fetch_add(1);
      if (!Pause(absl::Milliseconds(200))) return;
      continue;
    }
    behind = static_cast<int>(msgs->size()) == want;
    if (!msgs->empty()) NoteKnown(msgs->back().sequence);
    for (const LogMessage& m : *msgs) {
      if (m.sequence > hold) break;
      for (;;) {
        absl::Status s = ApplyMessage(m);
        if (s.ok()) break;
        // A store error: nothing of the record was committed; retry it.
        errors_.fetch_add(1);
        c_.counters.CountError(ErrorKind::kLearnerBatch);
        std::fprintf(stderr, "replica: applying stream sequence %llu: %s\n",
                     static_cast<unsigned long long>(m.sequence), s.ToString().c_str());
        if (!Pause(absl::Milliseconds(100))) return;
      }
    }
  }
}

void Replica::WaitForLearner() {
  for (;;) {
    const uint64_t visible = c_.log->visible_seq();
    if (c_.log->WaitForApplied(visible, absl::Milliseconds(100)) >= visible) return;
    absl::MutexLock lock(&mu_);
    if (stopping_) return;
  }
}

void Replica::Record(uint64_t seq, std::optional<Result> r) {
  absl::MutexLock lock(&mu_);
  applied_seq_ = std::max(applied_seq_, seq);
  NoteCaughtUpLocked();
  if (r.has_value()) {
    results_[seq] = *std::move(r);
    while (results_.size() > kMaxResults) results_.erase(results_.begin());
  }
}

absl::Status Replica::SweepIfDue(int64_t t) {
  if (clock_us_ <= 0 || t / kSweepPeriodUs == clock_us_ / kSweepPeriodUs) return absl::OkStatus();
  // At a position every replica shares, and over the same finalised decisions: the learner
  // has applied every earlier event first.
  WaitForLearner();
  const int64_t cutoff =
      (t / kSweepPeriodUs) * kSweepPeriodUs - c_.config.decision_log_retention_s() * 1'000'000;
  return c_.learner->SweepRetentionBefore(cutoff);
}

absl::Status Replica::ApplyMessage(const LogMessage& m) {
  {
    absl::MutexLock lock(&mu_);
    if (m.sequence <= applied_seq_) return absl::OkStatus();  // delivered again
  }
  enum class Kind {
    kDecision,
    kGroupDecision,
    kReward,
    kActivate,
    kTick,
    kAdmin,
    kImportChunk,
    kUndecodable
  } kind = Kind::kUndecodable;
  storage::PendingDecision p;
  std::vector<storage::PendingDecision> rows;  // kGroupDecision
  absl::StatusOr<ChunkId> chunk = absl::UnknownError("");  // kImportChunk
  storage::LogEvent e;
  int64_t publisher_us = 0;
  if (m.subject == kDecisionSubject && p.ParseFromString(m.data) && !p.event_id().empty()) {
    kind = Kind::kDecision;
    publisher_us = p.decision_time_us();
  } else if (m.subject == kGroupDecisionSubject &&
             !(rows = DecodeGroupRows(m.data)).empty()) {
    kind = Kind::kGroupDecision;
    publisher_us = rows.front().decision_time_us();
  } else if (m.subject == kImportModelSubject && (chunk = ParseChunkMessageId(m.message_id)).ok()) {
    kind = Kind::kImportChunk;
    publisher_us = m.stored_time_ns / 1000;
  } else if ((m.subject == kRewardSubject || m.subject == kActivateSubject) &&
             e.ParseFromString(m.data) && !e.event_id().empty()) {
    kind = m.subject == kRewardSubject ? Kind::kReward : Kind::kActivate;
    publisher_us = e.time_us();
  } else if (m.subject == kTickSubject && absl::SimpleAtoi(m.data, &publisher_us)) {
    kind = Kind::kTick;
  } else if (absl::StartsWith(m.subject, "bandit.events.admin.") &&
             m.subject != kImportModelSubject) {
    // An admin record carries no time of its own: the stream's store time is its time (model
    // create and update times come from the log clock).
    kind = Kind::kAdmin;
    publisher_us = m.stored_time_ns / 1000;
  }
  if (kind == Kind::kUndecodable) {
    // Not ours (another writer on the subjects) or damaged: skipped by every replica alike.
    errors_.fetch_add(1);
    std::fprintf(stderr, "replica: stream sequence %llu (%s) is no record; skipped\n",
                 static_cast<unsigned long long>(m.sequence), m.subject.c_str());
  }
  // The log clock at this position: a function of the stream prefix only.
  int64_t t = clock_us_;
  if (publisher_us > 0) {
    const int64_t stored_us = m.stored_time_ns / 1000;
    int64_t effective = publisher_us;
    if (stored_us > 0) {
      effective = std::min(effective, stored_us + int64_t{config_.max_publisher_lead_ms()} * 1000);
    }
    t = std::max(t, effective);
  }
  if (absl::Status s = SweepIfDue(t); !s.ok()) return s;
  log_clock_us_->store(t);

  storage::Batch batch = c_.store->NewBatch();
  c_.log->BeginStaging(&batch);
  absl::Status s = absl::OkStatus();
  // Expiries first: every open decision whose deadline is before this record's clock.
  std::vector<std::string> expired;
  for (auto it = open_.begin(); it != open_.end() && it->first < t; ++it) {
    const uint64_t model_id = open_ids_.at(it->second).second;
    absl::StatusOr<bool> logged = c_.log->AppendExpire(it->second, model_id, t);
    if (!logged.ok()) {
      s = logged.status();
      break;
    }
    expired.push_back(it->second);
  }
  // Imports whose chunks did not all come within the span: dropped here, alike everywhere.
  const std::vector<std::string> imports_expired = imports_.Expired(m.sequence);
  for (const std::string& id : imports_expired) {
    batch.DeleteReplicaImport(id, imports_.BufferedChunks(id));
  }
  std::optional<Result> result;
  std::optional<std::pair<int64_t, std::string>> opened;
  uint64_t opened_model = 0;
  std::vector<std::pair<std::pair<int64_t, std::string>, uint64_t>> opened_rows;  // group rows
  std::shared_ptr<const TaskGroupState> recent_group;  // the group whose decision this is
  std::optional<ImportAssembler::Judgement> judged;     // kImportChunk
  bool closed = false;  // a reward accepted: the decision will not expire
  std::string closed_id = e.event_id();
  if (s.ok() && kind == Kind::kImportChunk) {
    judged = imports_.Judge(m.sequence, *chunk, m.data.size());
    switch (judged->action) {
      case ImportAssembler::Action::kBuffer:
        batch.PutReplicaImportChunk(storage::ReplicaImportChunk{
            chunk->import_id, chunk->index, chunk->count, m.sequence, m.data});
        break;
      case ImportAssembler::Action::kDrop:
        batch.DeleteReplicaImport(chunk->import_id, imports_.BufferedChunks(chunk->import_id));
        [[fallthrough]];
      case ImportAssembler::Action::kIgnore:
        std::fprintf(stderr, "replica: stream sequence %llu: %s\n",
                     static_cast<unsigned long long>(m.sequence), judged->reason.c_str());
        result.emplace();
        result->status = absl::AbortedError(absl::StrCat(
            "ImportModel was not applied: ", judged->reason,
            chunk->index + 1 == chunk->count && dropped_imports_.contains(chunk->import_id)
                ? absl::StrCat(" (", dropped_imports_[chunk->import_id], ")")
                : "",
            "; retry the import"));
        break;
      case ImportAssembler::Action::kComplete:
        kind = Kind::kAdmin;  // applied as an admin record, at this position (ApplyImport)
        break;
    }
  } else if (s.ok() && kind == Kind::kGroupDecision) {
    // The rows of the tasks that still exist here, each with the log clock's decision time and
    // its own model's window; none when the event id was already used (a client id reused after
    // the duplicate window), alike everywhere.
    bool used = false;
    for (size_t i = 0; i <= rows.size() && !used && s.ok(); ++i) {
      const std::string id =
          i < rows.size() ? rows[i].event_id() : std::string(ClientEventId(rows[0].event_id()));
      absl::StatusOr<bool> stored = c_.log->Stored(id);
      if (!stored.ok()) {
        s = stored.status();
        break;
      }
      used = *stored;
    }
    if (used) {
      std::fprintf(stderr, "replica: stream sequence %llu: group decision %s was already used; "
                   "ignored\n", static_cast<unsigned long long>(m.sequence),
                   std::string(ClientEventId(rows[0].event_id())).c_str());
    }
    for (size_t i = 0; i < rows.size() && !used && s.ok(); ++i) {
      storage::PendingDecision& row = rows[i];
      std::shared_ptr<const ModelState> model = c_.models.ById(row.model_id());
      if (model == nullptr) continue;  // the task was deleted since the publisher scored it
      if (recent_group == nullptr) recent_group = c_.groups.OfModel(row.model_id());
      row.set_decision_time_us(t);
      row.set_deadline_us(t + model->reward_window_us);
      s = c_.log->StageDecision(row, /*client_id=*/false);
      if (s.ok()) opened_rows.push_back({{row.deadline_us(), row.event_id()}, row.model_id()});
    }
  } else if (s.ok() && kind == Kind::kDecision) {
    // Decision time and deadline from the log clock, with the window of the model as it is at
    // this position (deleted since the publisher scored it: nothing to store).
    std::shared_ptr<const ModelState> model = c_.models.ById(p.model_id());
    if (model == nullptr) {
      std::fprintf(stderr, "replica: stream sequence %llu: decision %s of deleted model %llu\n",
                   static_cast<unsigned long long>(m.sequence), p.event_id().c_str(),
                   static_cast<unsigned long long>(p.model_id()));
    } else {
      p.set_decision_time_us(t);
      p.set_deadline_us(t + model->reward_window_us);
      // Every id is checked: generated ones are unique, so only a client id reused after the
      // stream's duplicate window is refused here (the Choose that published it was answered).
      s = c_.log->StageDecision(p, /*client_id=*/true);
      if (absl::IsAlreadyExists(s)) {
        std::fprintf(stderr, "replica: stream sequence %llu: decision %s: %s; ignored\n",
                     static_cast<unsigned long long>(m.sequence), p.event_id().c_str(),
                     std::string(s.message()).c_str());
        s = absl::OkStatus();
      } else if (s.ok()) {
        opened.emplace(p.deadline_us(), p.event_id());
        opened_model = p.model_id();
      }
    }
  } else if (s.ok() && (kind == Kind::kReward || kind == Kind::kActivate)) {
    std::shared_ptr<const ModelState> named;
    if (e.model_id() != 0) named = c_.models.ById(e.model_id());
    absl::StatusOr<RewardVerdict> v;
    if (e.model_id() != 0 && named == nullptr) {
      v = RewardVerdict{RewardVerdictKind::kUnknown,
                        absl::StrCat("model: the model named was deleted before event_id \"",
                                     e.event_id(), "\" was judged"),
                        nullptr};
    } else if (kind == Kind::kReward) {
      // The embedded rules, task-group rows included; the core's clock is t here.
      v = core_->rewards().JudgeReward(e.event_id(), e.reward(), named);
      if (named != nullptr) {
        const std::string row = GroupRowId(e.event_id(), named->id());
        if (open_ids_.contains(row) && !open_ids_.contains(closed_id)) closed_id = row;
      }
    } else {
      v = core_->rewards().JudgeActivate(e.event_id(), named);
    }
    if (!v.ok()) {
      s = v.status();
    } else {
      if (v->kind == RewardVerdictKind::kUnknown && v->model == nullptr) v->model = named;
      closed = kind == Kind::kReward && v->kind == RewardVerdictKind::kAccepted;
      result.emplace();
      result->verdict = *std::move(v);
    }
  }
  if (s.ok() && kind == Kind::kReward) StageRejection(*result->verdict, batch);
  if (s.ok()) {
    // An admin record commits its change with its own cursor (ApplyAdmin); the expiries due
    // before it are committed here first, re-derived alike should the change fail to commit.
    batch.SetReplicaCursor(kind == Kind::kAdmin ? m.sequence - 1 : m.sequence, t);
    s = c_.store->Commit(batch);
  }
  c_.log->EndStaging(s.ok());
  if (!s.ok()) {
    log_clock_us_->store(clock_us_);
    return s;
  }
  clock_us_ = t;
  for (const std::string& id : expired) {
    auto it = open_ids_.find(id);
    open_.erase({it->second.first, id});
    open_ids_.erase(it);
  }
  expiries_.fetch_add(static_cast<int64_t>(expired.size()));
  if (opened.has_value()) {
    open_.insert(*opened);
    open_ids_[opened->second] = {opened->first, opened_model};
  }
  for (auto& [deadline_id, model_id] : opened_rows) {
    open_.insert(deadline_id);
    open_ids_[deadline_id.second] = {deadline_id.first, model_id};
  }
  if (recent_group != nullptr) recent_group->recent->Add(RecentDecisionOf(rows.front()));
  for (const std::string& id : imports_expired) {
    std::fprintf(stderr, "replica: stream sequence %llu: import %s dropped: not complete within "
                 "import_span_records\n", static_cast<unsigned long long>(m.sequence), id.c_str());
    NoteDroppedImport(id, "not complete within import_span_records");
  }
  if (judged.has_value()) {
    if (judged->action == ImportAssembler::Action::kBuffer) {
      imports_.Buffer(m.sequence, *chunk, m.data);
    } else if (judged->action == ImportAssembler::Action::kDrop) {
      NoteDroppedImport(chunk->import_id, judged->reason);
    }
  }
  if (closed) {
    const std::string& id = closed_id;
    if (auto it = open_ids_.find(id); it != open_ids_.end()) {
      open_.erase({it->second.first, id});
      open_ids_.erase(it);
    }
  }
  open_count_ = static_cast<int64_t>(open_.size());
  if (result.has_value()) {
    // Counted here, once per record, on every replica alike.
    if (kind == Kind::kReward) CountRewardVerdict(c_.counters, *result->verdict);
    if (kind == Kind::kActivate && result->verdict->kind == RewardVerdictKind::kAccepted) {
      c_.counters.activations.fetch_add(1);
    }
  }
  if (kind == Kind::kAdmin) {
    return judged.has_value() ? ApplyImport(m, t, *chunk) : ApplyAdmin(m, t);
  }
  records_.fetch_add(1);
  Record(m.sequence, std::move(result));
  return absl::OkStatus();
}

absl::Status Replica::ApplyAdmin(const LogMessage& m, int64_t t) {
  // The learner reads a model's spec when it applies an event: every event before this
  // position is applied with the spec before it.
  WaitForLearner();
  bool hooked = false;
  auto also = [&](storage::Batch& b) {
    b.SetReplicaCursor(m.sequence, t);
    hooked = true;
  };
  Result r;
  // Create and Update: decode the request, apply it with the cursor in its batch, keep the model.
  auto model_change = [&](auto req, const char* name, auto apply) {
    if (!req.ParseFromString(m.data)) {
      r.status = absl::InvalidArgumentError(absl::StrCat("undecodable ", name, " record"));
      return;
    }
    absl::StatusOr<bandit::v1::Model> model = apply(req);
    if (model.ok()) {
      r.model = *std::move(model);
    } else {
      r.status = model.status();
    }
  };
  if (m.subject == kCreateModelSubject) {
    model_change(bandit::v1::CreateModelRequest(), "CreateModel",
                 [&](const auto& req) { return core_->admin().ApplyCreateModel(req, also); });
  } else if (m.subject == kUpdateModelSubject) {
    model_change(bandit::v1::UpdateModelRequest(), "UpdateModel",
                 [&](const auto& req) { return core_->admin().ApplyUpdateModel(req, also); });
  } else if (m.subject == kDeleteModelSubject) {
    bandit::v1::DeleteModelRequest req;
    r.status = req.ParseFromString(m.data)
                   ? core_->admin().ApplyDeleteModel(req, also)
                   : absl::InvalidArgumentError("undecodable DeleteModel record");
  } else if (m.subject == kCreateGroupSubject) {
    bandit::v1::CreateGroupRequest req;
    if (!req.ParseFromString(m.data)) {
      r.status = absl::InvalidArgumentError("undecodable CreateGroup record");
    } else if (absl::StatusOr<bandit::v1::TaskGroup> g = core_->groups().ApplyCreateGroup(req, also);
               g.ok()) {
      r.group = *std::move(g);
    } else {
      r.status = g.status();
    }
  } else if (m.subject == kDeleteGroupSubject) {
    bandit::v1::DeleteGroupRequest req;
    r.status = req.ParseFromString(m.data)
                   ? core_->groups().ApplyDeleteGroup(req, also)
                   : absl::InvalidArgumentError("undecodable DeleteGroup record");
  } else {
    r.status = absl::InvalidArgumentError(absl::StrCat("unknown admin subject ", m.subject));
  }
  return FinishAdmin(m, t, std::move(r), hooked, nullptr);
}

absl::Status Replica::FinishAdmin(const LogMessage& m, int64_t t, Result r, bool hooked,
                                  const std::function<void(storage::Batch&)>& also) {
  if (hooked && !r.status.ok()) return r.status;  // the commit failed: retry the record
  if (!hooked) {
    // Refused before any write. A store error is this replica's, not the record's: retry, or
    // this replica would diverge. Otherwise every replica refuses it alike.
    if (IsStoreRetry(r.status)) return r.status;
    storage::Batch b = c_.store->NewBatch();
    b.SetReplicaCursor(m.sequence, t);
    if (also) also(b);
    if (absl::Status s = c_.store->Commit(b); !s.ok()) return s;
  }
  records_.fetch_add(1);
  Record(m.sequence, std::move(r));
  return absl::OkStatus();
}

absl::Status Replica::ApplyImport(const LogMessage& m, int64_t t, const ChunkId& id) {
  // As every admin record: every earlier event is learned under the model as it was.
  WaitForLearner();
  const uint32_t buffered = imports_.BufferedChunks(id.import_id);
  auto forget = [&](storage::Batch& b) { b.DeleteReplicaImport(id.import_id, buffered); };
  bool hooked = false;
  auto also = [&](storage::Batch& b) {
    b.SetReplicaCursor(m.sequence, t);
    forget(b);
    hooked = true;
  };
  Result r;
  bandit::v1::ImportModelRequest req;
  if (!req.ParseFromString(imports_.Assemble(id.import_id, m.data))) {
    r.status = absl::InvalidArgumentError(
        absl::StrCat("import ", id.import_id, ": its chunks are no ImportModelRequest"));
  } else if (absl::StatusOr<bandit::v1::ImportModelResponse> resp =
                 core_->admin().ApplyImportModel(req, also);
             resp.ok()) {
    r.import = *std::move(resp);
  } else {
    r.status = resp.status();
  }
  if (absl::Status s = FinishAdmin(m, t, std::move(r), hooked, forget); !s.ok()) return s;
  imports_.Remove(id.import_id);
  return absl::OkStatus();
}

absl::Status Replica::RestoreImports() {
  std::string open_id;
  uint32_t next = 0;
  return c_.store->ScanReplicaImportChunks([&](const storage::ReplicaImportChunk& c) {
    if (c.import_id != open_id) {
      open_id = c.import_id;
      next = 0;
    }
    // Rows are written in order and deleted whole; a gap would be a damaged store: keep the
    // prefix (the import then drops at its next chunk, as it would on a replica missing it).
    if (c.index == next) {
      imports_.Restore(c.sequence, ChunkId{c.import_id, c.index, c.count}, c.data);
      ++next;
    }
    return true;
  });
}

void Replica::NoteDroppedImport(const std::string& import_id, std::string reason) {
  imports_.Remove(import_id);
  dropped_imports_[import_id] = std::move(reason);
  while (dropped_imports_.size() > kMaxDroppedReasons) {
    dropped_imports_.erase(dropped_imports_.begin());
  }
}

std::vector<storage::PendingDecision> Replica::DecodeGroupRows(const std::string& data) {
  // Length-delimited PendingDecision rows (protobuf's delimited framing: a varint size, then
  // the message), in the group's task order.
  std::vector<storage::PendingDecision> rows;
  google::protobuf::io::ArrayInputStream in(data.data(), static_cast<int>(data.size()));
  for (;;) {
    storage::PendingDecision row;
    bool clean_eof = false;
    if (!google::protobuf::util::ParseDelimitedFromZeroCopyStream(&row, &in, &clean_eof)) {
      if (!clean_eof) rows.clear();
      break;
    }
    if (row.event_id().empty()) return {};
    rows.push_back(std::move(row));
  }
  return rows;
}

// ---------------------------------------------------------------- ticker

void Replica::TickLoop() {
  const int64_t interval_us = int64_t{config_.tick_interval_ms()} * 1000;
  for (;;) {
    const int64_t now = WallClockMicros();
    const int64_t period = now / interval_us;
    // Every replica publishes the same id for a period: the stream keeps one of them.
    // Its acknowledgement (the first copy's sequence when another replica's came first) also
    // tells this replica how far the stream is, for the lag, at least once an interval.
    if (absl::StatusOr<PublishAck> ack =
            js_->Publish(config_.stream(), kTickSubject, absl::StrCat("tick:", period),
                         absl::StrCat(now), absl::Milliseconds(config_.publish_timeout_ms()));
        ack.ok()) {
      ticks_.fetch_add(1);
      NoteKnown(ack->sequence);
    }
    const int64_t wait_us = (period + 1) * interval_us - WallClockMicros();
    if (!Pause(absl::Microseconds(std::max<int64_t>(wait_us, 1000)))) return;
  }
}

// ---------------------------------------------------------------- RPC paths

absl::StatusOr<PublishAck> Replica::Publish(std::string_view subject,
                                            const std::string& message_id, std::string_view data,
                                            bool derive) {
  // Each client retry during an outage can leave one more staged id behind.
  constexpr int kMaxDerived = 8;
  std::string id = message_id;
  for (int n = 0;; ++n) {
    absl::StatusOr<PublishAck> ack = js_->Publish(
        config_.stream(), subject, id, data, absl::Milliseconds(config_.publish_timeout_ms()));
    if (!ack.ok() || !ack->duplicate || ack->sequence != 0) return ack;
    if (!derive || n == kMaxDerived) {
      return absl::UnavailableError(absl::StrCat(
          "stream ", config_.stream(), ": ", id,
          " was proposed by a publish that lost its quorum and is not stored (duplicate of "
          "sequence 0); retry after the stream's duplicate window (duplicate_window_s)"));
    }
    std::fprintf(stderr,
                 "bandit-server: replica: %s answered duplicate of sequence 0 (proposed when the "
                 "quorum was lost, never stored): publishing it as %s~%d\n",
                 id.c_str(), message_id.c_str(), n + 1);
    id = absl::StrCat(message_id, "~", n + 1);
  }
}

absl::StatusOr<std::pair<PublishAck, std::optional<Replica::Result>>> Replica::PublishAndWait(
    std::string_view subject, std::string message_id, const std::string& data) {
  // Admin records and import chunks are not republished under another id: a second copy would
  // apply twice (an update's version) or break the chunk id.
  const bool derive = absl::StartsWith(message_id, "r:") || absl::StartsWith(message_id, "a:");
  absl::StatusOr<PublishAck> ack = Publish(subject, message_id, data, derive);
  if (!ack.ok()) return ack.status();
  const uint64_t seq = ack->sequence;
  NoteKnown(seq);
  absl::MutexLock lock(&mu_);
  auto applied = [this, seq]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    return stopping_ || applied_seq_ >= seq;
  };
  mu_.AwaitWithTimeout(absl::Condition(&applied),
                       absl::Milliseconds(config_.apply_timeout_ms()));
  if (applied_seq_ < seq) {
    return absl::UnavailableError(absl::StrCat(
        "stream ", config_.stream(), ": ", message_id, " is stored at sequence ", seq,
        " but this replica has not applied it within apply_timeout_ms (",
        config_.apply_timeout_ms(), "); retrying is safe (deduplicated)"));
  }
  std::optional<Result> r;
  if (auto it = results_.find(seq); it != results_.end()) r = it->second;
  return std::make_pair(*ack, std::move(r));
}

absl::Status Replica::PreCheckReward(std::string_view event_id, double reward, bool activate,
                                     const ModelState* named,
                                     std::optional<RewardVerdict>* rejected) {
  // Only what is certain before the log decides: a reward outside the range of a decision this
  // replica already holds (a retry with a corrected value must not be deduplicated against it).
  if (activate) return absl::OkStatus();
  absl::StatusOr<std::optional<storage::PendingDecision>> p = c_.store->GetPending(event_id);
  if (!p.ok()) return p.status();
  if (!p->has_value() && named != nullptr) {
    // The named task's row of a task group's decision.
    p = c_.store->GetPending(GroupRowId(event_id, named->id()));
    if (!p.ok()) return p.status();
  }
  if (!p->has_value()) return absl::OkStatus();
  std::shared_ptr<const ModelState> model = c_.models.ById((*p)->model_id());
  if (model == nullptr) return absl::OkStatus();
  const auto& spec = model->spec();
  if (reward < spec.reward_min() || reward > spec.reward_max()) {
    *rejected = RewardVerdict{RewardVerdictKind::kInvalid,
                              absl::StrCat("reward ", reward, " is outside the model's range [",
                                           spec.reward_min(), ", ", spec.reward_max(), "]"),
                              model};
  }
  return absl::OkStatus();
}

absl::Status Replica::CheckUnused(std::string_view id, std::string_view named) {
  absl::StatusOr<bool> stored = c_.log->Stored(std::string(id));
  if (!stored.ok()) return stored.status();
  if (*stored) {
    return absl::AlreadyExistsError(
        absl::StrCat("event_id \"", bandit::Sv(named), "\" was already used"));
  }
  return absl::OkStatus();
}

absl::Status Replica::PublishDecisionRecord(std::string_view subject, std::string_view event_id,
                                            std::string_view data) {
  absl::StatusOr<PublishAck> ack =
      Publish(subject, absl::StrCat("d:", bandit::Sv(event_id)), data, /*derive=*/true);
  if (!ack.ok()) return ack.status();
  NoteKnown(ack->sequence);
  if (ack->duplicate) {
    return absl::AlreadyExistsError(absl::StrCat("event_id \"", bandit::Sv(event_id),
                                                 "\" was already used (stream sequence ",
                                                 ack->sequence, ")"));
  }
  return absl::OkStatus();
}

absl::StatusOr<Replica::Result> Replica::PublishAdmin(std::string_view subject,
                                                      std::string_view rpc,
                                                      const std::string& data) {
  auto r = PublishAndWait(subject, absl::StrCat("m:", RandomId()), data);
  if (!r.ok()) return r.status();
  if (!r->second.has_value()) {
    return absl::AbortedError(absl::StrCat(bandit::Sv(rpc), ": outcome no longer known"));
  }
  if (!r->second->status.ok()) return r->second->status;
  return *std::move(r->second);
}

absl::Status Replica::PublishDecision(const storage::PendingDecision& pending, bool client_id) {
  // As the embedded log: the lag first, then the id (nothing is published when refused).
  if (absl::Status s = CheckLag(); !s.ok()) return s;
  if (client_id) {
    if (absl::Status s = CheckUnused(pending.event_id(), pending.event_id()); !s.ok()) return s;
  }
  // The publisher's wall clock moves the log clock; the core's clock is the log clock.
  storage::PendingDecision record = pending;
  record.set_decision_time_us(WallClockMicros());
  return PublishDecisionRecord(kDecisionSubject, pending.event_id(), record.SerializeAsString());
}

absl::StatusOr<RewardVerdict> Replica::PublishReward(std::string_view event_id, double reward,
                                                     const ModelState* model) {
  std::optional<RewardVerdict> rejected;
  if (absl::Status s = PreCheckReward(event_id, reward, false, model, &rejected); !s.ok()) return s;
  if (rejected.has_value()) {
    CountRewardVerdict(c_.counters, *rejected);
    return *std::move(rejected);
  }
  // Every other verdict comes from the log, so a lagging replica refuses them all (the
  // embedded log answers duplicate / unknown / late without a lag check: it logs nothing).
  if (absl::Status s = CheckLag(); !s.ok()) return s;
  storage::LogEvent e;
  e.set_type(records::REWARD);
  e.set_event_id(std::string(event_id));
  e.set_model_id(model != nullptr ? model->id() : 0);
  e.set_reward(reward);
  e.set_time_us(WallClockMicros());
  // Per task: a task group's decision takes one reward per task under one event id.
  std::string message_id = absl::StrCat("r:", bandit::Sv(event_id));
  if (model != nullptr) absl::StrAppend(&message_id, ":", model->id());
  auto r = PublishAndWait(kRewardSubject, std::move(message_id), e.SerializeAsString());
  if (!r.ok()) return r.status();
  const PublishAck& ack = r->first;
  if (!r->second.has_value() || !r->second->verdict.has_value()) {
    RewardVerdict v{RewardVerdictKind::kDuplicate, "", nullptr};
    CountRewardVerdict(c_.counters, v);
    return v;
  }
  RewardVerdict v = *r->second->verdict;
  if (ack.duplicate) {
    // A retry the stream deduplicated: the first copy's verdict, counted server-wide only
    // (the model's counters are the stream's, the same on every replica).
    if (v.kind == RewardVerdictKind::kAccepted) v.kind = RewardVerdictKind::kDuplicate;
    RewardVerdict counted = v;
    counted.model = nullptr;
    CountRewardVerdict(c_.counters, counted);
  }
  return v;
}

absl::StatusOr<RewardVerdict> Replica::PublishActivate(std::string_view event_id,
                                                       const ModelState* model) {
  if (absl::Status s = CheckLag(); !s.ok()) return s;
  storage::LogEvent e;
  e.set_type(records::ACTIVATE);
  e.set_event_id(std::string(event_id));
  e.set_model_id(model != nullptr ? model->id() : 0);
  e.set_time_us(WallClockMicros());
  auto r = PublishAndWait(kActivateSubject, absl::StrCat("a:", bandit::Sv(event_id)), e.SerializeAsString());
  if (!r.ok()) return r.status();
  if (!r->second.has_value() || !r->second->verdict.has_value()) {
    return RewardVerdict{RewardVerdictKind::kDuplicate, "", nullptr};
  }
  RewardVerdict v = *r->second->verdict;
  if (r->first.duplicate && v.kind == RewardVerdictKind::kAccepted) {
    v.kind = RewardVerdictKind::kDuplicate;
  }
  return v;
}

absl::StatusOr<bandit::v1::Model> Replica::CreateModel(const bandit::v1::CreateModelRequest& req) {
  absl::StatusOr<Result> r = PublishAdmin(kCreateModelSubject, "CreateModel", req.SerializeAsString());
  if (!r.ok()) return r.status();
  return *std::move(r->model);
}

absl::StatusOr<bandit::v1::Model> Replica::UpdateModel(const bandit::v1::UpdateModelRequest& req) {
  absl::StatusOr<Result> r = PublishAdmin(kUpdateModelSubject, "UpdateModel", req.SerializeAsString());
  if (!r.ok()) return r.status();
  return *std::move(r->model);
}

absl::Status Replica::DeleteModel(const bandit::v1::DeleteModelRequest& req) {
  return PublishAdmin(kDeleteModelSubject, "DeleteModel", req.SerializeAsString()).status();
}

absl::Status Replica::PublishGroupDecision(const std::vector<storage::PendingDecision>& rows,
                                           std::string_view event_id, bool client_id) {
  if (absl::Status s = CheckLag(); !s.ok()) return s;
  if (client_id) {
    // What this replica already holds under the id or any of its rows (the stream decides the
    // rest: a duplicate PubAck below, or the applier ignoring a reuse after the window).
    for (size_t i = 0; i <= rows.size(); ++i) {
      const std::string id = i < rows.size() ? rows[i].event_id() : std::string(event_id);
      if (absl::Status s = CheckUnused(id, event_id); !s.ok()) return s;
    }
  }
  std::string data;
  {
    google::protobuf::io::StringOutputStream out(&data);
    const int64_t now = WallClockMicros();  // the publisher's clock moves the log clock
    for (storage::PendingDecision row : rows) {
      row.set_decision_time_us(now);
      google::protobuf::util::SerializeDelimitedToZeroCopyStream(row, &out);
    }
  }
  return PublishDecisionRecord(kGroupDecisionSubject, event_id, data);
}

absl::StatusOr<bandit::v1::ImportModelResponse> Replica::ImportModel(
    const bandit::v1::ImportModelRequest& req) {
  const std::string data = req.SerializeAsString();
  if (static_cast<int64_t>(data.size()) > config_.import_buffer_bytes()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "snapshot: the request is ", data.size(), " bytes, more than the replicas buffer "
        "(replicated_log.import_buffer_bytes ", config_.import_buffer_bytes(), ")"));
  }
  const std::vector<std::string> chunks =
      SplitIntoChunks(data, static_cast<size_t>(config_.import_chunk_bytes()));
  ChunkId id{RandomId(), 0, static_cast<uint32_t>(chunks.size())};
  if (chunks.size() > kMaxImportChunks) {
    return absl::InvalidArgumentError(absl::StrCat(
        "snapshot: the request needs ", chunks.size(), " chunks of import_chunk_bytes, more than ",
        kMaxImportChunks));
  }
  // In order, each acknowledged before the next (the applier requires it); a chunk is retried
  // with its message id, so the stream keeps one copy.
  for (uint32_t i = 0; i + 1 < id.count; ++i) {
    id.index = i;
    absl::StatusOr<PublishAck> ack;
    for (int attempt = 0; attempt < kChunkPublishAttempts; ++attempt) {
      ack = Publish(kImportModelSubject, ChunkMessageId(id), chunks[i], /*derive=*/false);
      if (ack.ok() || !absl::IsUnavailable(ack.status())) break;
    }
    if (!ack.ok()) return ack.status();
    NoteKnown(ack->sequence);
  }
  id.index = id.count - 1;
  auto r = PublishAndWait(kImportModelSubject, ChunkMessageId(id), chunks.back());
  if (!r.ok()) return r.status();
  if (!r->second.has_value()) return absl::AbortedError("ImportModel: outcome no longer known");
  if (!r->second->status.ok()) return r->second->status;
  if (!r->second->import.has_value()) return absl::AbortedError("ImportModel: not applied");
  return *r->second->import;
}

absl::StatusOr<bandit::v1::TaskGroup> Replica::CreateGroup(
    const bandit::v1::CreateGroupRequest& req) {
  absl::StatusOr<Result> r = PublishAdmin(kCreateGroupSubject, "CreateGroup", req.SerializeAsString());
  if (!r.ok()) return r.status();
  return *std::move(r->group);
}

absl::Status Replica::DeleteGroup(const bandit::v1::DeleteGroupRequest& req) {
  return PublishAdmin(kDeleteGroupSubject, "DeleteGroup", req.SerializeAsString()).status();
}

bool Replica::WaitCaughtUp(absl::Duration max_wait) {
  const absl::Time deadline = absl::Now() + max_wait;
  // The target is the sequence of a tick published now, not the stream info's last sequence:
  // every message stored before the call precedes it, while a stream info can be answered by a
  // leader just elected that has not yet applied the newest entries (after a quorum loss, a
  // Drain then reported caught up one record early). A tick is harmless to apply (it moves the
  // log clock to its publisher's time, as the periodic ones do).
  absl::StatusOr<PublishAck> state =
      js_->Publish(config_.stream(), kTickSubject, absl::StrCat("barrier:", RandomId()),
                   absl::StrCat(WallClockMicros()), absl::Milliseconds(config_.publish_timeout_ms()));
  if (!state.ok()) {
    // The cluster cannot say (no leader): wait out max_wait, so a caller polling Drain waits
    // on the server rather than spinning.
    absl::MutexLock lock(&mu_);
    auto stopping = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return stopping_; };
    mu_.AwaitWithDeadline(absl::Condition(&stopping), deadline);
    return false;
  }
  NoteKnown(state->sequence);
  // known_ is at least the barrier, every acknowledged publish of this replica, and the
  // catch-up target (a Drain that reports caught up means serving too).
  const uint64_t target = known_.load();
  {
    absl::MutexLock lock(&mu_);
    auto applied = [this, target]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      return stopping_ || applied_seq_ >= target;
    };
    mu_.AwaitWithDeadline(absl::Condition(&applied), deadline);
    if (applied_seq_ < target) return false;
  }
  const uint64_t visible = c_.log->visible_seq();
  return c_.log->WaitForApplied(visible, std::max(deadline - absl::Now(), absl::ZeroDuration())) >=
         visible;
}

}  // namespace server::replicated
