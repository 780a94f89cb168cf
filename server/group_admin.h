// Task-group administration (CreateGroup / GetGroup / ListGroups / DeleteGroup) and the group
// report: each task's regret estimate and the diversity of the tasks' greedy policies.
//
// A group is stored in the "groups" column family (storage/FORMAT.md) and published in
// CoreContext::groups. A model is a task of at most one group, and a task cannot be deleted
// while its group exists (ModelAdmin::DeleteModel says FAILED_PRECONDITION); deleting a group
// leaves its tasks as plain models with everything they learned, and their pending rows of group
// decisions still take their per-task rewards.
//
// Threading: thread-safe; create and delete serialise with model administration
// (CoreContext::admin_mu).
#ifndef SERVER_GROUP_ADMIN_H_
#define SERVER_GROUP_ADMIN_H_

#include <functional>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/v1/bandit.pb.h"
#include "server/core_context.h"
#include "server/reports.h"

namespace server {

class GroupAdmin {
 public:
  GroupAdmin(CoreContext* core, Reports* reports) : core_(core), reports_(reports) {}

  // Stores and publishes the group (create_time set). INVALID_ARGUMENT naming the field:
  // group.name malformed; group.tasks empty, more than 64, malformed or listed twice; a task
  // already in another group or whose context_dim / arm_feature_dim / bias differ from the first
  // task's (the message names both models); group.weights not one finite value >= 0 per task
  // with a positive sum; group.default_exploration unknown. NOT_FOUND naming group.tasks[i] for
  // an unknown model; ALREADY_EXISTS for a taken group name; the store's error, nothing stored.
  absl::StatusOr<bandit::v1::TaskGroup> CreateGroup(const bandit::v1::CreateGroupRequest& req);
  // The group, each task's GetRegret report, and the diversity report over the group's recent
  // decisions (at most 512, since the server started): every task re-scores every decision
  // with its current posterior means and its greedy arm a contributes phi = e_a (x) x (the
  // arm-indexed block: with disjoint per-arm models, arm a learns only from contexts where it is
  // picked, so the spread that matters is per arm); reported is the spectrum of
  // (1/n) sum phi phi^T over the arms seen among the candidates, n = tasks * decisions.
  // Cost O(n K d^2 + (K d)^3). INVALID_ARGUMENT / NOT_FOUND naming `name`; the store's error.
  absl::StatusOr<bandit::v1::GetGroupResponse> GetGroup(const bandit::v1::GetGroupRequest& req);
  bandit::v1::ListGroupsResponse ListGroups() const;
  // INVALID_ARGUMENT / NOT_FOUND naming `name`; the store's error, nothing changed.
  absl::Status DeleteGroup(const bandit::v1::DeleteGroupRequest& req);

  // On a replicated log (core->shared_log set) CreateGroup and DeleteGroup check what needs no
  // state (the INVALID_ARGUMENT cases of the request's own fields), publish the request, and
  // answer what this replica's applier made of it at its position (the contracts above, the
  // same on every replica; UNAVAILABLE as SharedLog says). The applier applies them with the
  // two below, `also` adding its cursor to the change's WriteBatch (called just before the
  // commit, not when the request is refused; may be empty).
  using AlsoCommit = std::function<void(storage::Batch&)>;
  absl::StatusOr<bandit::v1::TaskGroup> ApplyCreateGroup(const bandit::v1::CreateGroupRequest& req,
                                                         const AlsoCommit& also);
  absl::Status ApplyDeleteGroup(const bandit::v1::DeleteGroupRequest& req, const AlsoCommit& also);

  // Publishes the stored groups (BanditCore::Restore, after the models). The store's error;
  // DATA_LOSS when a stored group names a model that no longer exists.
  absl::Status Restore();

 private:
  absl::StatusOr<bandit::v1::GroupDiversity> Diversity(const TaskGroupState& group);

  CoreContext* const core_;
  Reports* const reports_;
};

}  // namespace server

#endif  // SERVER_GROUP_ADMIN_H_
