// Model specifications: defaults, validation, and translation into the bandit/ library's types.
//
// Threading: pure functions.
#ifndef SERVER_MODEL_SPEC_H_
#define SERVER_MODEL_SPEC_H_

#include <cstdint>

#include "absl/status/status.h"
#include "bandit/features.h"
#include "bandit/policy.h"
#include "bandit/posterior.h"
#include "bandit/v1/bandit.pb.h"

namespace server {

// Fills unset fields with their documented defaults (bandit.proto).
void ApplySpecDefaults(bandit::v1::ModelSpec* spec);

// InvalidArgument naming the field ("spec.alpha must be >= 0, got -1"). Expects defaults applied.
absl::Status ValidateSpec(const bandit::v1::ModelSpec& spec);

// InvalidArgument naming the first immutable field that differs between `current` and
// `requested` (both with defaults applied).
absl::Status CheckImmutableFields(const bandit::v1::ModelSpec& current,
                                  const bandit::v1::ModelSpec& requested);

// Valid names: [a-z0-9_-]{1,64}.
absl::Status ValidateModelName(std::string_view name, std::string_view field);

bandit::PolicyConfig ToPolicyConfig(const bandit::v1::ModelSpec& spec);
bandit::PosteriorOptions ToPosteriorOptions(const bandit::v1::ModelSpec& spec);
bandit::FeatureLayout ToFeatureLayout(const bandit::v1::ModelSpec& spec);
int64_t RewardWindowMicros(const bandit::v1::ModelSpec& spec);

}  // namespace server

#endif  // SERVER_MODEL_SPEC_H_
