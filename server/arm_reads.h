// The read path's view of an arm: the hot-arm cache, filled from the store on a miss.
//
// Threading: thread-safe (ArmCache and Store are).
#ifndef SERVER_ARM_READS_H_
#define SERVER_ARM_READS_H_

#include <memory>
#include <string_view>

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

}  // namespace server

#endif  // SERVER_ARM_READS_H_
