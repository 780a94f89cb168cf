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
#include "server/stored_records.h"

namespace server {

namespace records = ::bandit::storage::v1;

Learner::Learner(storage::Store* store, ModelRegistry* models, ArmCache* cache, EventLog* log,
                 ServerCounters* counters, const LearnerOptions& options, Clock clock)
    : store_(store), models_(models), cache_(cache), log_(log), counters_(counters),
      options_(options), clock_(std::move(clock)) {}

Learner::~Learner() { Stop(); }

void Learner::Start() {
  stop_ = false;
  apply_thread_ = std::thread([this] { ApplyLoop(); });
  expiry_thread_ = std::thread([this] { ExpiryLoop(); });
}

void Learner::Stop() {
  stop_ = true;
  if (apply_thread_.joinable()) apply_thread_.join();
  if (expiry_thread_.joinable()) expiry_thread_.join();
}

namespace {

// A stored pending decision the learner can apply: sizes match the model's layout. A row that
// fails (a bug or a corrupt value) is dropped and counted rather than wedging the log.
bool PendingFitsModel(const storage::PendingDecision& p, const bandit::FeatureLayout& layout) {
  const int k = p.candidate_arms_size();
  return k >= 1 && p.chosen_index() >= 0 && p.chosen_index() < k &&
         p.context_size() == layout.context_dim &&
         static_cast<int64_t>(p.arm_features_size()) ==
             static_cast<int64_t>(k) * layout.arm_feature_dim;
}

}  // namespace

absl::Status Learner::Drain() {
  while (log_->applied_seq() < log_->end_seq()) {
    absl::StatusOr<int> n = ApplyBatch();
    if (!n.ok()) return n.status();
    if (*n == 0) break;
  }
  return absl::OkStatus();
}

void Learner::ApplyLoop() {
  while (!stop_) {
    log_->WaitForEventsAfter(log_->applied_seq(), absl::Milliseconds(50));
    absl::StatusOr<int> n = ApplyBatch();
    if (!n.ok()) {
      counters_->CountError(ErrorKind::kLearnerBatch);
      std::fprintf(stderr, "learner: %s\n", n.status().ToString().c_str());
      absl::SleepFor(absl::Milliseconds(100));  // back off; the batch is retried from the cursor
    }
  }
}

absl::StatusOr<int> Learner::ApplyBatch() {
  absl::MutexLock lock(&apply_mu_);
  const uint64_t cursor = log_->applied_seq();
  std::vector<std::pair<uint64_t, storage::LogEvent>> events;
  absl::StatusOr<int> scanned =
      store_->ScanEvents(cursor, options_.batch_size, [&](uint64_t seq, const storage::LogEvent& e) {
        events.emplace_back(seq, e);
        return true;
      });
  if (!scanned.ok()) return scanned.status();

  struct ModelWork {
    std::shared_ptr<const ModelState> model;
    storage::ModelCounters counters;
    std::vector<bandit::RegretSample> samples;
  };
  std::unordered_map<uint64_t, ModelWork> work;
  std::map<std::pair<uint64_t, std::string>, bandit::Posterior> arms;
  std::unordered_set<std::string> finalized_here;
  std::vector<std::string> finalized_ids;
  storage::Batch batch = store_->NewBatch();

  auto work_for = [&](const std::shared_ptr<const ModelState>& model) -> absl::StatusOr<ModelWork*> {
    auto it = work.find(model->id());
    if (it != work.end()) return &it->second;
    absl::StatusOr<storage::ModelCounters> c = store_->GetCounters(model->id());
    if (!c.ok()) return c.status();
    ModelWork& w = work[model->id()];
    w.model = model;
    w.counters = *c;
    return &w;
  };

  for (const auto& [seq, e] : events) {
    std::shared_ptr<const ModelState> model = models_->ById(e.model_id());
    if (e.type() == records::DECISION) {
      if (model == nullptr) continue;
      absl::StatusOr<ModelWork*> w = work_for(model);
      if (!w.ok()) return w.status();
      (*w)->counters.set_decisions((*w)->counters.decisions() + 1);
      continue;
    }
    if (e.type() != records::REWARD && e.type() != records::EXPIRE) continue;
    finalized_ids.push_back(e.event_id());
    if (finalized_here.contains(e.event_id())) continue;  // e.g. an EXPIRE after its REWARD
    absl::StatusOr<std::optional<storage::PendingDecision>> pending = store_->GetPending(e.event_id());
    if (!pending.ok()) return pending.status();
    if (!pending->has_value()) continue;  // finalised by an earlier batch
    const storage::PendingDecision& p = **pending;
    finalized_here.insert(e.event_id());
    batch.DeletePending(p);
    if (model == nullptr) continue;  // the model was deleted: nothing to learn
    absl::StatusOr<ModelWork*> wp = work_for(model);
    if (!wp.ok()) return wp.status();
    ModelWork& w = **wp;

    if (!PendingFitsModel(p, model->layout)) {
      counters_->CountError(ErrorKind::kCorruptPending);
      std::fprintf(stderr, "learner: pending decision \"%s\" does not fit model \"%s\"; dropped\n",
                   p.event_id().c_str(), model->name().c_str());
      continue;
    }

    const bool rewarded = e.type() == records::REWARD;
    const double reward = rewarded ? e.reward() : model->spec().default_reward();
    const std::string& arm = p.candidate_arms(p.chosen_index());
    auto key = std::make_pair(model->id(), arm);
    auto it = arms.find(key);
    if (it == arms.end()) {
      // Base state from the store only; a read error fails the batch (nothing is written).
      absl::StatusOr<std::optional<bandit::Posterior>> stored = store_->GetArm(model->id(), arm);
      if (!stored.ok()) return stored.status();
      if (stored->has_value() && (*stored)->dim() != model->layout.dim()) {
        return absl::DataLossError(absl::StrCat("arm \"", arm, "\" of model \"", model->name(),
                                                "\" has a stored posterior of dimension ",
                                                (*stored)->dim()));
      }
      it = arms.emplace(key, stored->has_value() ? **std::move(stored) : *model->prior).first;
    }
    Eigen::MatrixXd x = bandit::BuildFeatures(
        model->layout, absl::MakeConstSpan(p.context().data(), p.context_size()),
        absl::MakeConstSpan(p.arm_features().data(), p.arm_features_size()),
        p.candidate_arms_size());
    const int col = bandit::FeatureColumn(model->layout, p.chosen_index());
    it->second.Update(x.col(col), reward, 1.0, p.decision_time_us() * 1e-6);

    const int64_t now_us = clock_();
    records::OutcomeRecord outcome;
    outcome.set_model_id(model->id());
    outcome.set_outcome(rewarded ? records::REWARDED : records::DEFAULTED);
    outcome.set_finalize_time_us(now_us);
    outcome.set_decision_time_us(p.decision_time_us());
    batch.PutOutcome(p.event_id(), outcome);
    batch.PutDecisionRecord(model->id(), now_us, MakeDecisionLogRecord(p, reward, rewarded, now_us));

    const int64_t index = w.counters.rewarded() + w.counters.defaulted();
    if (rewarded) {
      w.counters.set_rewarded(w.counters.rewarded() + 1);
    } else {
      w.counters.set_defaulted(w.counters.defaulted() + 1);
    }
    w.counters.set_reward_sum(w.counters.reward_sum() + reward);

    bandit::RegretSample sample;
    sample.index = index;
    sample.time = p.decision_time_us() * 1e-6;
    sample.arms.assign(p.candidate_arms().begin(), p.candidate_arms().end());
    sample.features = std::move(x);
    sample.chosen = p.chosen_index();
    sample.propensity = p.propensity();
    sample.reward = reward;
    w.samples.push_back(std::move(sample));
  }

  // Regret slots: pure functions of (seed, index), so they can be written before Observe.
  for (auto& [id, w] : work) {
    absl::MutexLock tracker_lock(&w.model->regret->mu);
    const bandit::RegretOptions& ro = w.model->regret->estimator.options();
    for (const bandit::RegretSample& s : w.samples) {
      if (std::optional<int> slot =
              bandit::RegretEstimator::ReservoirSlot(ro.seed, s.index, ro.reservoir_size)) {
        batch.PutRegretSlot(id, storage::RegretPart::kReservoir, *slot, s);
      }
      batch.PutRegretSlot(id, storage::RegretPart::kRecent,
                          static_cast<int>(s.index % ro.recent_window), s);
    }
  }
  // Fold the RPC path's rejection counts into the persisted counters (also with no events).
  std::vector<std::shared_ptr<const ModelState>> all = models_->All();
  for (const auto& model : all) {
    RuntimeCounters& rc = *model->runtime;
    if (rc.duplicate.load() == 0 && rc.unknown.load() == 0 && rc.late.load() == 0) continue;
    absl::StatusOr<ModelWork*> w = work_for(model);
    if (!w.ok()) return w.status();
    storage::ModelCounters& c = (*w)->counters;
    c.set_duplicate_rewards(c.duplicate_rewards() + rc.duplicate.exchange(0));
    c.set_unknown_rewards(c.unknown_rewards() + rc.unknown.exchange(0));
    c.set_late_rewards(c.late_rewards() + rc.late.exchange(0));
  }
  if (events.empty() && work.empty()) return 0;

  for (const auto& [id, w] : work) batch.PutCounters(id, w.counters);
  for (const auto& [key, posterior] : arms) batch.PutArm(key.first, key.second, posterior);
  uint64_t end = cursor;
  if (!events.empty()) {
    end = events.back().first + 1;
    batch.SetLearnerCursor(end);
    batch.TrimEvents(end);
  }
  if (absl::Status s = store_->Commit(batch); !s.ok()) return s;

  for (auto& [key, posterior] : arms) {
    cache_->Put(key.first, key.second, std::make_shared<const bandit::Posterior>(std::move(posterior)));
  }
  for (auto& [id, w] : work) {
    if (w.samples.empty()) continue;
    absl::MutexLock tracker_lock(&w.model->regret->mu);
    for (bandit::RegretSample& s : w.samples) {
      // In order by construction (indices come from the committed counters); a refusal is a
      // bug, counted and reported, and the estimate then skips the sample.
      if (absl::Status o = w.model->regret->estimator.Observe(std::move(s)); !o.ok()) {
        counters_->CountError(ErrorKind::kRegretObserve);
        std::fprintf(stderr, "learner: %s\n", o.ToString().c_str());
      }
    }
  }
  log_->MarkApplied(end, finalized_ids);
  batches_.fetch_add(1);
  events_.fetch_add(static_cast<int64_t>(events.size()));
  return static_cast<int>(events.size());
}

void Learner::ExpiryLoop() {
  while (!stop_) {
    absl::SleepFor(absl::Milliseconds(options_.expiry_interval_ms));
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
    absl::Status s = store_->ScanDecisions(
        model->id(), std::numeric_limits<int64_t>::min(), cutoff,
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
