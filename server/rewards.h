// The reward path (Reward, RewardStream): checks the request, has EventLog decide the verdict
// (and log an accepted reward durably), and counts each verdict once, server-wide and per
// model.
//
// Threading: thread-safe.
#ifndef SERVER_REWARDS_H_
#define SERVER_REWARDS_H_

#include <memory>
#include <optional>
#include <string_view>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/v1/bandit.pb.h"
#include "server/core_context.h"
#include "server/event_log.h"

namespace server {

class Rewards {
 public:
  explicit Rewards(CoreContext* core) : core_(core) {}

  // The verdict for one reward (see RewardVerdictKind), counted. Request errors are verdicts
  // too: kInvalid for a malformed event_id, a non-finite reward or a malformed model name,
  // kUnknown for a model name that does not exist. Errors (nothing logged, nothing counted as a
  // verdict): RESOURCE_EXHAUSTED when the learner lags; the store's (UNAVAILABLE, DATA_LOSS).
  absl::StatusOr<RewardVerdict> Reward(const bandit::v1::RewardRequest& req);
  // The verdict for an activation of a deferred decision (EventLog::AppendActivate), with the
  // same request checks as Reward. Not counted as a reward. Errors as Reward.
  absl::StatusOr<RewardVerdict> Activate(const bandit::v1::ActivateRequest& req);

 private:
  void Count(const RewardVerdict& v);
  // Request checks shared by Reward and Activate: nullopt when they pass (and *model is the
  // named model, or null when none was named), else the kInvalid / kUnknown verdict.
  std::optional<RewardVerdict> CheckRequest(std::string_view event_id, std::string_view model_name,
                                            std::shared_ptr<const ModelState>* model);
  CoreContext* const core_;
};

// The unary RPC's answer for a verdict: OK for kAccepted and kDuplicate (the response says
// which), NOT_FOUND for kUnknown, FAILED_PRECONDITION for kLate, INVALID_ARGUMENT for kInvalid,
// each with the verdict's message.
absl::Status VerdictStatus(const RewardVerdict& verdict);

}  // namespace server

#endif  // SERVER_REWARDS_H_
