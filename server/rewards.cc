#include "server/rewards.h"

#include <cmath>
#include <string>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_replace.h"
#include "bandit/absl_compat.h"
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

absl::StatusOr<std::optional<Rewards::GroupEvent>> Rewards::FindGroupEvent(
    std::string_view event_id, const ModelState* model) {
  std::vector<std::shared_ptr<const TaskGroupState>> groups;
  if (model != nullptr) {
    if (auto g = core_->groups.OfModel(model->id()); g != nullptr) groups.push_back(std::move(g));
  } else {
    groups = core_->groups.All();
  }
  for (auto& g : groups) {
    GroupEvent e;
    bool any = false;
    for (uint64_t id : g->task_ids) {
      e.rows.push_back(GroupRowId(event_id, id));
      if (any) continue;
      absl::StatusOr<bool> known = core_->log->Stored(e.rows.back());
      if (!known.ok()) return known.status();
      any = *known;
    }
    if (any) {
      e.group = std::move(g);
      return std::optional<GroupEvent>(std::move(e));
    }
  }
  return std::optional<GroupEvent>();
}

absl::StatusOr<RewardVerdict> Rewards::RewardNamed(std::string_view event_id, double reward,
                                                   const std::shared_ptr<const ModelState>& model) {
  const std::string row = GroupRowId(event_id, model->id());
  // A task of a group is asked for its row first; another model (or a task whose group was
  // deleted) for its plain event id first. The other key is tried when the first is unknown.
  const bool grouped = core_->groups.OfModel(model->id()) != nullptr;
  const std::string first = grouped ? row : std::string(event_id);
  const std::string second = grouped ? std::string(event_id) : row;
  absl::StatusOr<RewardVerdict> v =
      core_->log->AppendReward(first, reward, core_->clock(), core_->models, model.get());
  if (v.ok() && v->kind == RewardVerdictKind::kUnknown) {
    absl::StatusOr<RewardVerdict> other =
        core_->log->AppendReward(second, reward, core_->clock(), core_->models, model.get());
    if (!other.ok() || other->kind != RewardVerdictKind::kUnknown) v = std::move(other);
  }
  if (v.ok()) {
    // Name the client's id and the task, not the internal row id.
    v->message = absl::StrReplaceAll(
        v->message, {{row, absl::StrCat(bandit::Sv(event_id), "\" of task \"", model->name())}});
  }
  return v;
}

absl::StatusOr<RewardVerdict> Rewards::Reward(const bandit::v1::RewardRequest& req) {
  if (absl::Status s = CheckReplicaServing(core_->shared_log); !s.ok()) return s;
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
  if (core_->shared_log != nullptr) {
    // Judged at its position in the stream, and counted there (by every replica's applier).
    return core_->shared_log->PublishReward(req.event_id(), req.reward(), named_model.get());
  }
  absl::StatusOr<RewardVerdict> v = JudgeReward(req.event_id(), req.reward(), named_model);
  if (!v.ok()) return v.status();
  Count(*v);
  return v;
}

absl::StatusOr<RewardVerdict> Rewards::JudgeReward(
    std::string_view event_id, double reward, const std::shared_ptr<const ModelState>& named_model) {
  absl::StatusOr<RewardVerdict> v =
      named_model != nullptr ? RewardNamed(event_id, reward, named_model)
                             : core_->log->AppendReward(event_id, reward, core_->clock(),
                                                        core_->models, nullptr);
  if (!v.ok()) return v.status();
  if (v->kind == RewardVerdictKind::kUnknown && named_model == nullptr) {
    // Each task of a group decision has its own reward: the request must say whose.
    absl::StatusOr<std::optional<GroupEvent>> g = FindGroupEvent(event_id, nullptr);
    if (!g.ok()) return g.status();
    if (g->has_value()) {
      v = RewardVerdict{RewardVerdictKind::kInvalid,
                        absl::StrCat("model: event_id \"", bandit::Sv(event_id),
                                     "\" is a decision of task group \"", (*g)->group->name,
                                     "\", whose tasks each take their own reward; name the task (",
                                     absl::StrJoin((*g)->group->tasks, ", "), ")"),
                        nullptr};
    }
  }
  // An unknown event id cannot be attributed to a model except through the name given.
  if (v->kind == RewardVerdictKind::kUnknown && v->model == nullptr) v->model = named_model;
  return v;
}

absl::StatusOr<RewardVerdict> Rewards::Activate(const bandit::v1::ActivateRequest& req) {
  if (absl::Status s = CheckReplicaServing(core_->shared_log); !s.ok()) return s;
  std::shared_ptr<const ModelState> named_model;
  if (std::optional<RewardVerdict> bad = CheckRequest(req.event_id(), req.model(), &named_model)) {
    return *std::move(bad);
  }
  if (core_->shared_log != nullptr) {
    return core_->shared_log->PublishActivate(req.event_id(), named_model.get());
  }
  absl::StatusOr<RewardVerdict> v = JudgeActivate(req.event_id(), named_model);
  if (v.ok() && v->kind == RewardVerdictKind::kAccepted) core_->counters.activations.fetch_add(1);
  return v;
}

absl::StatusOr<RewardVerdict> Rewards::JudgeActivate(
    std::string_view event_id_view, const std::shared_ptr<const ModelState>& named_model) {
  const std::string event_id(event_id_view);
  absl::StatusOr<std::optional<GroupEvent>> g = FindGroupEvent(event_id, named_model.get());
  if (!g.ok()) return g.status();
  if (!g->has_value()) {
    absl::StatusOr<RewardVerdict> v = core_->log->AppendActivate(event_id, core_->clock(),
                                                                 core_->models, named_model.get());
    // The task's own row of a decision of a group deleted since.
    if (v.ok() && v->kind == RewardVerdictKind::kUnknown && named_model != nullptr) {
      const std::string row = GroupRowId(event_id, named_model->id());
      absl::StatusOr<RewardVerdict> own =
          core_->log->AppendActivate(row, core_->clock(), core_->models, named_model.get());
      if (!own.ok() || own->kind != RewardVerdictKind::kUnknown) v = std::move(own);
    }
    return v;
  }
  // The item was shown for every task of the group: activate each task's row.
  const TaskGroupState& group = *(*g)->group;
  std::optional<RewardVerdict> first, accepted;
  for (size_t t = 0; t < group.task_ids.size(); ++t) {
    std::shared_ptr<const ModelState> task = core_->models.ById(group.task_ids[t]);
    if (task == nullptr) continue;
    absl::StatusOr<RewardVerdict> v =
        core_->log->AppendActivate((*g)->rows[t], core_->clock(), core_->models, task.get());
    if (!v.ok()) return v.status();
    v->message = absl::StrReplaceAll(
        v->message, {{(*g)->rows[t], absl::StrCat(event_id, "\" of task \"", task->name())}});
    if (v->kind == RewardVerdictKind::kAccepted && !accepted.has_value()) accepted = *v;
    if (!first.has_value()) first = *std::move(v);
  }
  if (accepted.has_value()) return *std::move(accepted);
  if (!first.has_value()) {
    return RewardVerdict{RewardVerdictKind::kUnknown,
                         absl::StrCat("event_id \"", event_id, "\": its tasks were deleted"),
                         nullptr};
  }
  return *std::move(first);
}

void Rewards::Count(const RewardVerdict& v) {
  CountRewardVerdict(core_->counters, v);
}

void CountRewardVerdict(ServerCounters& c, const RewardVerdict& v) {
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
