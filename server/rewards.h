// The reward path (Reward, RewardStream): checks the request, has EventLog decide the verdict
// (and log an accepted reward durably), and counts each verdict once, server-wide and per
// model.
//
// Threading: thread-safe.
#ifndef SERVER_REWARDS_H_
#define SERVER_REWARDS_H_

#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/v1/bandit.pb.h"
#include "server/core_context.h"
#include "server/event_log.h"
#include "server/task_groups.h"

namespace server {

class Rewards {
 public:
  explicit Rewards(CoreContext* core) : core_(core) {}

  // The verdict for one reward (see RewardVerdictKind), counted. Request errors are verdicts
  // too: kInvalid for a malformed event_id, a non-finite reward or a malformed model name,
  // kUnknown for a model name that does not exist. A task-group decision takes one reward per
  // task: req.model names the task (its row, server/task_groups.h, gets the verdict, decided
  // like any decision's); without req.model it is kInvalid naming `model` and the group.
  // Errors (nothing logged, nothing counted as a verdict): RESOURCE_EXHAUSTED when the learner
  // lags; the store's (UNAVAILABLE, DATA_LOSS).
  absl::StatusOr<RewardVerdict> Reward(const bandit::v1::RewardRequest& req);
  // The verdict for an activation of a deferred decision (EventLog::AppendActivate), with the
  // same request checks as Reward. Not counted as a reward. A task-group decision (found
  // through req.model's group, or through any group when req.model is empty) is activated for
  // every task of the group, one ACTIVATE event per task (not one batch: a failure part way
  // returns the error, and a retry activates the rest while the done ones answer duplicate);
  // kAccepted if any task's row was activated, else the first task's verdict. After the group is
  // deleted, Activate naming a task activates that task's row only. Errors as Reward.
  absl::StatusOr<RewardVerdict> Activate(const bandit::v1::ActivateRequest& req);

  // What Reward and Activate decide once the request checks passed (`named_model`: the model
  // the request named, or null), at the core's clock, not counted (activations neither): the
  // replicated log's applier (server/replicated/replica.h) judges every record with them, while
  // staging, so task-group rows are found by every replica alike. Errors as Reward's.
  absl::StatusOr<RewardVerdict> JudgeReward(std::string_view event_id, double reward,
                                            const std::shared_ptr<const ModelState>& named_model);
  absl::StatusOr<RewardVerdict> JudgeActivate(std::string_view event_id,
                                              const std::shared_ptr<const ModelState>& named_model);

 private:
  void Count(const RewardVerdict& v);
  // Request checks shared by Reward and Activate: nullopt when they pass (and *model is the
  // named model, or null when none was named), else the kInvalid / kUnknown verdict.
  std::optional<RewardVerdict> CheckRequest(std::string_view event_id, std::string_view model_name,
                                            std::shared_ptr<const ModelState>* model);
  // The group whose decision `event_id` is, with its rows' ids: through `model`'s current group
  // when given, else by probing every group's tasks. nullopt when it is no group decision.
  struct GroupEvent {
    std::shared_ptr<const TaskGroupState> group;
    std::vector<std::string> rows;  // in group.tasks order
  };
  absl::StatusOr<std::optional<GroupEvent>> FindGroupEvent(std::string_view event_id,
                                                           const ModelState* model);
  // AppendReward for `model`'s row of `event_id` when it has one (else the plain event id),
  // with messages naming the client's id and the task.
  absl::StatusOr<RewardVerdict> RewardNamed(std::string_view event_id, double reward,
                                            const std::shared_ptr<const ModelState>& model);
  CoreContext* const core_;
};

// The unary RPC's answer for a verdict: OK for kAccepted and kDuplicate (the response says
// which), NOT_FOUND for kUnknown, FAILED_PRECONDITION for kLate, INVALID_ARGUMENT for kInvalid,
// each with the verdict's message.
absl::Status VerdictStatus(const RewardVerdict& verdict);

// Counts a verdict once, server-wide and per model (what Reward does for each verdict; the
// replicated log's applier counts each record's verdict with it).
void CountRewardVerdict(ServerCounters& counters, const RewardVerdict& verdict);

}  // namespace server

#endif  // SERVER_REWARDS_H_
