#include "server/rewards.h"

#include <cmath>
#include <string>

#include "absl/strings/str_cat.h"
#include "spec/model_spec.h"
#include "spec/request_validation.h"

namespace server {

std::optional<RewardVerdict> Rewards::CheckRequest(std::string_view event_id,
                                                   std::string_view model_name,
                                                   std::shared_ptr<const ModelState>* model) {
  model->reset();
  if (absl::Status s = spec::ValidateId(event_id, "event_id"); !s.ok()) {
    return RewardVerdict{RewardVerdictKind::kInvalid, std::string(s.message()), nullptr};
  }
  if (!model_name.empty()) {
    absl::StatusOr<std::shared_ptr<const ModelState>> m = core_->models.Find(model_name, "model");
    if (!m.ok()) {
      return RewardVerdict{
          absl::IsNotFound(m.status()) ? RewardVerdictKind::kUnknown : RewardVerdictKind::kInvalid,
          std::string(m.status().message()), nullptr};
    }
    *model = *std::move(m);
  }
  return std::nullopt;
}

absl::StatusOr<RewardVerdict> Rewards::Reward(const bandit::v1::RewardRequest& req) {
  std::shared_ptr<const ModelState> named_model;
  if (std::optional<RewardVerdict> bad = CheckRequest(req.event_id(), req.model(), &named_model)) {
    Count(*bad);
    return *std::move(bad);
  }
  if (!std::isfinite(req.reward())) {
    RewardVerdict v{RewardVerdictKind::kInvalid,
                    absl::StrCat("reward is not finite (", req.reward(), ")"), nullptr};
    Count(v);
    return v;
  }
  absl::StatusOr<RewardVerdict> v = core_->log->AppendReward(
      req.event_id(), req.reward(), core_->clock(), core_->models, named_model.get());
  if (!v.ok()) return v.status();
  // An unknown event id cannot be attributed to a model except through the name given.
  if (v->kind == RewardVerdictKind::kUnknown && v->model == nullptr) v->model = named_model;
  Count(*v);
  return v;
}

absl::StatusOr<RewardVerdict> Rewards::Activate(const bandit::v1::ActivateRequest& req) {
  std::shared_ptr<const ModelState> named_model;
  if (std::optional<RewardVerdict> bad = CheckRequest(req.event_id(), req.model(), &named_model)) {
    return *std::move(bad);
  }
  absl::StatusOr<RewardVerdict> v =
      core_->log->AppendActivate(req.event_id(), core_->clock(), core_->models, named_model.get());
  if (v.ok() && v->kind == RewardVerdictKind::kAccepted) core_->counters.activations.fetch_add(1);
  return v;
}

void Rewards::Count(const RewardVerdict& v) {
  ServerCounters& c = core_->counters;
  RuntimeCounters* m = v.model != nullptr ? v.model->runtime.get() : nullptr;
  if (m != nullptr && v.kind != RewardVerdictKind::kAccepted &&
      v.kind != RewardVerdictKind::kInvalid) {
    m->dirty.store(true);
  }
  switch (v.kind) {
    case RewardVerdictKind::kAccepted:
      c.rewards_accepted.fetch_add(1);
      break;
    case RewardVerdictKind::kDuplicate:
      c.rewards_duplicate.fetch_add(1);
      if (m) m->duplicate.fetch_add(1);
      break;
    case RewardVerdictKind::kUnknown:
      c.rewards_unknown.fetch_add(1);
      if (m) m->unknown.fetch_add(1);
      break;
    case RewardVerdictKind::kLate:
      c.rewards_late.fetch_add(1);
      if (m) m->late.fetch_add(1);
      break;
    case RewardVerdictKind::kInvalid:
      c.rewards_invalid.fetch_add(1);
      break;
  }
}

absl::Status VerdictStatus(const RewardVerdict& v) {
  switch (v.kind) {
    case RewardVerdictKind::kAccepted:
    case RewardVerdictKind::kDuplicate:
      return absl::OkStatus();
    case RewardVerdictKind::kUnknown:
      return absl::NotFoundError(v.message);
    case RewardVerdictKind::kLate:
      return absl::FailedPreconditionError(v.message);
    case RewardVerdictKind::kInvalid:
      return absl::InvalidArgumentError(v.message);
  }
  return absl::InternalError("unknown reward verdict");
}

}  // namespace server
