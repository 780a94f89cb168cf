// Task groups (issue 11): named sets of models (tasks) over the same candidate arms and feature
// layout that learn from each other's decisions. This header holds what the decision, reward
// and admin paths share: the in-memory registry of groups, the storage key of a task's row of a
// group decision, and the window of recent group decisions the diversity report re-scores.
//
// A group decision is one Choose (one client-visible event id E) that writes one pending row per
// task, each a complete ordinary decision of that task (its own reward window, default reward,
// imputation), under the row id GroupRowId(E, task model id). The event log, the learner,
// expiry, outcomes and the decision log handle those rows like any other decision, so every task
// learns from every decision of its group exactly once (data sharing).
//
// Threading: TaskGroupRegistry and RecentDecisions are thread-safe; a TaskGroupState is
// immutable once published (its `recent` member carries its own lock).
#ifndef SERVER_TASK_GROUPS_H_
#define SERVER_TASK_GROUPS_H_

#include <cstdint>
#include <deque>
#include <memory>
#include <string>
#include <string_view>
#include <unordered_map>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "bandit/storage/v1/records.pb.h"
#include "bandit/v1/bandit.pb.h"

namespace server {

// Separates the client's event id from the task's model id in a row id. A control character, so
// spec::ValidateId rejects it in every client-supplied id: a row id never equals a plain event
// id, and ClientEventId is unambiguous. Non-group decisions keep their plain event id as key.
inline constexpr char kGroupRowSeparator = '\x1f';

// E + separator + decimal task model id (incarnation id).
std::string GroupRowId(std::string_view event_id, uint64_t task_model_id);
// The client-visible event id of a row id (the id itself for a non-group decision).
std::string_view ClientEventId(std::string_view row_id);

// One group decision as the diversity report needs it: the context and the candidates.
struct RecentDecision {
  std::vector<double> context;       // context_dim values (hashed, no bias)
  std::vector<std::string> arms;     // candidate arm ids
  std::vector<double> arm_features;  // candidate-major, arm_feature_dim each
};

// The recent-decision entry of a group decision, from any of its rows.
RecentDecision RecentDecisionOf(const bandit::storage::v1::PendingDecision& row);

// Decisions a group keeps for its diversity report.
inline constexpr size_t kRecentGroupDecisions = 512;

// The last `capacity` decisions of a group, in memory only (a restart starts it empty: the
// report then covers decisions since the restart).
class RecentDecisions {
 public:
  explicit RecentDecisions(size_t capacity) : capacity_(capacity) {}
  void Add(RecentDecision d);
  std::vector<RecentDecision> Snapshot() const;

 private:
  const size_t capacity_;
  mutable absl::Mutex mu_;
  std::deque<RecentDecision> q_ ABSL_GUARDED_BY(mu_);
};

struct TaskGroupState {
  std::string name;
  std::vector<std::string> tasks;  // model names, in the group's order
  std::vector<uint64_t> task_ids;  // their incarnation ids
  std::vector<double> weights;     // as configured; empty = uniform
  bandit::v1::ExplorationMode default_exploration = bandit::v1::OWN;
  int64_t create_time_us = 0;
  std::shared_ptr<RecentDecisions> recent;

  bandit::v1::TaskGroup ToApi() const;
  bandit::storage::v1::StoredGroup ToStored() const;
  // REQUIRES: a record written by ToStored (validated when it was created).
  static std::shared_ptr<const TaskGroupState> FromStored(
      const bandit::storage::v1::StoredGroup& stored);
};

// The published groups, by name and by member model id.
class TaskGroupRegistry {
 public:
  std::shared_ptr<const TaskGroupState> ByName(std::string_view name) const;  // null when absent
  // The group a model is a task of, or null.
  std::shared_ptr<const TaskGroupState> OfModel(uint64_t model_id) const;
  std::vector<std::shared_ptr<const TaskGroupState>> All() const;  // by name
  // Publishes a group. REQUIRES: none of its tasks is in another group.
  void Put(std::shared_ptr<const TaskGroupState> group);
  void Remove(std::string_view name);

 private:
  mutable absl::Mutex mu_;
  std::unordered_map<std::string, std::shared_ptr<const TaskGroupState>> by_name_
      ABSL_GUARDED_BY(mu_);
  std::unordered_map<uint64_t, std::shared_ptr<const TaskGroupState>> by_model_
      ABSL_GUARDED_BY(mu_);
};

}  // namespace server

#endif  // SERVER_TASK_GROUPS_H_
