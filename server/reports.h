// What the server reports: regret estimates with counters (GetRegret), one arm's posterior
// (GetArm), and the decision log (ExportDecisions).
//
// GetRegret re-scores a copy of the model's kept regret samples outside the estimator's lock
// (the learner, which feeds the estimator, never waits), and reuses an estimate younger than
// 1 s and within 1% of the decisions (the estimate moves less than its interval in that time).
// One call re-scores a model at a time: while one does, the others answer with the last
// estimate (re-scoring 4,096 samples under load took seconds, and concurrent callers each did
// it). The counters are always read now; only the estimate is reused.
//
// Threading: thread-safe.
#ifndef SERVER_REPORTS_H_
#define SERVER_REPORTS_H_

#include <functional>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/v1/bandit.pb.h"
#include "server/core_context.h"

namespace server {

// When GetRegret may answer with the model's last regret estimate instead of re-scoring.
struct RegretReuse {
  // Reused when younger than this ...
  int64_t max_age_us = 1000000;
  // ... and behind by at least one and at most this fraction of the decisions (finalisations
  // alone re-score it). When the learner committed nothing for the model since
  // (RegretTracker::generation) it is exact and always reused.
  double max_behind_fraction = 0.01;
};

class Reports {
 public:
  explicit Reports(CoreContext* core) : core_(core) {}

  // Counters and the regret estimate of a model. INVALID_ARGUMENT / NOT_FOUND for the model
  // name; the store's error (UNAVAILABLE, DATA_LOSS). `estimate_age_us`, when given, receives
  // the age of the estimate answered (0: re-scored by this call).
  absl::StatusOr<bandit::v1::GetRegretResponse> GetRegret(const bandit::v1::GetRegretRequest& req,
                                                          const RegretReuse& reuse = {},
                                                          int64_t* estimate_age_us = nullptr);
  // An arm's posterior summary, and its predictive mean and sd at the given context.
  // INVALID_ARGUMENT naming the field (model, arm_id, context, arm_features); NOT_FOUND; the
  // store's error.
  absl::StatusOr<bandit::v1::GetArmResponse> GetArm(const bandit::v1::GetArmRequest& req);
  // Calls fn for each record with finalisation time in [start_time, end_time), in that order;
  // fn returns false to stop. INVALID_ARGUMENT (bad range, model name), NOT_FOUND, the store's
  // error.
  absl::Status ExportDecisions(const bandit::v1::ExportDecisionsRequest& req,
                               const std::function<bool(const bandit::v1::DecisionRecord&)>& fn);

 private:
  CoreContext* const core_;
};

}  // namespace server

#endif  // SERVER_REPORTS_H_
