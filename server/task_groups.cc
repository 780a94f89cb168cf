#include "server/task_groups.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "server/stored_records.h"

namespace server {

std::string GroupRowId(std::string_view event_id, uint64_t task_model_id) {
  std::string id(event_id);
  id.push_back(kGroupRowSeparator);
  absl::StrAppend(&id, task_model_id);
  return id;
}

std::string_view ClientEventId(std::string_view row_id) {
  const size_t sep = row_id.find(kGroupRowSeparator);
  return sep == std::string_view::npos ? row_id : row_id.substr(0, sep);
}

RecentDecision RecentDecisionOf(const bandit::storage::v1::PendingDecision& row) {
  return RecentDecision{
      std::vector<double>(row.context().begin(), row.context().end()),
      std::vector<std::string>(row.candidate_arms().begin(), row.candidate_arms().end()),
      std::vector<double>(row.arm_features().begin(), row.arm_features().end())};
}

void RecentDecisions::Add(RecentDecision d) {
  absl::MutexLock lock(&mu_);
  q_.push_back(std::move(d));
  while (q_.size() > capacity_) q_.pop_front();
}

std::vector<RecentDecision> RecentDecisions::Snapshot() const {
  absl::MutexLock lock(&mu_);
  return std::vector<RecentDecision>(q_.begin(), q_.end());
}

bandit::v1::TaskGroup TaskGroupState::ToApi() const {
  bandit::v1::TaskGroup g;
  g.set_name(name);
  for (const std::string& t : tasks) g.add_tasks(t);
  for (double w : weights) g.add_weights(w);
  g.set_default_exploration(default_exploration);
  SetTimestampMicros(create_time_us, g.mutable_create_time());
  return g;
}

bandit::storage::v1::StoredGroup TaskGroupState::ToStored() const {
  bandit::storage::v1::StoredGroup g;
  g.set_name(name);
  for (const std::string& t : tasks) g.add_tasks(t);
  for (uint64_t id : task_ids) g.add_task_model_ids(id);
  for (double w : weights) g.add_weights(w);
  // Same numbers on both sides (records.proto).
  g.set_default_exploration(
      static_cast<bandit::storage::v1::ExplorationModeKind>(default_exploration));
  g.set_create_time_us(create_time_us);
  return g;
}

std::shared_ptr<const TaskGroupState> TaskGroupState::FromStored(
    const bandit::storage::v1::StoredGroup& stored) {
  auto g = std::make_shared<TaskGroupState>();
  g->name = stored.name();
  g->tasks.assign(stored.tasks().begin(), stored.tasks().end());
  g->task_ids.assign(stored.task_model_ids().begin(), stored.task_model_ids().end());
  g->weights.assign(stored.weights().begin(), stored.weights().end());
  g->default_exploration = stored.default_exploration() == bandit::storage::v1::POLICY_SHARING
                               ? bandit::v1::POLICY_SHARING
                               : bandit::v1::OWN;
  g->create_time_us = stored.create_time_us();
  g->recent = std::make_shared<RecentDecisions>(kRecentGroupDecisions);
  return g;
}

std::shared_ptr<const TaskGroupState> TaskGroupRegistry::ByName(std::string_view name) const {
  absl::MutexLock lock(&mu_);
  auto it = by_name_.find(std::string(name));
  return it == by_name_.end() ? nullptr : it->second;
}

std::shared_ptr<const TaskGroupState> TaskGroupRegistry::OfModel(uint64_t model_id) const {
  absl::MutexLock lock(&mu_);
  auto it = by_model_.find(model_id);
  return it == by_model_.end() ? nullptr : it->second;
}

std::vector<std::shared_ptr<const TaskGroupState>> TaskGroupRegistry::All() const {
  std::vector<std::shared_ptr<const TaskGroupState>> out;
  {
    absl::MutexLock lock(&mu_);
    for (const auto& [name, g] : by_name_) out.push_back(g);
  }
  std::sort(out.begin(), out.end(), [](const auto& a, const auto& b) { return a->name < b->name; });
  return out;
}

void TaskGroupRegistry::Put(std::shared_ptr<const TaskGroupState> group) {
  absl::MutexLock lock(&mu_);
  for (uint64_t id : group->task_ids) by_model_[id] = group;
  by_name_[group->name] = std::move(group);
}

void TaskGroupRegistry::Remove(std::string_view name) {
  absl::MutexLock lock(&mu_);
  auto it = by_name_.find(std::string(name));
  if (it == by_name_.end()) return;
  for (uint64_t id : it->second->task_ids) by_model_.erase(id);
  by_name_.erase(it);
}

}  // namespace server
