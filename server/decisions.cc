#include "server/decisions.h"

#include <Eigen/Core>
#include <algorithm>
#include <memory>
#include <string_view>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/types/span.h"
#include "bandit/features.h"
#include "bandit/policy.h"
#include "bandit/policy_sharing.h"
#include "bandit/random.h"
#include "server/arm_reads.h"
#include "server/stored_records.h"
#include "server/task_groups.h"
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
  // (arm id, index) of every candidate, sorted to find duplicates without a node per id.
  std::vector<std::pair<std::string_view, int>> ids;
  bandit::Decision decision;
  // Reused (Clear keeps its strings' and repeated fields' capacity), so a warmed-up Choose
  // builds its pending row without allocating.
  storage::PendingDecision pending;
};

ChooseScratch& Scratch() {
  thread_local ChooseScratch scratch;
  return scratch;
}

// The reward a decision is learned with at once, for `model` (stored, so the correction is
// exact; see learner_batch.h).
double ImputedReward(const ModelState& model, const bandit::Posterior& chosen,
                     const Eigen::Ref<const Eigen::VectorXd>& x) {
  const bandit::v1::ModelSpec& spec = model.spec();
  if (spec.imputation() != bandit::v1::IMPUTE_PREDICTED_MEAN) return spec.default_reward();
  return std::clamp(chosen.Mean(x), spec.reward_min(), spec.reward_max());
}

void FillRanking(const bandit::v1::ChooseRequest& req, const std::vector<bandit::ArmScore>& ranking,
                 bandit::v1::ChooseResponse* resp) {
  const int k = req.candidates_size();
  const int n = req.top_n() > 0 ? std::min(req.top_n(), k) : k;
  for (int i = 0; i < n; ++i) {
    const bandit::ArmScore& s = ranking[i];
    bandit::v1::ArmRanking* r = resp->add_ranking();
    r->set_arm_id(req.candidates(s.index).arm_id());
    r->set_mean(s.mean);
    r->set_sd(s.sd);
    r->set_score(s.score);
  }
}

