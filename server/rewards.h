// The reward path (Reward, RewardStream): checks the request, has EventLog decide the verdict
// (and log an accepted reward durably), and counts each verdict once, server-wide and per
// model.
//
// Threading: thread-safe.
#ifndef SERVER_REWARDS_H_
#define SERVER_REWARDS_H_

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

 private:
  void Count(const RewardVerdict& v);
  CoreContext* const core_;
};

// The unary RPC's answer for a verdict: OK for kAccepted and kDuplicate (the response says
// which), NOT_FOUND for kUnknown, FAILED_PRECONDITION for kLate, INVALID_ARGUMENT for kInvalid,
// each with the verdict's message.
absl::Status VerdictStatus(const RewardVerdict& verdict);

}  // namespace server

#endif  // SERVER_REWARDS_H_
