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

// Writes `features` (dense of exactly `dim` values, or named values hashed into `dim`) into out.
// REQUIRES: out.size() == dim.
absl::Status FeaturesToVector(const bandit::v1::Features& features, int dim, std::string_view field,
                              Eigen::Ref<Eigen::VectorXd> out);

// Ids (arm ids, event ids): 1..128 bytes, no control characters.
absl::Status ValidateId(std::string_view id, std::string_view field);

}  // namespace spec

#endif  // SPEC_REQUEST_VALIDATION_H_
