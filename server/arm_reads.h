// The read path's view of an arm: the hot-arm cache, filled from the store on a miss.
//
// Threading: thread-safe (ArmCache and Store are).
#ifndef SERVER_ARM_READS_H_
#define SERVER_ARM_READS_H_

#include <memory>
#include <string_view>
#include <vector>

#include "absl/functional/function_ref.h"
#include "absl/status/statusor.h"
#include "bandit/posterior.h"
#include "server/arm_cache.h"
#include "server/model_registry.h"
#include "storage/store.h"

namespace server {

// The arm's current posterior for readers (Choose, GetArm, GetRegret): cached, else stored,
// else the model's prior (an arm never learned from). With forgetting, it is aged to now_us
// (Posterior::DiscountedTo, seconds): every arm is scored as of the decision time, also one
// nobody has chosen for a while, whose confidence then decays and gets it re-explored. The
// aged copy is a pure function of the stored posterior and the time quantum (order-independent,
// the same on every replica) and replaces the cached entry, so it is computed once per arm and
// quantum. Errors: the store's (UNAVAILABLE for I/O, DATA_LOSS for a corrupt value); INTERNAL
// when the stored posterior's dimension is not the model's. Never substitutes the prior for a
// value it could not read.
absl::StatusOr<std::shared_ptr<const bandit::Posterior>> ReadArm(storage::Store& store,
                                                                 ArmCache& cache,
                                                                 const ModelState& model,
                                                                 std::string_view arm,
                                                                 int64_t now_us);

// ReadArm for the k arms arm_id(0..k-1) of one model, into (*out)[0..k) (resized to k): the
// cached ones from the cache, all the others from the store in one MultiGet (Store::GetArms),
// each then cached and aged as ReadArm does. Errors as ReadArm's (the first failing arm's; out
// is then unspecified). Ids may repeat. The miss path allocates only the decoded posteriors
// (per-thread buffers for the rest).
absl::Status ReadArms(storage::Store& store, ArmCache& cache, const ModelState& model, int k,
                      absl::FunctionRef<std::string_view(int)> arm_id, int64_t now_us,
                      std::vector<std::shared_ptr<const bandit::Posterior>>* out);

}  // namespace server

#endif  // SERVER_ARM_READS_H_
