#include "server/rewards.h"

#include <cmath>
#include <string>

#include "absl/strings/str_cat.h"
#include "spec/model_spec.h"
#include "spec/request_validation.h"

namespace server {

absl::StatusOr<RewardVerdict> Rewards::Reward(const bandit::v1::RewardRequest& req) {
  auto reject = [&](RewardVerdictKind kind, std::string message,
                    std::shared_ptr<const ModelState> model = nullptr) {
    RewardVerdict v{kind, std::move(message), std::move(model)};
    Count(v);
    return v;
  };
  if (absl::Status s = spec::ValidateId(req.event_id(), "event_id"); !s.ok()) {
    return reject(RewardVerdictKind::kInvalid, std::string(s.message()));
  }
  if (!std::isfinite(req.reward())) {
    return reject(RewardVerdictKind::kInvalid,
                  absl::StrCat("reward is not finite (", req.reward(), ")"));
  }
  std::shared_ptr<const ModelState> named_model;
  if (!req.model().empty()) {
    absl::StatusOr<std::shared_ptr<const ModelState>> m = core_->models.Find(req.model(), "model");
    if (!m.ok()) {
      return reject(absl::IsNotFound(m.status()) ? RewardVerdictKind::kUnknown
                                                 : RewardVerdictKind::kInvalid,
                    std::string(m.status().message()));
    }
    named_model = *std::move(m);
  }
  absl::StatusOr<RewardVerdict> v = core_->log->AppendReward(
      req.event_id(), req.reward(), core_->clock(), core_->models, named_model.get());
  if (!v.ok()) return v.status();
  // An unknown event id cannot be attributed to a model except through the name given.
  if (v->kind == RewardVerdictKind::kUnknown && v->model == nullptr) v->model = named_model;
  Count(*v);
  return v;
}

void Rewards::Count(const RewardVerdict& v) {
  ServerCounters& c = core_->counters;
  RuntimeCounters* m = v.model != nullptr ? v.model->runtime.get() : nullptr;
  switch (v.kind) {
    case RewardVerdictKind::kAccepted: c.rewards_accepted.fetch_add(1); break;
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
    case RewardVerdictKind::kInvalid: c.rewards_invalid.fetch_add(1); break;
  }
}

absl::Status VerdictStatus(const RewardVerdict& v) {
  switch (v.kind) {
    case RewardVerdictKind::kAccepted:
    case RewardVerdictKind::kDuplicate: return absl::OkStatus();
    case RewardVerdictKind::kUnknown: return absl::NotFoundError(v.message);
    case RewardVerdictKind::kLate: return absl::FailedPreconditionError(v.message);
    case RewardVerdictKind::kInvalid: return absl::InvalidArgumentError(v.message);
  }
  return absl::InternalError("unknown reward verdict");
}

}  // namespace server
