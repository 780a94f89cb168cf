#include "server/bandit_core.h"

#include <algorithm>
#include <cmath>
#include <optional>
#include <random>
#include <unordered_map>
#include <unordered_set>

#include "absl/strings/str_cat.h"
#include "bandit/absl_compat.h"
#include "absl/strings/str_format.h"
#include "bandit/random.h"
#include "server/decision_features.h"
#include "server/model_spec.h"
#include "server/request_validation.h"

namespace server {
namespace {

using bandit::v1::Model;
using bandit::v1::ModelSpec;

// Per-thread buffers of Choose, so a warmed-up request does not allocate for the math.
struct ChooseScratch {
  Eigen::VectorXd context;
  Eigen::VectorXd arm;
  std::vector<double> features;  // dim x cols, column-major
  std::vector<std::shared_ptr<const bandit::Posterior>> holders;
  std::vector<const bandit::Posterior*> posteriors;
  std::unordered_set<std::string_view> seen;
  bandit::Decision decision;
};

ChooseScratch& Scratch() {
  thread_local ChooseScratch scratch;
  return scratch;
}

bandit::RegretOptions RegretOptionsOf(const bandit::server::v1::ServerConfig& c) {
  bandit::RegretOptions o;
  o.reservoir_size = c.regret_reservoir();
  o.recent_window = c.regret_recent_window();
  return o;
}

}  // namespace

void ApplyConfigDefaults(bandit::server::v1::ServerConfig* c) {
  if (c->listen_address().empty()) c->set_listen_address("0.0.0.0:50051");
  if (c->data_dir().empty()) c->set_data_dir("./data");
  if (c->arm_cache_capacity() == 0) c->set_arm_cache_capacity(100000);
  if (c->max_learner_lag() == 0) c->set_max_learner_lag(200000);
  if (c->learner_batch_size() == 0) c->set_learner_batch_size(512);
  if (c->expiry_interval_ms() == 0) c->set_expiry_interval_ms(100);
  if (c->decision_log_retention_s() == 0) c->set_decision_log_retention_s(7 * 86400);
  if (c->regret_reservoir() == 0) c->set_regret_reservoir(4096);
  if (c->regret_recent_window() == 0) c->set_regret_recent_window(1000);
}

absl::Status ValidateConfig(const bandit::server::v1::ServerConfig& c) {
  auto bad = [](std::string_view field, std::string_view rule) {
    return absl::InvalidArgumentError(absl::StrCat("config.", bandit::Sv(field), " ", bandit::Sv(rule)));
  };
  if (c.arm_cache_capacity() < 16) return bad("arm_cache_capacity", "must be >= 16");
  if (c.max_learner_lag() < 1) return bad("max_learner_lag", "must be >= 1");
  if (c.learner_batch_size() < 1 || c.learner_batch_size() > 100000)
    return bad("learner_batch_size", "must be in [1, 100000]");
  if (c.expiry_interval_ms() < 1) return bad("expiry_interval_ms", "must be >= 1");
  if (c.decision_log_retention_s() < 1) return bad("decision_log_retention_s", "must be >= 1");
  if (c.regret_reservoir() < 1 || c.regret_reservoir() > 1000000)
    return bad("regret_reservoir", "must be in [1, 1000000]");
  if (c.regret_recent_window() < 1 || c.regret_recent_window() > 1000000)
    return bad("regret_recent_window", "must be in [1, 1000000]");
  if (c.metrics_port() < 0 || c.metrics_port() > 65535) return bad("metrics_port", "must be a port");
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<BanditCore>> BanditCore::Create(
    const bandit::server::v1::ServerConfig& config, Clock clock) {
  auto core = std::unique_ptr<BanditCore>(new BanditCore());
  core->config_ = config;
  core->clock_ = std::move(clock);
  storage::StoreOptions so;
  so.path = config.data_dir();
  so.sync_writes = config.sync_writes();
  absl::StatusOr<std::unique_ptr<storage::Store>> store = storage::Store::Open(so);
  if (!store.ok()) return store.status();
  core->store_ = *std::move(store);
  core->cache_ = std::make_unique<ArmCache>(config.arm_cache_capacity());
  core->log_ = std::make_unique<EventLog>(core->store_.get(), config.max_learner_lag());
  LearnerOptions lo;
  lo.batch_size = config.learner_batch_size();
  lo.expiry_interval_ms = config.expiry_interval_ms();
  lo.retention_us = config.decision_log_retention_s() * 1000000;
  core->learner_ = std::make_unique<Learner>(core->store_.get(), &core->models_, core->cache_.get(),
                                             core->log_.get(), lo, core->clock_);
  std::random_device rd;
  core->id_salt_ = (static_cast<uint64_t>(rd()) << 32) ^ rd() ^ static_cast<uint64_t>(core->clock_());
  if (absl::Status s = core->Restore(); !s.ok()) return s;
  core->learner_->Start();
  return core;
}

BanditCore::~BanditCore() { Shutdown(); }

void BanditCore::Shutdown() {
  if (shut_down_.exchange(true)) return;
  learner_->Stop();
  if (absl::Status s = learner_->Drain(); !s.ok()) {
    std::fprintf(stderr, "shutdown drain: %s\n", s.ToString().c_str());
  }
}

absl::Status BanditCore::Restore() {
  absl::StatusOr<std::vector<storage::StoredModel>> stored = store_->ListModels();
  if (!stored.ok()) return stored.status();
  for (const storage::StoredModel& m : *stored) {
    models_.Put(MakeModelState(m, RegretOptionsOf(config_), nullptr));
  }
  if (absl::Status s = log_->Recover(); !s.ok()) return s;
  // Apply the unapplied tail before serving, so counters and posteriors are current.
  if (absl::Status s = learner_->Drain(); !s.ok()) return s;
  for (const auto& model : models_.All()) {
    absl::StatusOr<storage::ModelCounters> c = store_->GetCounters(model->id());
    if (!c.ok()) return c.status();
    model->runtime->decisions = c->decisions();
    std::vector<bandit::RegretSample> reservoir, recent;
    if (absl::Status s = store_->ScanRegretSlots(model->id(), storage::RegretPart::kReservoir,
                                                 [&](int, bandit::RegretSample x) {
                                                   reservoir.push_back(std::move(x));
                                                   return true;
                                                 });
        !s.ok())
      return s;
    if (absl::Status s = store_->ScanRegretSlots(model->id(), storage::RegretPart::kRecent,
                                                 [&](int, bandit::RegretSample x) {
                                                   recent.push_back(std::move(x));
                                                   return true;
                                                 });
        !s.ok())
      return s;
    std::sort(recent.begin(), recent.end(),
              [](const auto& a, const auto& b) { return a.index < b.index; });
    absl::MutexLock lock(&model->regret->mu);
    model->regret->estimator.Restore(c->rewarded() + c->defaulted(), c->reward_sum(),
                                     std::move(reservoir), std::move(recent));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::shared_ptr<const ModelState>> BanditCore::FindModel(
    std::string_view name, std::string_view field) const {
  if (absl::Status s = ValidateModelName(name, field); !s.ok()) return s;
  std::shared_ptr<const ModelState> m = models_.ByName(name);
  if (m == nullptr) return absl::NotFoundError(absl::StrCat("model \"", bandit::Sv(name), "\" not found"));
  return m;
}

absl::StatusOr<Model> BanditCore::ModelWithArmCount(const ModelState& state) {
  Model m = state.stored.model();
  absl::StatusOr<int64_t> n = store_->CountArms(state.id());
  if (!n.ok()) return n.status();
  m.set_arm_count(*n);
  return m;
}

// ------------------------------------------------------------------ models

absl::StatusOr<Model> BanditCore::CreateModel(const bandit::v1::CreateModelRequest& req) {
  ModelSpec spec = req.spec();
  ApplySpecDefaults(&spec);
  if (absl::Status s = ValidateSpec(spec); !s.ok()) return s;
  absl::MutexLock lock(&admin_mu_);
  if (models_.ByName(spec.name()) != nullptr) {
    return absl::AlreadyExistsError(absl::StrCat("model \"", spec.name(), "\" already exists"));
  }
  absl::StatusOr<uint64_t> id = store_->GetNextModelId();
  if (!id.ok()) return id.status();
  storage::StoredModel stored;
  stored.set_model_id(*id);
  Model* m = stored.mutable_model();
  *m->mutable_spec() = spec;
  m->set_version(1);
  SetTimestampMicros(clock_(), m->mutable_create_time());
  *m->mutable_update_time() = m->create_time();
  storage::Batch batch = store_->NewBatch();
  batch.PutModel(stored);
  batch.SetNextModelId(*id + 1);
  if (absl::Status s = store_->Commit(batch); !s.ok()) return s;
  models_.Put(MakeModelState(stored, RegretOptionsOf(config_), nullptr));
  return stored.model();
}

absl::StatusOr<Model> BanditCore::GetModel(const bandit::v1::GetModelRequest& req) {
  absl::StatusOr<std::shared_ptr<const ModelState>> m = FindModel(req.name(), "name");
  if (!m.ok()) return m.status();
  return ModelWithArmCount(**m);
}

absl::StatusOr<bandit::v1::ListModelsResponse> BanditCore::ListModels() {
  bandit::v1::ListModelsResponse resp;
  for (const auto& state : models_.All()) {
    absl::StatusOr<Model> m = ModelWithArmCount(*state);
    if (!m.ok()) return m.status();
    *resp.add_models() = *std::move(m);
  }
  return resp;
}

absl::StatusOr<Model> BanditCore::UpdateModel(const bandit::v1::UpdateModelRequest& req) {
  ModelSpec spec = req.spec();
  if (absl::Status s = ValidateModelName(spec.name(), "spec.name"); !s.ok()) return s;
  ApplySpecDefaults(&spec);
  absl::MutexLock lock(&admin_mu_);
  std::shared_ptr<const ModelState> current = models_.ByName(spec.name());
  if (current == nullptr) {
    return absl::NotFoundError(absl::StrCat("model \"", spec.name(), "\" not found"));
  }
  if (absl::Status s = CheckImmutableFields(current->spec(), spec); !s.ok()) return s;
  if (absl::Status s = ValidateSpec(spec); !s.ok()) return s;
  storage::StoredModel stored = current->stored;
  *stored.mutable_model()->mutable_spec() = spec;
  stored.mutable_model()->set_version(current->version() + 1);
  SetTimestampMicros(clock_(), stored.mutable_model()->mutable_update_time());
  storage::Batch batch = store_->NewBatch();
  batch.PutModel(stored);
  if (absl::Status s = store_->Commit(batch); !s.ok()) return s;
  models_.Put(MakeModelState(stored, RegretOptionsOf(config_), current.get()));
  return stored.model();
}

absl::Status BanditCore::DeleteModel(const bandit::v1::DeleteModelRequest& req) {
  absl::MutexLock lock(&admin_mu_);
  absl::StatusOr<std::shared_ptr<const ModelState>> m = FindModel(req.name(), "name");
  if (!m.ok()) return m.status();
  const uint64_t id = (*m)->id();
  return learner_->RunExclusive([&]() -> absl::Status {
    storage::Batch batch = store_->NewBatch();
    batch.DeleteModelRow((*m)->name());
    batch.DeleteModelData(id);
    if (absl::Status s = store_->Commit(batch); !s.ok()) return s;
    // Its pending decisions stay until they expire; the learner then drops them.
    models_.Remove(id);
    cache_->EraseModel(id);
    return absl::OkStatus();
  });
}

// ------------------------------------------------------------------ decisions

std::string BanditCore::NewEventId() {
  uint64_t state = id_salt_ + id_counter_.fetch_add(1);
  const uint64_t a = bandit::SplitMix64(state);
  const uint64_t b = bandit::SplitMix64(state);
  return absl::StrFormat("%016x%016x", a, b);
}

absl::Status BanditCore::Choose(const bandit::v1::ChooseRequest& req,
                                bandit::v1::ChooseResponse* resp) {
  absl::StatusOr<std::shared_ptr<const ModelState>> found = FindModel(req.model(), "model");
  if (!found.ok()) return found.status();
  const ModelState& model = **found;
  const ModelSpec& spec = model.spec();
  const bandit::FeatureLayout& layout = model.layout;
  ChooseScratch& scratch = Scratch();

  scratch.context.resize(layout.context_dim);
  if (absl::Status s = FeaturesToVector(req.context(), layout.context_dim, "context", scratch.context);
      !s.ok())
    return s;
  const int k = req.candidates_size();
  if (k == 0) return absl::InvalidArgumentError("candidates must not be empty");
  if (k > spec.max_candidates()) {
    return absl::InvalidArgumentError(absl::StrCat("candidates has ", k,
                                                   " entries, more than the model's max_candidates ",
                                                   spec.max_candidates()));
  }
  if (req.top_n() < 0) return absl::InvalidArgumentError("top_n must be >= 0");
  const bool client_id = !req.event_id().empty();
  if (client_id) {
    if (absl::Status s = ValidateId(req.event_id(), "event_id"); !s.ok()) return s;
  }

  const int dim = layout.dim();
  const int cols = layout.arm_feature_dim > 0 ? k : 1;
  scratch.features.resize(static_cast<size_t>(dim) * cols);
  Eigen::Map<Eigen::MatrixXd> x(scratch.features.data(), dim, cols);
  scratch.seen.clear();
  scratch.arm.resize(layout.arm_feature_dim);
  for (int c = 0; c < cols; ++c) bandit::WriteSharedPart(layout, scratch.context, x, c);
  for (int i = 0; i < k; ++i) {
    const bandit::v1::Candidate& cand = req.candidates(i);
    if (absl::Status s = ValidateId(cand.arm_id(), absl::StrCat("candidates[", i, "].arm_id")); !s.ok())
      return s;
    if (!scratch.seen.insert(cand.arm_id()).second) {
      return absl::InvalidArgumentError(
          absl::StrCat("candidates[", i, "].arm_id \"", cand.arm_id(), "\" is duplicated"));
    }
    if (layout.arm_feature_dim == 0) {
      if (cand.features().dense_size() > 0 || !cand.features().named().empty()) {
        return absl::InvalidArgumentError(absl::StrCat(
            "candidates[", i, "].features: the model has arm_feature_dim 0 (no per-arm features)"));
      }
    } else {
      if (absl::Status s = FeaturesToVector(cand.features(), layout.arm_feature_dim,
                                            absl::StrCat("candidates[", i, "].features"), scratch.arm);
          !s.ok())
        return s;
      x.col(i).segment(layout.arm_offset(), layout.arm_feature_dim) = scratch.arm;
    }
  }

  scratch.holders.resize(k);
  scratch.posteriors.resize(k);
  for (int i = 0; i < k; ++i) {
    scratch.holders[i] = Learner::LoadArm(store_.get(), cache_.get(), model, req.candidates(i).arm_id());
    if (scratch.holders[i]->dim() != dim) {
      return absl::InternalError(absl::StrCat("arm \"", req.candidates(i).arm_id(),
                                              "\" has a stored posterior of the wrong dimension"));
    }
    scratch.posteriors[i] = scratch.holders[i].get();
  }

  std::string event_id = client_id ? req.event_id() : NewEventId();
  bandit::Candidates candidates{x, scratch.posteriors, model.runtime->decisions.load()};
  bandit::Rng rng(spec.seed(), event_id);
  bandit::Decision& d = scratch.decision;
  model.policy->Choose(candidates, rng, &d);

  const int64_t now = clock_();
  storage::PendingDecision pending;
  pending.set_model_id(model.id());
  pending.set_model(model.name());
  pending.set_event_id(event_id);
  pending.set_decision_time_us(now);
  pending.set_deadline_us(now + model.reward_window_us);
  pending.mutable_context()->Add(scratch.context.data(), scratch.context.data() + layout.context_dim);
  for (int i = 0; i < k; ++i) pending.add_candidate_arms(req.candidates(i).arm_id());
  if (layout.arm_feature_dim > 0) {
    auto* af = pending.mutable_arm_features();
    af->Reserve(k * layout.arm_feature_dim);
    for (int i = 0; i < k; ++i) {
      for (int j = 0; j < layout.arm_feature_dim; ++j) af->Add(x(layout.arm_offset() + j, i));
    }
  }
  pending.set_chosen_index(d.chosen);
  pending.set_propensity(d.propensity);
  pending.set_policy(spec.policy());
  pending.set_model_version(model.version());
  if (absl::Status s = log_->AppendDecision(pending, client_id); !s.ok()) {
    if (absl::IsResourceExhausted(s)) counters_.resource_exhausted.fetch_add(1);
    return s;
  }
  model.runtime->decisions.fetch_add(1);
  counters_.choose.fetch_add(1);

  resp->set_event_id(std::move(event_id));
  resp->set_arm_id(req.candidates(d.chosen).arm_id());
  resp->set_propensity(d.propensity);
  resp->set_model_version(model.version());
  const int n = req.top_n() > 0 ? std::min(req.top_n(), k) : k;
  for (int i = 0; i < n; ++i) {
    const bandit::ArmScore& a = d.ranking[i];
    bandit::v1::ArmRanking* r = resp->add_ranking();
    r->set_arm_id(req.candidates(a.index).arm_id());
    r->set_mean(a.mean);
    r->set_sd(a.sd);
    r->set_score(a.score);
  }
  return absl::OkStatus();
}

absl::StatusOr<bandit::v1::RewardResponse> BanditCore::Reward(const bandit::v1::RewardRequest& req) {
  if (absl::Status s = ValidateId(req.event_id(), "event_id"); !s.ok()) return s;
  if (!std::isfinite(req.reward())) {
    return absl::InvalidArgumentError(absl::StrCat("reward is not finite (", req.reward(), ")"));
  }
  std::shared_ptr<const ModelState> named_model;
  if (!req.model().empty()) {
    absl::StatusOr<std::shared_ptr<const ModelState>> m = FindModel(req.model(), "model");
    if (!m.ok()) return m.status();
    named_model = *m;
  }
  absl::StatusOr<RewardVerdict> v = log_->AppendReward(req.event_id(), req.reward(), clock_(), models_,
                                                       named_model.get());
  if (!v.ok()) {
    switch (v.status().code()) {
      case absl::StatusCode::kNotFound:
        counters_.rewards_unknown.fetch_add(1);
        if (named_model) named_model->runtime->unknown.fetch_add(1);
        break;
      case absl::StatusCode::kFailedPrecondition: counters_.rewards_late.fetch_add(1); break;
      case absl::StatusCode::kInvalidArgument: counters_.invalid_requests.fetch_add(1); break;
      case absl::StatusCode::kResourceExhausted: counters_.resource_exhausted.fetch_add(1); break;
      default: break;
    }
    return v.status();
  }
  bandit::v1::RewardResponse resp;
  resp.set_duplicate(*v == RewardVerdict::kDuplicate);
  (*v == RewardVerdict::kDuplicate ? counters_.rewards_duplicate : counters_.rewards_accepted)
      .fetch_add(1);
  return resp;
}

// ------------------------------------------------------------------ reports

absl::StatusOr<bandit::v1::GetRegretResponse> BanditCore::GetRegret(
    const bandit::v1::GetRegretRequest& req) {
  absl::StatusOr<std::shared_ptr<const ModelState>> found = FindModel(req.model(), "model");
  if (!found.ok()) return found.status();
  const ModelState& model = **found;
  absl::StatusOr<storage::ModelCounters> c = store_->GetCounters(model.id());
  if (!c.ok()) return c.status();

  // Keep every arm snapshot alive while the estimator reads it.
  std::unordered_map<std::string, std::shared_ptr<const bandit::Posterior>> arms;
  bandit::RegretEstimator::PosteriorLookup lookup =
      [&](std::string_view arm) -> const bandit::Posterior* {
    auto it = arms.find(std::string(arm));
    if (it == arms.end()) {
      it = arms.emplace(std::string(arm), Learner::LoadArm(store_.get(), cache_.get(), model, arm)).first;
    }
    return it->second.get();
  };
  bandit::RegretEstimate e;
  const int64_t now = clock_();
  bool fresh = false;
  int64_t observed = 0;
  {
    absl::MutexLock lock(&model.regret->mu);
    observed = model.regret->estimator.decisions();
  }
  {
    // Reuse: exact when nothing new was observed; under traffic, younger than 1 s and within
    // 1% of the decisions (the estimate moves less than its interval in that time).
    absl::MutexLock lock(&model.regret->cache_mu);
    const int64_t behind = observed - model.regret->cached.decisions;
    if (model.regret->cached_at_us >= 0 &&
        (behind == 0 || (now - model.regret->cached_at_us < 1000000 && behind <= observed / 100))) {
      e = model.regret->cached;
      fresh = true;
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
    model.regret->cached = e;
    model.regret->cached_at_us = now;
  }
  bandit::v1::GetRegretResponse r;
  r.set_model(model.name());
  const int64_t finalized = c->rewarded() + c->defaulted();
  const int64_t decisions = std::max(model.runtime->decisions.load(), c->decisions());
  r.set_decisions(decisions);
  r.set_rewards_received(c->rewarded());
  r.set_defaulted(c->defaulted());
  r.set_finalized(finalized);
  r.set_pending(decisions - finalized);
  r.set_duplicate_rewards(c->duplicate_rewards() + model.runtime->duplicate.load());
  r.set_unknown_rewards(c->unknown_rewards() + model.runtime->unknown.load());
  r.set_late_rewards(c->late_rewards() + model.runtime->late.load());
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

absl::StatusOr<bandit::v1::GetArmResponse> BanditCore::GetArm(const bandit::v1::GetArmRequest& req) {
  absl::StatusOr<std::shared_ptr<const ModelState>> found = FindModel(req.model(), "model");
  if (!found.ok()) return found.status();
  const ModelState& model = **found;
  if (absl::Status s = ValidateId(req.arm_id(), "arm_id"); !s.ok()) return s;
  std::shared_ptr<const bandit::Posterior> p =
      Learner::LoadArm(store_.get(), cache_.get(), model, req.arm_id());
  bandit::v1::GetArmResponse r;
  r.set_arm_id(req.arm_id());
  r.set_update_count(p->update_count());
  r.set_weight_sum(p->weight_sum());
  r.set_reward_sum(p->reward_sum());
  r.set_at_prior(p->update_count() == 0);
  r.mutable_theta()->Add(p->theta().data(), p->theta().data() + p->dim());
  const bool has_context = req.context().dense_size() > 0 || !req.context().named().empty() ||
                           req.arm_features().dense_size() > 0 || !req.arm_features().named().empty();
  if (has_context) {
    const bandit::FeatureLayout& layout = model.layout;
    Eigen::VectorXd context(layout.context_dim), arm(layout.arm_feature_dim);
    if (absl::Status s = FeaturesToVector(req.context(), layout.context_dim, "context", context); !s.ok())
      return s;
    if (absl::Status s = FeaturesToVector(req.arm_features(), layout.arm_feature_dim, "arm_features", arm);
        !s.ok())
      return s;
    Eigen::MatrixXd x(layout.dim(), 1);
    bandit::WriteSharedPart(layout, context, x, 0);
    x.col(0).segment(layout.arm_offset(), layout.arm_feature_dim) = arm;
    r.set_mean(p->Mean(x.col(0)));
    r.set_sd(p->StdDev(x.col(0)));
  }
  return r;
}

absl::Status BanditCore::ExportDecisions(
    const bandit::v1::ExportDecisionsRequest& req,
    const std::function<bool(const bandit::v1::DecisionRecord&)>& fn) {
  absl::StatusOr<std::shared_ptr<const ModelState>> found = FindModel(req.model(), "model");
  if (!found.ok()) return found.status();
  const int64_t start = req.has_start_time() ? TimestampMicros(req.start_time())
                                             : std::numeric_limits<int64_t>::min();
  const int64_t end = req.has_end_time() ? TimestampMicros(req.end_time())
                                         : std::numeric_limits<int64_t>::max();
  if (start > end) return absl::InvalidArgumentError("start_time must not be after end_time");
  return store_->ScanDecisions((*found)->id(), start, end, fn);
}

absl::StatusOr<bandit::v1::ImportModelResponse> BanditCore::ImportModel(
    const bandit::v1::ImportModelRequest& req) {
  const bandit::v1::ModelSnapshot& snap = req.snapshot();
  if (snap.format_version() != 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("snapshot.format_version ", snap.format_version(), " is not supported (1)"));
  }
  ModelSpec spec = snap.spec();
  ApplySpecDefaults(&spec);
  if (absl::Status s = ValidateSpec(spec); !s.ok()) return s;
  const bandit::FeatureLayout layout = ToFeatureLayout(spec);
  const bandit::PosteriorOptions po = ToPosteriorOptions(spec);
  // Validate every arm before anything is replaced.
  std::vector<std::pair<std::string, bandit::Posterior>> arms;
  std::unordered_set<std::string> seen;
  for (int i = 0; i < snap.arms_size(); ++i) {
    const bandit::v1::ArmSnapshot& a = snap.arms(i);
    const std::string field = absl::StrCat("snapshot.arms[", i, "]");
    if (absl::Status s = ValidateId(a.arm_id(), field + ".arm_id"); !s.ok()) return s;
    if (!seen.insert(a.arm_id()).second) {
      return absl::InvalidArgumentError(absl::StrCat(bandit::Sv(field), ".arm_id \"", a.arm_id(), "\" is duplicated"));
    }
    absl::StatusOr<bandit::Posterior> p = bandit::Posterior::Decode(a.posterior());
    if (!p.ok()) return absl::InvalidArgumentError(absl::StrCat(bandit::Sv(field), ".posterior: ", p.status().message()));
    if (p->dim() != layout.dim()) {
      return absl::InvalidArgumentError(absl::StrCat(bandit::Sv(field), ".posterior has dimension ", p->dim(),
                                                     "; the spec implies ", layout.dim()));
    }
    if (p->options().ridge_lambda != po.ridge_lambda || p->options().forgetting_half_life != po.forgetting_half_life) {
      return absl::InvalidArgumentError(
          absl::StrCat(bandit::Sv(field), ".posterior was trained with another ridge_lambda or half-life"));
    }
    arms.emplace_back(a.arm_id(), *std::move(p));
  }
  absl::MutexLock lock(&admin_mu_);
  std::shared_ptr<const ModelState> current = models_.ByName(spec.name());
  storage::StoredModel stored;
  if (current == nullptr) {
    if (!req.create()) {
      return absl::NotFoundError(absl::StrCat("model \"", spec.name(), "\" not found (set create)"));
    }
    absl::StatusOr<uint64_t> id = store_->GetNextModelId();
    if (!id.ok()) return id.status();
    stored.set_model_id(*id);
    *stored.mutable_model()->mutable_spec() = spec;
    stored.mutable_model()->set_version(1);
    SetTimestampMicros(clock_(), stored.mutable_model()->mutable_create_time());
  } else {
    if (absl::Status s = CheckImmutableFields(current->spec(), spec); !s.ok()) return s;
    stored = current->stored;
    *stored.mutable_model()->mutable_spec() = spec;
    stored.mutable_model()->set_version(current->version() + 1);
  }
  SetTimestampMicros(clock_(), stored.mutable_model()->mutable_update_time());
  absl::Status s = learner_->RunExclusive([&]() -> absl::Status {
    storage::Batch batch = store_->NewBatch();
    if (current == nullptr) batch.SetNextModelId(stored.model_id() + 1);
    batch.PutModel(stored);
    for (const auto& [arm, p] : arms) batch.PutArm(stored.model_id(), arm, p);
    if (absl::Status c = store_->Commit(batch); !c.ok()) return c;
    cache_->EraseModel(stored.model_id());
    models_.Put(MakeModelState(stored, RegretOptionsOf(config_), current.get()));
    return absl::OkStatus();
  });
  if (!s.ok()) return s;
  bandit::v1::ImportModelResponse resp;
  *resp.mutable_model() = stored.model();
  resp.set_arms_imported(static_cast<int64_t>(arms.size()));
  return resp;
}

}  // namespace server
