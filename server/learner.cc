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
  expiry_thread_ = std::thread([this] { ExpiryLoop(); });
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
  const uint64_t cursor = log_->applied_seq();
  std::vector<std::pair<uint64_t, storage::LogEvent>> events;
  // Only below the visible sequence: a decision written later may be committed before an
  // earlier one still in flight.
  const uint64_t visible = log_->visible_seq();
  absl::StatusOr<int> scanned = store_->ScanEvents(cursor, options_.batch_size,
                                                   [&](uint64_t seq, const storage::LogEvent& e) {
                                                     if (seq >= visible) return false;
                                                     events.emplace_back(seq, e);
                                                     return true;
                                                   });
  if (!scanned.ok()) return scanned.status();

  LearnerBatch work(store_, models_, counters_, clock_);
  for (const auto& [seq, e] : events) {
    if (absl::Status s = work.Apply(e); !s.ok()) return s;
  }
  if (absl::Status s = work.FoldRuntimeCounters(fold_all); !s.ok()) return s;
  if (events.empty()) {
    // No event in [cursor, visible): only holes (decision writes that failed). Step over them
    // in memory, so the apply loop waits for the next event instead of spinning.
    if (visible > cursor) log_->MarkApplied(visible, {});
    if (work.empty()) return 0;
  }
  work.Finish();
  uint64_t end = std::max(cursor, events.empty() ? visible : cursor);
  if (!events.empty()) {
    end = events.back().first + 1;
    work.batch().SetLearnerCursor(end);
    work.batch().TrimEvents(cursor, end);
  }
  if (absl::Status s = store_->Commit(work.batch()); !s.ok()) return s;

  for (auto& [key, posterior] : work.arms()) {
    cache_->Put(key.first, key.second,
                std::make_shared<const bandit::Posterior>(std::move(posterior)));
  }
  for (auto& [id, w] : work.work()) {
    if (w.samples.empty() && w.finalised.empty()) continue;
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
  log_->MarkApplied(end, work.finalized_ids());
  batches_.fetch_add(1);
  events_.fetch_add(static_cast<int64_t>(events.size()));
  return static_cast<int>(events.size());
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
  for (const std::string& id : due) {
    absl::StatusOr<std::optional<storage::PendingDecision>> p = store_->GetPending(id);
    if (!p.ok()) return p.status();
    if (!p->has_value()) continue;
    absl::StatusOr<bool> logged = log_->AppendExpire(id, (*p)->model_id(), clock_());
    if (!logged.ok()) {
      if (absl::IsResourceExhausted(logged.status())) break;
      return logged.status();
    }
  }
  return absl::OkStatus();
}

absl::Status Learner::SweepRetention() {
  const int64_t cutoff = clock_() - options_.retention_us;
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
