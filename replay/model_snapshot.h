// ModelSnapshot files: the warm start `banditctl replay --train --out` writes and
// `banditctl models import` loads (bandit.v1.ModelSnapshot in proto/bandit/v1/bandit.proto,
// binary wire format, format_version 1).
//
// The snapshot's spec must describe the posteriors exactly, because the server checks it on
// import (spec::ValidateSpec, spec::DecodeSnapshotArms). MakeModelSnapshot builds the spec with
// spec::MakeSpec and runs the same import checks, so a snapshot it returns is importable (given a
// free or compatible model name).
//
// Threading: pure functions.
#ifndef REPLAY_MODEL_SNAPSHOT_H_
#define REPLAY_MODEL_SNAPSHOT_H_

#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/features.h"
#include "bandit/policy.h"
#include "bandit/posterior.h"
#include "bandit/v1/bandit.pb.h"

namespace bandit::replay {

struct SnapshotSpec {
  std::string name = "replay";  // model name, [a-z0-9_-]{1,64}
  PolicyConfig policy;          // kind and hyperparameters go into the spec
  FeatureLayout layout;         // bias, context_dim, arm_feature_dim of the posteriors' x
  PosteriorOptions posterior;   // ridge_lambda and forgetting half-life (seconds)
};

// Builds the snapshot: format_version 1, the spec (spec::MakeSpec: defaults applied, validated),
// one ArmSnapshot per (arm id, posterior) in the given order with Posterior::Encode bytes.
// InvalidArgument naming the field when spec::MakeSpec rejects the spec (a bad model name or
// hyperparameter, a half-life that is not a whole number of nanoseconds) or
// spec::DecodeSnapshotArms rejects an arm (an id empty or duplicated, a posterior whose dimension
// differs from layout.dim() or whose options differ from `posterior`).
absl::StatusOr<bandit::v1::ModelSnapshot> MakeModelSnapshot(
    const SnapshotSpec& spec, const std::vector<std::pair<std::string, Posterior>>& arms);

// Writes the binary proto to `path` (replacing it). Internal on an I/O failure.
absl::Status WriteModelSnapshot(const bandit::v1::ModelSnapshot& snapshot, const std::string& path);

// Reads and parses a file WriteModelSnapshot wrote. NotFound when it cannot be opened,
// InvalidArgument when it is not a ModelSnapshot.
absl::StatusOr<bandit::v1::ModelSnapshot> ReadModelSnapshot(const std::string& path);

}  // namespace bandit::replay

#endif  // REPLAY_MODEL_SNAPSHOT_H_
