#include "server/decisions.h"

#include <Eigen/Core>
#include <algorithm>
#include <memory>
#include <string_view>
#include <unordered_set>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/types/span.h"
#include "bandit/features.h"
#include "bandit/policy.h"
#include "bandit/random.h"
#include "server/arm_reads.h"
#include "server/stored_records.h"
#include "spec/request_validation.h"

namespace server {
namespace {

// Per-thread buffers of Choose, so a warmed-up request does not allocate for the math.
struct ChooseScratch {
  Eigen::VectorXd context;
  Eigen::VectorXd arm;
  std::vector<double> arm_features;  // candidate-major, K * arm_feature_dim
  std::vector<double> features;      // dim x cols, column-major
  std::vector<std::shared_ptr<const bandit::Posterior>> holders;
  std::vector<const bandit::Posterior*> posteriors;
  std::unordered_set<std::string_view> seen;
  bandit::Decision decision;
};

ChooseScratch& Scratch() {
  thread_local ChooseScratch scratch;
  return scratch;
}

}  // namespace

std::string Decisions::NewEventId() {
  uint64_t state = salt_ + counter_.fetch_add(1);
  const uint64_t a = bandit::SplitMix64(state);
  const uint64_t b = bandit::SplitMix64(state);
  return absl::StrFormat("%016x%016x", a, b);
}

absl::Status Decisions::Choose(const bandit::v1::ChooseRequest& req,
                               bandit::v1::ChooseResponse* resp) {
  absl::StatusOr<std::shared_ptr<const ModelState>> found =
      core_->models.Find(req.model(), "model");
  if (!found.ok()) return found.status();
  const ModelState& model = **found;
  const bandit::v1::ModelSpec& spec = model.spec();
  const bandit::FeatureLayout& layout = model.layout;
  ChooseScratch& scratch = Scratch();

  // ---- validation, and the request's features into scratch buffers
  scratch.context.resize(layout.context_dim);
  if (absl::Status s =
          spec::FeaturesToVector(req.context(), layout.context_dim, "context", scratch.context);
      !s.ok())
    return s;
  const int k = req.candidates_size();
  if (k == 0) return absl::InvalidArgumentError("candidates must not be empty");
  if (k > spec.max_candidates()) {
    return absl::InvalidArgumentError(
        absl::StrCat("candidates has ", k, " entries, more than the model's max_candidates ",
                     spec.max_candidates()));
  }
  if (req.top_n() < 0) return absl::InvalidArgumentError("top_n must be >= 0");
  const bool client_id = !req.event_id().empty();
  if (client_id) {
    if (absl::Status s = spec::ValidateId(req.event_id(), "event_id"); !s.ok()) return s;
  }
  const int a = layout.arm_feature_dim;
  scratch.seen.clear();
  scratch.arm.resize(a);
  scratch.arm_features.resize(static_cast<size_t>(k) * a);
  for (int i = 0; i < k; ++i) {
    const bandit::v1::Candidate& cand = req.candidates(i);
    if (absl::Status s =
            spec::ValidateId(cand.arm_id(), absl::StrCat("candidates[", i, "].arm_id"));
        !s.ok())
      return s;
    if (!scratch.seen.insert(cand.arm_id()).second) {
      return absl::InvalidArgumentError(
          absl::StrCat("candidates[", i, "].arm_id \"", cand.arm_id(), "\" is duplicated"));
    }
    if (a == 0) {
      if (cand.features().dense_size() > 0 || !cand.features().named().empty()) {
        return absl::InvalidArgumentError(absl::StrCat(
            "candidates[", i, "].features: the model has arm_feature_dim 0 (no per-arm features)"));
      }
      continue;
    }
    if (absl::Status s = spec::FeaturesToVector(
            cand.features(), a, absl::StrCat("candidates[", i, "].features"), scratch.arm);
        !s.ok())
      return s;
    std::copy(scratch.arm.data(), scratch.arm.data() + a,
              scratch.arm_features.begin() + static_cast<ptrdiff_t>(i) * a);
  }

  // ---- x for every candidate, and their posteriors
  const int cols = bandit::FeatureColumns(layout, k);
  scratch.features.resize(static_cast<size_t>(layout.dim()) * cols);
  Eigen::Map<Eigen::MatrixXd> x(scratch.features.data(), layout.dim(), cols);
  bandit::BuildFeatures(layout, absl::MakeConstSpan(scratch.context.data(), layout.context_dim),
                        scratch.arm_features, k, x);
  // The decision time: arms are scored as of it (forgetting reaches arms nobody chose lately).
  const int64_t now = core_->clock();
  scratch.holders.resize(k);
  scratch.posteriors.resize(k);
  for (int i = 0; i < k; ++i) {
    absl::StatusOr<std::shared_ptr<const bandit::Posterior>> p =
        ReadArm(*core_->store, *core_->cache, model, req.candidates(i).arm_id(), now);
    if (!p.ok()) return p.status();
    scratch.holders[i] = *std::move(p);
    scratch.posteriors[i] = scratch.holders[i].get();
  }

  // ---- the policy
  std::string event_id = client_id ? req.event_id() : NewEventId();
  bandit::Candidates candidates{x, scratch.posteriors, model.runtime->decisions.load()};
  bandit::Rng rng(spec.seed(), event_id);
  bandit::Decision& d = scratch.decision;
  model.policy->Choose(candidates, rng, &d);

  // ---- the durable append, then the answer
  storage::PendingDecision pending;
  pending.set_model_id(model.id());
  pending.set_model(model.name());
  pending.set_event_id(event_id);
  pending.set_decision_time_us(now);
  pending.set_deadline_us(now + model.reward_window_us);
  pending.mutable_context()->Add(scratch.context.data(),
                                 scratch.context.data() + layout.context_dim);
  for (int i = 0; i < k; ++i) pending.add_candidate_arms(req.candidates(i).arm_id());
  pending.mutable_arm_features()->Add(scratch.arm_features.begin(), scratch.arm_features.end());
  pending.set_chosen_index(d.chosen);
  pending.set_propensity(d.propensity);
  pending.set_policy(ToStoredPolicy(spec.policy()));
  pending.set_model_version(model.version());
  // Learned at once with this reward (stored, so the correction is exact; see learner_batch.h).
  double imputed = spec.default_reward();
  if (spec.imputation() == bandit::v1::IMPUTE_PREDICTED_MEAN) {
    const double mean =
        scratch.posteriors[d.chosen]->Mean(x.col(bandit::FeatureColumn(layout, d.chosen)));
    imputed = std::clamp(mean, spec.reward_min(), spec.reward_max());
  }
  pending.set_imputed_reward(imputed);
  pending.set_deferred(req.defer_learning());
  if (absl::Status s = core_->log->AppendDecision(pending, client_id); !s.ok()) return s;
  model.runtime->decisions.fetch_add(1);
  core_->counters.choose.fetch_add(1);

  resp->set_event_id(std::move(event_id));
  resp->set_arm_id(req.candidates(d.chosen).arm_id());
  resp->set_propensity(d.propensity);
  resp->set_model_version(model.version());
  const int n = req.top_n() > 0 ? std::min(req.top_n(), k) : k;
  for (int i = 0; i < n; ++i) {
    const bandit::ArmScore& s = d.ranking[i];
    bandit::v1::ArmRanking* r = resp->add_ranking();
    r->set_arm_id(req.candidates(s.index).arm_id());
    r->set_mean(s.mean);
    r->set_sd(s.sd);
    r->set_score(s.score);
  }
  return absl::OkStatus();
}

}  // namespace server
