#include "server/reports.h"

#include <Eigen/Core>
#include <algorithm>
#include <limits>
#include <optional>
#include <string>
#include <unordered_map>

#include "absl/types/span.h"
#include "bandit/features.h"
#include "server/arm_reads.h"
#include "server/stored_records.h"
#include "spec/request_validation.h"

namespace server {

absl::StatusOr<bandit::v1::GetRegretResponse> Reports::GetRegret(
    const bandit::v1::GetRegretRequest& req, const RegretReuse& reuse, int64_t* estimate_age_us) {
  absl::StatusOr<std::shared_ptr<const ModelState>> found =
      core_->models.Find(req.model(), "model");
  if (!found.ok()) return found.status();
  const ModelState& model = **found;
  absl::StatusOr<storage::ModelCounters> c = core_->store->GetCounters(model.id());
  if (!c.ok()) return c.status();

  const int64_t now = core_->clock();
  // Keep every arm snapshot alive while the estimator reads it. The lookup cannot fail, so
  // the first read error is kept and returned after the estimate.
  std::unordered_map<std::string, std::shared_ptr<const bandit::Posterior>> arms;
  absl::Status read_error;
  bandit::RegretEstimator::PosteriorLookup lookup =
      [&](std::string_view arm) -> const bandit::Posterior* {
    auto it = arms.find(std::string(arm));
    if (it == arms.end()) {
      absl::StatusOr<std::shared_ptr<const bandit::Posterior>> p =
          ReadArm(*core_->store, *core_->cache, model, arm, now);
      if (!p.ok()) {
        read_error.Update(p.status());
        p = model.prior;
      }
      it = arms.emplace(std::string(arm), *std::move(p)).first;
    }
    return it->second.get();
  };
  bandit::RegretEstimate e;
  bool fresh = false;
  int64_t observed = 0;
  // Read before the samples are copied: an estimate stored with it is at least that current.
  const uint64_t generation = model.regret->generation.load();
  {
    absl::MutexLock lock(&model.regret->mu);
    observed = model.regret->estimator.decisions();
  }
  int64_t age_us = 0;
  {
    // Reuse: exact when the learner committed nothing for the model since (no new sample, no
    // finalisation, no posterior change: the same generation, so two replicas at the same
    // position answer the same estimate whenever they are asked); under traffic, within the
    // caller's age and share of decisions (RPC default: 1 s and 1%: the estimate moves less
    // than its interval in that time; with no new decision, only finalisations, it is
    // re-scored, so replicas that stopped taking decisions agree); and whenever another call
    // is re-scoring it already.
    absl::MutexLock lock(&model.regret->cache_mu);
    const int64_t behind = observed - model.regret->cached.decisions;
    const int64_t age = now - model.regret->cached_at_us;
    if (model.regret->cached_at_us >= 0 &&
        (model.regret->cached_generation == generation || model.regret->refreshing ||
         (behind > 0 && age < reuse.max_age_us &&
          static_cast<double>(behind) <=
              reuse.max_behind_fraction * static_cast<double>(observed)))) {
      e = model.regret->cached;
      age_us = std::max<int64_t>(age, 0);
      fresh = true;
    } else {
      model.regret->refreshing = true;
    }
  }
  if (!fresh) {
    // Copy the kept samples under the lock and re-score outside it, so the learner (which
    // feeds the estimator) never waits for a GetRegret.
    std::optional<bandit::RegretEstimator> copy;
    {
      absl::MutexLock lock(&model.regret->mu);
      copy.emplace(model.regret->estimator);
    }
    e = copy->Estimate(lookup, *model.prior);
    absl::MutexLock lock(&model.regret->cache_mu);
    model.regret->refreshing = false;
    if (!read_error.ok()) return read_error;
    model.regret->cached = e;
    model.regret->cached_at_us = now;
    model.regret->cached_generation = generation;
  }
  if (estimate_age_us != nullptr) *estimate_age_us = age_us;
  bandit::v1::GetRegretResponse r;
  r.set_model(model.name());
  const int64_t finalized = c->rewarded() + c->defaulted();
  const int64_t decisions = std::max(model.runtime->decisions.load(), c->decisions());
  r.set_decisions(decisions);
  r.set_rewards_received(c->rewarded());
  r.set_defaulted(c->defaulted());
  r.set_finalized(finalized);
  r.set_pending(decisions - finalized - c->dropped());
  r.set_dropped(c->dropped());
  r.set_late_learned(c->late_learned());
  r.set_learner_lag_p50_ms(core_->counters.learner_lag.QuantileMicros(0.5) / 1000.0);
  r.set_learner_lag_p99_ms(core_->counters.learner_lag.QuantileMicros(0.99) / 1000.0);
  // Running totals (restored from the stored counters at start), so they never go down.
  r.set_duplicate_rewards(model.runtime->duplicate.load());
  r.set_unknown_rewards(model.runtime->unknown.load());
  r.set_late_rewards(model.runtime->late.load());
  r.set_mean_reward(finalized > 0 ? c->reward_sum() / finalized : 0.0);
  r.set_cumulative_regret(e.cumulative);
  r.set_cumulative_regret_lo(e.cumulative_lo);
  r.set_cumulative_regret_hi(e.cumulative_hi);
  r.set_recent_regret_rate(e.recent_rate);
  r.set_recent_regret_rate_lo(e.recent_lo);
  r.set_recent_regret_rate_hi(e.recent_hi);
  r.set_recent_window(e.recent_count);
  for (const bandit::RegretPoint& p : e.series) {
    bandit::v1::RegretPoint* q = r.add_series();
    q->set_decisions(p.decisions);
    q->set_cumulative_regret(p.cumulative);
  }
  return r;
}

absl::StatusOr<bandit::v1::GetArmResponse> Reports::GetArm(const bandit::v1::GetArmRequest& req) {
  absl::StatusOr<std::shared_ptr<const ModelState>> found =
      core_->models.Find(req.model(), "model");
  if (!found.ok()) return found.status();
  const ModelState& model = **found;
  if (absl::Status s = spec::ValidateId(req.arm_id(), "arm_id"); !s.ok()) return s;
  absl::StatusOr<std::shared_ptr<const bandit::Posterior>> found_arm =
      ReadArm(*core_->store, *core_->cache, model, req.arm_id(), core_->clock());
  if (!found_arm.ok()) return found_arm.status();
  const std::shared_ptr<const bandit::Posterior>& p = *found_arm;
  bandit::v1::GetArmResponse r;
  r.set_arm_id(req.arm_id());
  r.set_update_count(p->update_count());
  r.set_weight_sum(p->weight_sum());
  r.set_reward_sum(p->reward_sum());
  r.set_at_prior(p->update_count() == 0);
  r.mutable_theta()->Add(p->theta().data(), p->theta().data() + p->dim());
  const bool has_context = req.context().dense_size() > 0 || !req.context().named().empty() ||
                           req.arm_features().dense_size() > 0 ||
                           !req.arm_features().named().empty();
  if (has_context) {
    const bandit::FeatureLayout& layout = model.layout;
    Eigen::VectorXd context(layout.context_dim), arm(layout.arm_feature_dim);
    if (absl::Status s =
            spec::FeaturesToVector(req.context(), layout.context_dim, "context", context);
        !s.ok())
      return s;
    if (absl::Status s =
            spec::FeaturesToVector(req.arm_features(), layout.arm_feature_dim, "arm_features", arm);
        !s.ok())
      return s;
    const Eigen::MatrixXd x =
        bandit::BuildFeatures(layout, absl::MakeConstSpan(context.data(), context.size()),
                              absl::MakeConstSpan(arm.data(), arm.size()), 1);
    r.set_mean(p->Mean(x.col(0)));
    r.set_sd(p->StdDev(x.col(0)));
  }
  return r;
}

absl::Status Reports::ExportDecisions(
    const bandit::v1::ExportDecisionsRequest& req,
    const std::function<bool(const bandit::v1::DecisionRecord&)>& fn) {
  absl::StatusOr<std::shared_ptr<const ModelState>> found =
      core_->models.Find(req.model(), "model");
  if (!found.ok()) return found.status();
  const int64_t start = req.has_start_time() ? TimestampMicros(req.start_time())
                                             : std::numeric_limits<int64_t>::min();
  const int64_t end =
      req.has_end_time() ? TimestampMicros(req.end_time()) : std::numeric_limits<int64_t>::max();
  if (start > end) return absl::InvalidArgumentError("start_time must not be after end_time");
  return core_->store->ScanDecisions(
      (*found)->id(), start, end,
      [&](const storage::DecisionLogRecord& r) { return fn(ToApiDecisionRecord(r)); });
}

}  // namespace server
