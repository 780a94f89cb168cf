#include "server/learner_batch.h"

#include <cmath>
#include <cstdio>

#include "absl/strings/str_cat.h"
#include "absl/types/span.h"
#include "bandit/features.h"
#include "server/stored_records.h"

namespace server {
namespace {

namespace records = ::bandit::storage::v1;

// A stored decision row (pending, or in the decision log) the learner can apply: sizes match the
// model's layout. A row that fails (a bug or a corrupt value) is dropped and counted rather than
// wedging the log.
template <typename Row>
bool FitsModel(const Row& p, const bandit::FeatureLayout& layout) {
  const int k = p.candidate_arms_size();
  return k >= 1 && p.chosen_index() >= 0 && p.chosen_index() < k &&
         p.context_size() == layout.context_dim &&
         static_cast<int64_t>(p.arm_features_size()) ==
             static_cast<int64_t>(k) * layout.arm_feature_dim;
}

// Whether the decision is already in its arm's posterior (with p.imputed_reward()).
bool LearnedAtOnce(const storage::PendingDecision& p) {
  return p.has_imputed_reward() && (!p.deferred() || p.activated());
}

// x of the chosen candidate (decision and decision-log rows share these fields).
template <typename Row>
Eigen::VectorXd ChosenFeatures(const bandit::FeatureLayout& layout, const Row& row) {
  const Eigen::MatrixXd x =
      bandit::BuildFeatures(layout, absl::MakeConstSpan(row.context().data(), row.context_size()),
                            absl::MakeConstSpan(row.arm_features().data(), row.arm_features_size()),
                            row.candidate_arms_size());
  return x.col(bandit::FeatureColumn(layout, row.chosen_index()));
}

}  // namespace

LearnerBatch::LearnerBatch(storage::Store* store, const ModelRegistry* models,
                           ServerCounters* counters, Clock clock)
    : store_(store),
      models_(models),
      counters_(counters),
      clock_(std::move(clock)),
      now_us_(clock_()),
      batch_(store->NewBatch()) {}

absl::StatusOr<LearnerBatch::ModelWork*> LearnerBatch::WorkFor(
    const std::shared_ptr<const ModelState>& model) {
  auto it = work_.find(model->id());
  if (it != work_.end()) return &it->second;
  absl::StatusOr<storage::ModelCounters> c = store_->GetCounters(model->id());
  if (!c.ok()) return c.status();
  ModelWork& w = work_[model->id()];
  w.model = model;
  w.counters = *c;
  w.counters.set_learned(DecisionsLearned(w.counters));
  return &w;
}

absl::StatusOr<std::optional<storage::PendingDecision>> LearnerBatch::Pending(
    const std::string& id) {
  auto it = pending_.find(id);
  if (it != pending_.end()) return it->second;
  absl::StatusOr<std::optional<storage::PendingDecision>> p = store_->GetPending(id);
  if (!p.ok()) return p.status();
  pending_.emplace(id, *p);
  return p;
}

absl::StatusOr<bandit::Posterior*> LearnerBatch::Arm(const ModelState& model,
                                                     const std::string& arm) {
  auto key = std::make_pair(model.id(), arm);
  auto it = arms_.find(key);
  if (it != arms_.end()) return &it->second;
  // Base state from the store only; a read error fails the batch (nothing is written).
  absl::StatusOr<std::optional<bandit::Posterior>> stored = store_->GetArm(model.id(), arm);
  if (!stored.ok()) return stored.status();
  if (stored->has_value() && (*stored)->dim() != model.layout.dim()) {
    return absl::DataLossError(absl::StrCat("arm \"", arm, "\" of model \"", model.name(),
                                            "\" has a stored posterior of dimension ",
                                            (*stored)->dim()));
  }
  if (!stored->has_value()) ++new_arms_[model.id()];  // Finish writes it: one more stored arm
  it = arms_.emplace(key, stored->has_value() ? **std::move(stored) : *model.prior).first;
  return &it->second;
}

namespace {

bandit::RegretSample SampleOf(const storage::PendingDecision& p, Eigen::MatrixXd x, double r,
                              bool final) {
  bandit::RegretSample sample;
  sample.time = p.decision_time_us() * 1e-6;
  sample.arms.assign(p.candidate_arms().begin(), p.candidate_arms().end());
  sample.features = std::move(x);
  sample.chosen = p.chosen_index();
  sample.propensity = p.propensity();
  sample.reward = r;
  sample.reward_final = final;
  return sample;
}

}  // namespace

absl::Status LearnerBatch::Learn(ModelWork& w, storage::PendingDecision& p, double r, bool final) {
  const ModelState& model = *w.model;
  absl::StatusOr<bandit::Posterior*> arm = Arm(model, p.candidate_arms(p.chosen_index()));
  if (!arm.ok()) return arm.status();
  Eigen::MatrixXd x = bandit::BuildFeatures(
      model.layout, absl::MakeConstSpan(p.context().data(), p.context_size()),
      absl::MakeConstSpan(p.arm_features().data(), p.arm_features_size()), p.candidate_arms_size());
  (*arm)->Update(x.col(bandit::FeatureColumn(model.layout, p.chosen_index())), r, 1.0,
                 p.decision_time_us() * 1e-6);
  counters_->learner_lag.Record(now_us_ - p.decision_time_us());

  bandit::RegretSample sample = SampleOf(p, std::move(x), r, final);
  sample.index = w.counters.learned();
  if (!final) {
    // Finalised later with the real reward: the row remembers which sample is its own.
    p.set_regret_index(sample.index);
    batch_.PutPending(p);
    pending_[p.event_id()] = p;
  }
  w.samples.push_back(std::move(sample));
  w.counters.set_learned(w.counters.learned() + 1);
  return absl::OkStatus();
}

void LearnerBatch::FinaliseSample(ModelWork& w, const storage::PendingDecision& p, double r) {
  if (!p.has_regret_index()) return;
  const int64_t index = p.regret_index();
  if (!w.samples.empty() && index >= w.samples.front().index) {
    // Observed in this batch: not yet in the estimator, so finalise the new sample itself.
    bandit::RegretSample& s = w.samples[static_cast<size_t>(index - w.samples.front().index)];
    s.reward = r;
    s.reward_final = true;
    return;
  }
  const Eigen::MatrixXd x = bandit::BuildFeatures(
      w.model->layout, absl::MakeConstSpan(p.context().data(), p.context_size()),
      absl::MakeConstSpan(p.arm_features().data(), p.arm_features_size()), p.candidate_arms_size());
  Finalised f{index, p.imputed_reward(), r, SampleOf(p, x, r, /*final=*/true)};
  f.sample.index = index;
  w.finalised.push_back(std::move(f));
}

absl::Status LearnerBatch::CorrectArm(ModelWork& w, const storage::PendingDecision& p, double r_old,
                                      double r_new) {
  if (r_old == r_new) return absl::OkStatus();
  absl::StatusOr<bandit::Posterior*> arm = Arm(*w.model, p.candidate_arms(p.chosen_index()));
  if (!arm.ok()) return arm.status();
  (*arm)->Correct(ChosenFeatures(w.model->layout, p), r_old, r_new, 1.0,
                  p.decision_time_us() * 1e-6);
  return absl::OkStatus();
}

void LearnerBatch::Finalize(const ModelState& model, const storage::PendingDecision& p,
                            double reward, records::OutcomeKind kind) {
  batch_.DeletePending(p);
  pending_[p.event_id()] = std::nullopt;
  records::OutcomeRecord outcome;
  outcome.set_model_id(model.id());
  outcome.set_outcome(kind);
  const int64_t at_us = FinalizeTime();
  outcome.set_finalize_time_us(at_us);
  outcome.set_decision_time_us(p.decision_time_us());
  records::DecisionLogRecord record = MakeDecisionLogRecord(p, reward, kind, at_us);
  batch_.PutOutcome(p.event_id(), outcome);
  batch_.PutDecisionRecord(model.id(), at_us, record);
  finalized_[p.event_id()] = {outcome, std::move(record)};
}

absl::Status LearnerBatch::Apply(const storage::LogEvent& e) {
  event_us_ = e.time_us();
  std::shared_ptr<const ModelState> model = models_->ById(e.model_id());
  const bool finalizing = e.type() == records::REWARD || e.type() == records::EXPIRE;
  if (finalizing) finalized_ids_.push_back(e.event_id());
  absl::StatusOr<std::optional<storage::PendingDecision>> found = Pending(e.event_id());
  if (!found.ok()) return found.status();
  if (model == nullptr) {
    // The model was deleted: nothing to learn; its rows leave with their finalisation.
    if (finalizing && found->has_value()) {
      batch_.DeletePending(**found);
      pending_[e.event_id()] = std::nullopt;
    }
    return absl::OkStatus();
  }
  absl::StatusOr<ModelWork*> wp = WorkFor(model);
  if (!wp.ok()) return wp.status();
  ModelWork& w = **wp;
  storage::ModelCounters& c = w.counters;
  if (e.type() == records::DECISION) c.set_decisions(c.decisions() + 1);
  if (!found->has_value()) {
    if (e.type() == records::REWARD) return ApplyLateReward(w, e);
    return absl::OkStatus();  // finalised earlier (e.g. an EXPIRE after its REWARD)
  }
  storage::PendingDecision& p = **found;
  if (!FitsModel(p, model->layout)) {
    counters_->CountError(ErrorKind::kCorruptPending);
    std::fprintf(stderr, "learner: pending decision \"%s\" does not fit model \"%s\"; dropped\n",
                 p.event_id().c_str(), model->name().c_str());
    if (finalizing) {
      batch_.DeletePending(p);
      pending_[p.event_id()] = std::nullopt;
    }
    return absl::OkStatus();
  }
  const double default_reward = model->spec().default_reward();
  switch (e.type()) {
    case records::DECISION:
      if (p.has_imputed_reward() && !p.deferred()) {
        return Learn(w, p, p.imputed_reward(), /*final=*/false);
      }
      return absl::OkStatus();
    case records::ACTIVATE:
      if (!p.deferred() || p.activated()) return absl::OkStatus();
      p.set_activated(true);
      return Learn(w, p, p.imputed_reward(), /*final=*/false);  // rewrites the row
    case records::REWARD: {
      const double r = e.reward();
      absl::Status s = absl::OkStatus();
      if (LearnedAtOnce(p)) {
        s = CorrectArm(w, p, p.imputed_reward(), r);
        FinaliseSample(w, p, r);
      } else {
        s = Learn(w, p, r, /*final=*/true);
      }
      if (!s.ok()) return s;
      c.set_rewarded(c.rewarded() + 1);
      c.set_reward_sum(c.reward_sum() + r);
      Finalize(*model, p, r, records::REWARDED);
      return absl::OkStatus();
    }
    case records::EXPIRE: {
      if (p.deferred() && !p.activated()) {
        c.set_dropped(c.dropped() + 1);
        Finalize(*model, p, default_reward, records::DROPPED);
        return absl::OkStatus();
      }
      absl::Status s = absl::OkStatus();
      if (LearnedAtOnce(p)) {
        s = CorrectArm(w, p, p.imputed_reward(), default_reward);
        FinaliseSample(w, p, default_reward);
      } else {
        s = Learn(w, p, default_reward, /*final=*/true);
      }
      if (!s.ok()) return s;
      c.set_defaulted(c.defaulted() + 1);
      c.set_reward_sum(c.reward_sum() + default_reward);
      Finalize(*model, p, default_reward, records::DEFAULTED);
      return absl::OkStatus();
    }
    default:
      return absl::OkStatus();
  }
}

absl::Status LearnerBatch::ApplyLateReward(ModelWork& w, const storage::LogEvent& e) {
  const ModelState& model = *w.model;
  std::optional<std::pair<records::OutcomeRecord, records::DecisionLogRecord>> row;
  if (auto it = finalized_.find(e.event_id()); it != finalized_.end()) {
    row = it->second;
  } else {
    absl::StatusOr<std::optional<records::OutcomeRecord>> o = store_->GetOutcome(e.event_id());
    if (!o.ok()) return o.status();
    if (!o->has_value()) return absl::OkStatus();  // swept by retention meanwhile
    absl::StatusOr<std::optional<records::DecisionLogRecord>> r =
        store_->GetDecisionRecord(model.id(), (*o)->finalize_time_us(), e.event_id());
    if (!r.ok()) return r.status();
    if (!r->has_value()) return absl::OkStatus();
    row.emplace(**o, **r);
  }
  auto& [outcome, record] = *row;
  if (outcome.outcome() != records::DEFAULTED) return absl::OkStatus();  // only defaulted ones
  if (!FitsModel(record, model.layout)) {
    counters_->CountError(ErrorKind::kCorruptPending);
    return absl::OkStatus();
  }
  absl::StatusOr<bandit::Posterior*> arm = Arm(model, record.chosen_arm());
  if (!arm.ok()) return arm.status();
  const double r = e.reward();
  (*arm)->Correct(ChosenFeatures(model.layout, record), record.reward(), r, 1.0,
                  TimestampMicros(record.decision_time()) * 1e-6);
  storage::ModelCounters& c = w.counters;
  c.set_late_learned(c.late_learned() + 1);
  c.set_reward_sum(c.reward_sum() + (r - record.reward()));
  record.set_reward(r);
  record.set_outcome(records::LATE_REWARDED);
  outcome.set_outcome(records::LATE_REWARDED);
  batch_.PutOutcome(e.event_id(), outcome);
  batch_.PutDecisionRecord(model.id(), outcome.finalize_time_us(), record);
  finalized_[e.event_id()] = {outcome, record};
  return absl::OkStatus();
}

absl::Status LearnerBatch::FoldRuntimeCounters(bool all) {
  for (const auto& model : models_->All()) {
    RuntimeCounters& rc = *model->runtime;
    // Totals, not deltas: storing them twice is harmless, and a failed commit loses nothing.
    if (!rc.dirty.exchange(false) && !all && !work_.contains(model->id())) continue;
    absl::StatusOr<ModelWork*> w = WorkFor(model);
    if (!w.ok()) return w.status();
    storage::ModelCounters& c = (*w)->counters;
    c.set_duplicate_rewards(rc.duplicate.load());
    c.set_unknown_rewards(rc.unknown.load());
    c.set_late_rewards(rc.late.load());
  }
  return absl::OkStatus();
}

absl::Status LearnerBatch::CheckArms() const {
  for (const auto& [key, p] : arms_) {
    if (p.AllFinite()) continue;
    std::shared_ptr<const ModelState> model = models_->ById(key.first);
    return absl::InvalidArgumentError(
        absl::StrCat("arm \"", key.second, "\" of model \"",
                     model != nullptr ? model->name() : absl::StrCat("#", key.first),
                     "\": the update overflowed its posterior (not finite)"));
  }
  return absl::OkStatus();
}

void LearnerBatch::Finish() {
  for (auto& [id, w] : work_) {
    // Every arm read through Arm() is written below; Arm() is only reached with the model's work.
    if (auto it = new_arms_.find(id); it != new_arms_.end()) {
      w.counters.set_stored_arms(w.counters.stored_arms() + it->second);
    }
    batch_.PutCounters(id, w.counters);
    // Regret slots: pure functions of (seed, index), so they can be written before Observe.
    absl::MutexLock tracker_lock(&w.model->regret->mu);
    const bandit::RegretEstimator& est = w.model->regret->estimator;
    const bandit::RegretOptions& ro = est.options();
    // Earlier samples first: a new sample that evicts one of them overwrites its slot below.
    for (const Finalised& f : w.finalised) {
      if (std::optional<int> slot = est.ReservoirSlotHolding(f.index)) {
        batch_.PutRegretSlot(id, storage::RegretPart::kReservoir, *slot, f.sample);
      }
      if (std::optional<int> pos = est.RecentSlotHolding(f.index)) {
        batch_.PutRegretSlot(id, storage::RegretPart::kRecent, *pos, f.sample);
      }
    }
    for (const bandit::RegretSample& s : w.samples) {
      if (std::optional<int> slot =
              bandit::RegretEstimator::ReservoirSlot(ro.seed, s.index, ro.reservoir_size)) {
        batch_.PutRegretSlot(id, storage::RegretPart::kReservoir, *slot, s);
      }
      batch_.PutRegretSlot(id, storage::RegretPart::kRecent,
                           static_cast<int>(s.index % ro.recent_window), s);
    }
  }
  for (auto& [key, posterior] : arms_) {
    if (event_time_) {
      // Canonical derived state (ForReplicatedLog): what any replica decodes from these stats.
      if (absl::StatusOr<bandit::Posterior> canonical = bandit::Posterior::Decode(posterior.Encode());
          canonical.ok()) {
        posterior = *std::move(canonical);
      }
    }
    batch_.PutArm(key.first, key.second, posterior);
  }
}

}  // namespace server
