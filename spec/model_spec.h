// The API's model specification beyond its generated message: defaults, validation, the one
// mapping between bandit.v1.ModelSpec and the bandit/ library's types (both directions), and
// ModelSnapshot checks. Shared by the server (CreateModel, UpdateModel, ImportModel) and the
// client (banditctl, replay --out), so both accept and reject exactly the same specs.
//
// Defaults are documented on each field in proto/bandit/v1/bandit.proto; every field with a
// non-zero default is proto3 `optional`, so "unset" and "explicitly 0" differ (an explicit 0
// that is not allowed is INVALID_ARGUMENT, never silently replaced).
//
// Threading: pure functions.
#ifndef SPEC_MODEL_SPEC_H_
#define SPEC_MODEL_SPEC_H_

#include <cstdint>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/features.h"
#include "bandit/policy.h"
#include "bandit/posterior.h"
#include "bandit/v1/bandit.pb.h"

namespace spec {

// Fills unset fields with their documented defaults (bandit.proto).
void ApplySpecDefaults(bandit::v1::ModelSpec* spec);

// Largest |reward_min| and |reward_max| (so every accepted reward): the posterior sums w r x and
// w r^2, which larger values could overflow (see spec::kMaxAbsFeature in request_validation.h).
inline constexpr double kMaxAbsReward = 1e12;

// Bounds that keep every posterior the server updates finite (the learner would otherwise store
// an arm it cannot read back, see server/learner.h "Poison events"). Learning from features and
// rewards within 1e12 adds at most ~1e24 to a statistic per update, so 2^63 updates stay below
// 1e43: a statistic beyond kMaxAbsStatistic cannot come from learning, and one within it stays
// far from overflow however long it learns. ridge_lambda within [kMinRidgeLambda,
// kMaxRidgeLambda] bounds A^-1 <= 1 / lambda, so A^-1 x (<= 1e112), the rank-one step
// (<= 1e224) and theta = A^-1 b (<= 1e160) stay finite, and lambda + S cannot overflow.
inline constexpr double kMaxAbsStatistic = 1e60;
inline constexpr double kMinRidgeLambda = 1e-100;
inline constexpr double kMaxRidgeLambda = 1e100;

// InvalidArgument naming the field ("spec.alpha must be >= 0, got -1"). Expects defaults applied.
absl::Status ValidateSpec(const bandit::v1::ModelSpec& spec);

// InvalidArgument naming the first immutable field that differs between `current` and
// `requested` (both with defaults applied).
absl::Status CheckImmutableFields(const bandit::v1::ModelSpec& current,
                                  const bandit::v1::ModelSpec& requested);

// Valid names: [a-z0-9_-]{1,64}. InvalidArgument naming `field` otherwise.
absl::Status ValidateModelName(std::string_view name, std::string_view field);

// Spec -> library types. REQUIRES: defaults applied.
bandit::PolicyConfig ToPolicyConfig(const bandit::v1::ModelSpec& spec);
bandit::PosteriorOptions ToPosteriorOptions(const bandit::v1::ModelSpec& spec);
bandit::FeatureLayout ToFeatureLayout(const bandit::v1::ModelSpec& spec);
int64_t RewardWindowMicros(const bandit::v1::ModelSpec& spec);

// The policy enum both ways (POLICY_UNSPECIFIED maps to LinUCB, as the proto documents).
bandit::PolicyKind ToPolicyKind(bandit::v1::Policy policy);
bandit::v1::Policy ToProtoPolicy(bandit::PolicyKind kind);

// Library types -> a spec with defaults applied and validated: what an offline tool (replay
// --out) writes so that the server accepts it. InvalidArgument naming the field when the result
// would not validate, or when the half-life is not a whole number of nanoseconds or exceeds
// int64 seconds (a Duration could not carry it exactly, and import compares it exactly).
absl::StatusOr<bandit::v1::ModelSpec> MakeSpec(std::string_view name,
                                               const bandit::PolicyConfig& policy,
                                               const bandit::FeatureLayout& layout,
                                               const bandit::PosteriorOptions& posterior);

// Decodes and checks every arm of a snapshot against its spec (defaults applied): ids valid and
// unique, posteriors decodable, of the spec's dimension and trained with its ridge_lambda and
// forgetting_half_life, statistics (S, b, weight and reward sums) within kMaxAbsStatistic in
// magnitude. InvalidArgument naming the field ("snapshot.arms[3].posterior ...").
absl::StatusOr<std::vector<std::pair<std::string, bandit::Posterior>>> DecodeSnapshotArms(
    const bandit::v1::ModelSnapshot& snapshot, const bandit::v1::ModelSpec& spec);

// Supported ModelSnapshot.format_version.
inline constexpr uint32_t kSnapshotFormatVersion = 1;

}  // namespace spec

#endif  // SPEC_MODEL_SPEC_H_