// Choose on behalf of `requester`, a task of `group`: the requester's own policy (OWN) or the
// mixture of every task's policy (POLICY_SHARING) picks the arm, and every task gets its own
// pending row of the one decision (server/task_groups.h). `scratch` holds the validated request
// and the requester's posteriors; x its feature matrix.
absl::Status ChooseForGroup(CoreContext* core, const bandit::v1::ChooseRequest& req,
                            const ModelState& requester, const TaskGroupState& group,
                            ChooseScratch& scratch, const Eigen::Ref<const Eigen::MatrixXd>& x,
                            int64_t now, std::string event_id, bool client_id,
                            bandit::v1::ChooseResponse* resp) {
  const int k = req.candidates_size();
  const int n = static_cast<int>(group.task_ids.size());
  const bandit::FeatureLayout& layout = requester.layout;
  std::vector<std::shared_ptr<const ModelState>> tasks(n);
  std::vector<std::vector<std::shared_ptr<const bandit::Posterior>>> holders(n);
  std::vector<std::vector<const bandit::Posterior*>> posteriors(n);
  int self = -1;
  for (int t = 0; t < n; ++t) {
    if (group.task_ids[t] == requester.id()) {
      self = t;
      tasks[t] = nullptr;  // the requester's own snapshot is used below
      posteriors[t] = scratch.posteriors;
      continue;
    }
    tasks[t] = core->models.ById(group.task_ids[t]);
    // Members cannot be deleted while in a group; a concurrent DeleteGroup + DeleteModel can.
    if (tasks[t] == nullptr) {
      return absl::FailedPreconditionError(absl::StrCat(
          "model: task \"", group.tasks[t], "\" of task group \"", group.name, "\" is gone"));
    }
    holders[t].resize(k);
    posteriors[t].resize(k);
    for (int i = 0; i < k; ++i) {
      absl::StatusOr<std::shared_ptr<const bandit::Posterior>> p =
          ReadArm(*core->store, *core->cache, *tasks[t], req.candidates(i).arm_id(), now);
      if (!p.ok()) return p.status();
      holders[t][i] = *std::move(p);
      posteriors[t][i] = holders[t][i].get();
    }
  }
  if (self < 0) return absl::InternalError("the requesting task is not in its group");
  auto task = [&](int t) -> const ModelState& { return t == self ? requester : *tasks[t]; };

  const bandit::v1::ExplorationMode mode =
      req.exploration() != bandit::v1::EXPLORATION_MODE_UNSPECIFIED ? req.exploration()
                                                                    : group.default_exploration;
  bandit::Rng rng(requester.spec().seed(), event_id);
  int acting = self;
  int chosen = 0;
  double propensity = 0.0;
  bandit::Decision& own = scratch.decision;
  bandit::SharedDecision shared;
  const std::vector<bandit::ArmScore>* ranking = nullptr;
  if (mode == bandit::v1::POLICY_SHARING) {
    std::vector<bandit::TaskCandidates> candidates;
    candidates.reserve(n);
    for (int t = 0; t < n; ++t) {
      candidates.push_back(
          {task(t).policy.get(),
           bandit::Candidates{x, posteriors[t], task(t).runtime->decisions.load()}});
    }
    bandit::ChooseShared(candidates, group.weights, rng, &shared);
    acting = shared.task;
    chosen = shared.chosen;
    propensity = shared.propensity;  // the exact mixture probability: the behaviour policy's
    ranking = &shared.decision.ranking;
  } else {
    bandit::Candidates candidates{x, posteriors[self], requester.runtime->decisions.load()};
    requester.policy->Choose(candidates, rng, &own);
    chosen = own.chosen;
    propensity = own.propensity;
    ranking = &own.ranking;
  }

  const auto chosen_x = x.col(bandit::FeatureColumn(layout, chosen));
  std::vector<storage::PendingDecision> rows(n);
  for (int t = 0; t < n; ++t) {
    const ModelState& m = task(t);
    storage::PendingDecision& p = rows[t];
    p.set_model_id(m.id());
    p.set_model(m.name());
    p.set_event_id(GroupRowId(event_id, m.id()));
    p.set_decision_time_us(now);
    p.set_deadline_us(now + m.reward_window_us);
    p.mutable_context()->Add(scratch.context.data(), scratch.context.data() + layout.context_dim);
    for (int i = 0; i < k; ++i) p.add_candidate_arms(req.candidates(i).arm_id());
    p.mutable_arm_features()->Add(scratch.arm_features.begin(), scratch.arm_features.end());
    p.set_chosen_index(chosen);
    p.set_propensity(propensity);
    p.set_policy(ToStoredPolicy(task(acting).spec().policy()));
    p.set_model_version(m.version());
    p.set_imputed_reward(ImputedReward(m, *posteriors[t][chosen], chosen_x));
    p.set_deferred(req.defer_learning());
  }
  if (absl::Status s = core->shared_log != nullptr
                          ? core->shared_log->PublishGroupDecision(rows, event_id, client_id)
                          : core->log->AppendGroupDecision(rows, client_id ? event_id : "");
      !s.ok())
    return s;
  for (int t = 0; t < n; ++t) task(t).runtime->decisions.fetch_add(1);
  core->counters.choose.fetch_add(1);
  // On a replicated log every replica's applier adds it (the same window everywhere).
  if (core->shared_log == nullptr) group.recent->Add(RecentDecisionOf(rows[0]));

  resp->set_event_id(std::move(event_id));
  resp->set_arm_id(req.candidates(chosen).arm_id());
  resp->set_propensity(propensity);
  resp->set_model_version(requester.version());
  resp->set_group(group.name);
  resp->set_acting_task(task(acting).name());
  FillRanking(req, *ranking, resp);
  return absl::OkStatus();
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
  if (absl::Status s = CheckReplicaServing(core_->shared_log); !s.ok()) return s;
  absl::StatusOr<std::shared_ptr<const ModelState>> found =
      core_->models.Find(req.model(), "model");
  if (!found.ok()) return found.status();
  const ModelState& model = **found;
  const bandit::v1::ModelSpec& spec = model.spec();
  const bandit::FeatureLayout& layout = model.layout;
  ChooseScratch& scratch = Scratch();
  std::shared_ptr<const TaskGroupState> group = core_->groups.OfModel(model.id());
  if (!bandit::v1::ExplorationMode_IsValid(req.exploration())) {
    return absl::InvalidArgumentError(
        absl::StrCat("exploration ", req.exploration(), " is not a known mode"));
  }
  if (group == nullptr && req.exploration() == bandit::v1::POLICY_SHARING) {
    return absl::InvalidArgumentError(
        absl::StrCat("exploration: POLICY_SHARING needs a task group, and model \"", model.name(),
                     "\" is a task of none"));
  }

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
  // The first candidate whose id occurred earlier (k if none), found up front; reported at its
  // place in the loop below, so the first problem in candidate order is the one named.
  scratch.ids.clear();
  for (int i = 0; i < k; ++i) scratch.ids.emplace_back(req.candidates(i).arm_id(), i);
  std::sort(scratch.ids.begin(), scratch.ids.end());
  int first_duplicate = k;
  for (size_t j = 1; j < scratch.ids.size(); ++j) {
    if (scratch.ids[j].first == scratch.ids[j - 1].first) {
      first_duplicate = std::min(first_duplicate, scratch.ids[j].second);
    }
  }
  scratch.arm.resize(a);
  scratch.arm_features.resize(static_cast<size_t>(k) * a);
  for (int i = 0; i < k; ++i) {
    const bandit::v1::Candidate& cand = req.candidates(i);
    // The field's full name is built only for the error: a valid request allocates nothing here.
    if (!spec::ValidateId(cand.arm_id(), "arm_id").ok())
      return spec::ValidateId(cand.arm_id(), absl::StrCat("candidates[", i, "].arm_id"));
    if (i == first_duplicate) {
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
    if (!spec::FeaturesToVector(cand.features(), a, "features", scratch.arm).ok()) {
      return spec::FeaturesToVector(cand.features(), a, absl::StrCat("candidates[", i, "].features"),
                                    scratch.arm);
    }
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
  // One batched read for every candidate the arm cache misses (ReadArms).
  if (absl::Status s = ReadArms(
          *core_->store, *core_->cache, model, k,
          [&req](int i) -> std::string_view { return req.candidates(i).arm_id(); }, now,
          &scratch.holders);
      !s.ok())
    return s;
  scratch.posteriors.resize(k);
  for (int i = 0; i < k; ++i) scratch.posteriors[i] = scratch.holders[i].get();

  // ---- the policy
  std::string event_id = client_id ? req.event_id() : NewEventId();
  if (group != nullptr) {
    return ChooseForGroup(core_, req, model, *group, scratch, x, now, std::move(event_id),
                          client_id, resp);
  }
  bandit::Candidates candidates{x, scratch.posteriors, model.runtime->decisions.load()};
  bandit::Rng rng(spec.seed(), event_id);
  bandit::Decision& d = scratch.decision;
  model.policy->Choose(candidates, rng, &d, req.top_n());  // only the top_n returned are sorted

  // ---- the durable append, then the answer
  storage::PendingDecision& pending = scratch.pending;
  pending.Clear();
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
  pending.set_imputed_reward(ImputedReward(model, *scratch.posteriors[d.chosen],
                                           x.col(bandit::FeatureColumn(layout, d.chosen))));
  pending.set_deferred(req.defer_learning());
  if (absl::Status s = core_->shared_log != nullptr
                          ? core_->shared_log->PublishDecision(pending, client_id)
                          : core_->log->AppendDecision(pending, client_id);
      !s.ok())
    return s;
  model.runtime->decisions.fetch_add(1);
  core_->counters.choose.fetch_add(1);

  resp->set_event_id(std::move(event_id));
  resp->set_arm_id(req.candidates(d.chosen).arm_id());
  resp->set_propensity(d.propensity);
  resp->set_model_version(model.version());
  FillRanking(req, d.ranking, resp);
  return absl::OkStatus();
}

}  // namespace server
