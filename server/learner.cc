#include "server/learner.h"

#include <chrono>
#include <cstdio>
#include <map>
#include <unordered_map>
#include <unordered_set>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "absl/types/span.h"
#include "bandit/features.h"
#include "server/learner_batch.h"
#include "server/stored_records.h"

namespace server {

namespace records = ::bandit::storage::v1;

Learner::Learner(storage::Store* store, ModelRegistry* models, ArmCache* cache, EventLog* log,
                 ServerCounters* counters, const LearnerOptions& options, Clock clock)
    : store_(store),
      models_(models),
      cache_(cache),
      log_(log),
      counters_(counters),
      options_(options),
      clock_(std::move(clock)) {}

Learner::~Learner() { Stop(); }

void Learner::Start() {
  stop_ = false;
  {
    absl::MutexLock lock(&stop_mu_);
    stopping_ = false;
  }
  apply_thread_ = std::thread([this] { ApplyLoop(); });
  if (!options_.replicated) expiry_thread_ = std::thread([this] { ExpiryLoop(); });
}

void Learner::Stop() {
  stop_ = true;
  {
    absl::MutexLock lock(&stop_mu_);
    stopping_ = true;
  }
  if (apply_thread_.joinable()) apply_thread_.join();
  if (expiry_thread_.joinable()) expiry_thread_.join();
}

absl::Status Learner::Drain() {
  // At least one batch, which stores every model's rejection totals (also with no events).
  bool first = true;
  while (first || log_->applied_seq() < log_->visible_seq()) {
    absl::StatusOr<int> n = ApplyBatch(/*fold_all=*/first);
    if (!n.ok()) return n.status();
    first = false;
    if (*n == 0) break;
  }
  return absl::OkStatus();
}

void Learner::ApplyLoop() {
  while (!stop_) {
    const uint64_t applied = log_->applied_seq();
    if (log_->WaitForEventsAfter(applied, absl::Milliseconds(50)) > applied &&
        options_.batch_delay_us > 0 && !stop_) {
      // Gather a batch (LearnerOptions::batch_delay_us); returns at once when one is visible.
      log_->WaitForEventsAfter(applied + options_.batch_size - 1,
                               absl::Microseconds(options_.batch_delay_us));
    }
    absl::StatusOr<int> n = ApplyBatch(/*fold_all=*/false);
    if (!n.ok()) {
      counters_->CountError(ErrorKind::kLearnerBatch);
      std::fprintf(stderr, "learner: %s\n", n.status().ToString().c_str());
      absl::SleepFor(absl::Milliseconds(100));  // back off; the batch is retried from the cursor
    }
  }
}

absl::StatusOr<int> Learner::ApplyBatch(bool fold_all) {
  absl::MutexLock lock(&apply_mu_);
  // Bisection: the poison lies within the next `window` events; try the first half of them.
  // Each attempt recomputes its batch from the store, so a committed prefix is applied once.
  int window = options_.batch_size;
  int limit = window;
  int consumed = 0;
  for (;;) {
    Attempt a = TryBatch(fold_all, limit);
    if (a.status.ok()) {
      fold_all = false;  // stored by this commit
      consumed += a.events;
      if (limit == window || a.events < limit) return consumed;  // nothing suspect is left
      window -= limit;
      limit = (window + 1) / 2;
      continue;
    }
    if (!a.poison) return a.status;
    if (limit > 1) {
      window = limit;
      limit = (limit + 1) / 2;
      continue;
    }
    if (absl::Status q = Quarantine(a.first_seq, a.first, a.status); !q.ok()) return q;
    return consumed + 1;
  }
}

Learner::Attempt Learner::TryBatch(bool fold_all, int limit) {
  Attempt a;
  const uint64_t cursor = log_->applied_seq();
  std::vector<std::pair<uint64_t, storage::LogEvent>> events;
  // Only below the visible sequence: a decision written later may be committed before an
  // earlier one still in flight.
  const uint64_t visible = log_->visible_seq();
  absl::StatusOr<int> scanned =
      store_->ScanEvents(cursor, limit, [&](uint64_t seq, const storage::LogEvent& e) {
        if (seq >= visible) return false;
        events.emplace_back(seq, e);
        return true;
      });
  if (!scanned.ok()) {
    a.status = scanned.status();
    return a;
  }
  if (!events.empty()) {
    a.first_seq = events.front().first;
    a.first = events.front().second;
  }
  // Failures of the events themselves (not of the store's availability) are the events' fault.
  auto from_events = [&a](absl::Status s) {
    a.poison = absl::IsDataLoss(s) || absl::IsInvalidArgument(s);
    a.status = std::move(s);
    return a;
  };

  LearnerBatch work(store_, models_, counters_, clock_);
  if (options_.replicated) work.ForReplicatedLog();
  for (const auto& [seq, e] : events) {
    if (absl::Status s = work.Apply(e); !s.ok()) return from_events(std::move(s));
  }
  if (absl::Status s = work.CheckArms(); !s.ok()) return from_events(std::move(s));
  if (absl::Status s = work.FoldRuntimeCounters(fold_all); !s.ok()) {
    a.status = std::move(s);
    return a;
  }
  if (events.empty()) {
    // No event in [cursor, visible): only holes (decision writes that failed). Step over them
    // in memory, so the apply loop waits for the next event instead of spinning.
    if (visible > cursor) log_->MarkApplied(visible, {});
    if (work.empty()) return a;
  }
  work.Finish();
  uint64_t end = std::max(cursor, events.empty() ? visible : cursor);
  if (!events.empty()) {
    end = events.back().first + 1;
    work.batch().SetLearnerCursor(end);
    work.batch().TrimEvents(cursor, end);
  }
  if (absl::Status s = store_->Commit(work.batch()); !s.ok()) {
    a.status = std::move(s);
    return a;
  }

  for (auto& [key, posterior] : work.arms()) {
    cache_->Put(key.first, key.second,
                std::make_shared<const bandit::Posterior>(std::move(posterior)));
  }
  for (auto& [id, w] : work.work()) {
    if (!w.samples.empty() || !w.finalised.empty()) {
      absl::MutexLock tracker_lock(&w.model->regret->mu);
      for (const LearnerBatch::Finalised& f : w.finalised) {
        w.model->regret->estimator.Finalise(f.index, f.r_old, f.r_new);
      }
      for (bandit::RegretSample& s : w.samples) {
        // In order by construction (indices come from the committed counters); a refusal is a
        // bug, counted and reported, and the estimate then skips the sample.
        if (absl::Status o = w.model->regret->estimator.Observe(std::move(s)); !o.ok()) {
          counters_->CountError(ErrorKind::kRegretObserve);
          std::fprintf(stderr, "learner: %s\n", o.ToString().c_str());
        }
      }
    }
    // GetRegret's cached estimate is stale now. Bumped after the estimator and the arms
    // changed, so an estimate that read the new generation sees both.
    w.model->regret->generation.fetch_add(1);
  }
  log_->MarkApplied(end, work.finalized_ids());
  batches_.fetch_add(1);
  events_.fetch_add(static_cast<int64_t>(events.size()));
  a.events = static_cast<int>(events.size());
  return a;
}

absl::Status Learner::Quarantine(uint64_t seq, const storage::LogEvent& e,
                                 const absl::Status& why) {
  const uint64_t cursor = log_->applied_seq();
  storage::QuarantinedEvent q;
  q.set_seq(seq);
  *q.mutable_event() = e;
  q.set_reason(why.ToString());
  q.set_quarantine_time_us(clock_());
  storage::Batch batch = store_->NewBatch();
  batch.PutQuarantined(q);
  batch.SetLearnerCursor(seq + 1);
  batch.TrimEvents(cursor, seq + 1);
  // The event's decision is dropped with it: were its pending row kept, its expiry (or the next
  // event of it) would be applied against state that lacks this event, or be poison in turn and
  // be logged again at every expiry scan. A corrupt row (DATA_LOSS) cannot be read to delete it
  // and stays; availability errors are retried.
  absl::StatusOr<std::optional<storage::PendingDecision>> pending = store_->GetPending(e.event_id());
  if (!pending.ok() && !absl::IsDataLoss(pending.status())) return pending.status();
  const bool drop = pending.ok() && pending->has_value();
  if (drop) batch.DeletePending(**pending);
  if (std::shared_ptr<const ModelState> model = models_->ById(e.model_id());
      model != nullptr && (drop || e.type() == records::DECISION)) {
    // The decision was made (answered to a client) and is dropped: keep pending = decisions -
    // finalised - dropped true.
    absl::StatusOr<storage::ModelCounters> c = store_->GetCounters(model->id());
    if (!c.ok() && !absl::IsDataLoss(c.status())) return c.status();
    if (c.ok()) {
      if (e.type() == records::DECISION) c->set_decisions(c->decisions() + 1);
      if (drop) c->set_dropped(c->dropped() + 1);
      batch.PutCounters(model->id(), *c);
    }
  }
  if (absl::Status s = store_->Commit(batch); !s.ok()) return s;
  counters_->CountError(ErrorKind::kLearnerPoison);
  quarantined_.fetch_add(1);
  std::fprintf(stderr,
               "learner: event %llu (type %d, event id \"%s\", model %llu) quarantined, never "
               "applied%s: %s\n",
               static_cast<unsigned long long>(seq), static_cast<int>(e.type()),
               e.event_id().c_str(), static_cast<unsigned long long>(e.model_id()),
               drop ? ", its decision dropped" : "", why.ToString().c_str());
  const bool finalizing = drop || e.type() == records::REWARD || e.type() == records::EXPIRE;
  log_->MarkApplied(seq + 1, finalizing ? std::vector<std::string>{e.event_id()}
                                        : std::vector<std::string>{});
  return absl::OkStatus();
}

void Learner::ExpiryLoop() {
  while (!stop_) {
    {
      // Wakes early when Stop() is called, so shutdown never waits out the interval.
      absl::MutexLock lock(&stop_mu_);
      auto stopping = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(stop_mu_) { return stopping_; };
      stop_mu_.AwaitWithTimeout(absl::Condition(&stopping),
                                absl::Milliseconds(options_.expiry_interval_ms));
      if (stopping_) break;
    }
    if (absl::Status s = ExpireDue(); !s.ok()) {
      counters_->CountError(ErrorKind::kExpiryScan);
      std::fprintf(stderr, "expiry: %s\n", s.ToString().c_str());
    }
    const int64_t now = clock_();
    if (now - last_sweep_us_ > 60LL * 1000000) {
      last_sweep_us_ = now;
      if (absl::Status s = SweepRetention(); !s.ok()) {
        counters_->CountError(ErrorKind::kRetentionSweep);
        std::fprintf(stderr, "retention: %s\n", s.ToString().c_str());
      }
    }
  }
}

absl::Status Learner::ExpireDue() {
  const int64_t now = clock_();
  std::vector<std::string> due;
  absl::StatusOr<int> n = store_->ScanDeadlines(now, 10000, [&](int64_t, std::string_view id) {
    due.emplace_back(id);
    return true;
  });
  if (!n.ok()) return n.status();
  // Logged in chunks, each one commit under one hold of the event log's lock (one commit per
  // expiry kept the sweep at a few thousand per second, each taking the lock Choose needs).
  std::vector<EventLog::DueExpiry> chunk;
  for (size_t i = 0; i < due.size(); ++i) {
    absl::StatusOr<std::optional<storage::PendingDecision>> p = store_->GetPending(due[i]);
    if (!p.ok()) return p.status();
    if (p->has_value()) chunk.push_back({std::move(due[i]), (*p)->model_id()});
    if (chunk.size() < EventLog::kMaxExpiryBatch && i + 1 < due.size()) continue;
    if (chunk.empty()) continue;
    absl::StatusOr<int> logged = log_->AppendExpiries(chunk, clock_());
    if (!logged.ok()) {
      if (absl::IsResourceExhausted(logged.status())) break;
      return logged.status();
    }
    chunk.clear();
  }
  return absl::OkStatus();
}

absl::Status Learner::SweepRetention() {
  return SweepRetentionBefore(clock_() - options_.retention_us);
}

absl::Status Learner::SweepRetentionBefore(int64_t cutoff) {
  for (const auto& model : models_->All()) {
    storage::Batch batch = store_->NewBatch();
    absl::Status s =
        store_->ScanDecisions(model->id(), std::numeric_limits<int64_t>::min(), cutoff,
                              [&](const storage::DecisionLogRecord& r) {
                                const int64_t us = TimestampMicros(r.finalize_time());
                                batch.DeleteDecisionRecord(model->id(), us, r.event_id());
                                batch.DeleteOutcome(r.event_id());
                                return batch.Count() < 20000;
                              });
    if (!s.ok()) return s;
    if (batch.Count() > 0) {
      if (absl::Status c = store_->Commit(batch); !c.ok()) return c;
    }
  }
  return absl::OkStatus();
}

}  // namespace server
