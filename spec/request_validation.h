// Validation of request fields against a model, and their conversion into feature vectors.
// Every error is InvalidArgument and names the field ("candidates[3].arm_id ...").
//
// Threading: pure functions.
#ifndef SPEC_REQUEST_VALIDATION_H_
#define SPEC_REQUEST_VALIDATION_H_

#include <Eigen/Core>
#include <string_view>

#include "absl/status/status.h"
#include "bandit/features.h"
#include "bandit/v1/bandit.pb.h"

namespace spec {

constexpr size_t kMaxIdBytes = 128;

// Largest |value| of a feature. A posterior sums w x x^T and w r x over every decision it
// learns; values beyond this (finite ones included) could overflow those sums to infinity, and
// a non-finite posterior cannot be stored and read back (the learner would stop at that arm).
// With |x| and |r| (spec::kMaxAbsReward) <= 1e12, a term is ~1e24 (a named bucket sums at most
// the message's few hundred thousand values), far from the 1.8e308 limit.
constexpr double kMaxAbsFeature = 1e12;

// Writes `features` (dense of exactly `dim` values, or named values hashed into `dim`) into out.
// InvalidArgument naming the field for a size mismatch, an empty name, or a value that is not
// finite or exceeds kMaxAbsFeature in magnitude. REQUIRES: out.size() == dim.
absl::Status FeaturesToVector(const bandit::v1::Features& features, int dim, std::string_view field,
                              Eigen::Ref<Eigen::VectorXd> out);

// Ids (arm ids, event ids): 1..128 bytes, no control characters.
absl::Status ValidateId(std::string_view id, std::string_view field);

}  // namespace spec

#endif  // SPEC_REQUEST_VALIDATION_H_
