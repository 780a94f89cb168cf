// The decision path (Choose): validate the request, build x for every candidate, read the
// candidates' posteriors (hot-arm cache, else store, else prior), run the model's policy with
// randomness from (seed, event id), and durably append the decision before answering. It never
// waits for the learner.
//
// Threading: thread-safe. Per-thread scratch buffers, so a warmed-up request does not allocate
// for the math.
#ifndef SERVER_DECISIONS_H_
#define SERVER_DECISIONS_H_

#include <atomic>
#include <cstdint>
#include <string>

#include "absl/status/status.h"
#include "bandit/v1/bandit.pb.h"
#include "server/core_context.h"

namespace server {

class Decisions {
 public:
  // salt: mixed into generated event ids so two server incarnations never reuse one.
  Decisions(CoreContext* core, uint64_t salt) : core_(core), salt_(salt) {}

  // Fills resp with the chosen arm, its propensity, the event id and the ranking (top_n).
  // Errors: INVALID_ARGUMENT naming the field (context, candidates[i].arm_id / .features,
  // event_id, top_n); NOT_FOUND for an unknown model; ALREADY_EXISTS for a reused client event
  // id; RESOURCE_EXHAUSTED when the learner lags; the store's error (UNAVAILABLE, DATA_LOSS) or
  // INTERNAL for an arm stored with the wrong dimension. Nothing is logged on error.
  absl::Status Choose(const bandit::v1::ChooseRequest& req, bandit::v1::ChooseResponse* resp);

 private:
  std::string NewEventId();

  CoreContext* const core_;
  const uint64_t salt_;
  std::atomic<uint64_t> counter_{0};
};

}  // namespace server

#endif  // SERVER_DECISIONS_H_
