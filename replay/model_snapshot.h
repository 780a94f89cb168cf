// ModelSnapshot files: the warm start `banditctl replay --train --out` writes and
// `banditctl models import` loads (bandit.v1.ModelSnapshot in proto/bandit/v1/bandit.proto,
// binary wire format, format_version 1).
//
// The snapshot's spec must describe the posteriors' layout exactly, because the server checks
// it on import: dim = (bias ? 1 : 0) + context_dim + arm_feature_dim, and every posterior's
// lambda / half-life equal to ridge_lambda / forgetting_half_life. MakeModelSnapshot checks the
// same, so a snapshot it returns is importable (given a free or compatible model name).
//
// Threading: pure functions.
#ifndef CLIENT_MODEL_SNAPSHOT_H_
#define CLIENT_MODEL_SNAPSHOT_H_

#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/policy.h"
#include "bandit/posterior.h"
#include "bandit/v1/bandit.pb.h"

namespace bandit::client {

struct SnapshotSpec {
  std::string name = "replay";  // model name, [a-z0-9_-]{1,64}
  PolicyConfig policy;          // kind and hyperparameters go into the spec
  bool bias = true;             // constant 1 first in x
  int context_dim = 0;          // >= 0
  int arm_feature_dim = 0;      // >= 0
  PosteriorOptions posterior;   // ridge_lambda and forgetting half-life (seconds)
};

// Builds the snapshot: format_version 1, the spec, one ArmSnapshot per (arm id, posterior) in
// the given order with Posterior::Encode bytes. InvalidArgument when the name is not a valid
// model name, an arm id is empty or duplicated, a posterior's dimension differs from the spec's
// layout, its options differ from spec.posterior, or the half-life is not a whole number of
// nanoseconds (the proto Duration could not carry it exactly).
absl::StatusOr<bandit::v1::ModelSnapshot> MakeModelSnapshot(
    const SnapshotSpec& spec, const std::vector<std::pair<std::string, Posterior>>& arms);

// Writes the binary proto to `path` (replacing it). Internal on an I/O failure.
absl::Status WriteModelSnapshot(const bandit::v1::ModelSnapshot& snapshot, const std::string& path);

// Reads and parses a file WriteModelSnapshot wrote. NotFound when it cannot be opened,
// InvalidArgument when it is not a ModelSnapshot.
absl::StatusOr<bandit::v1::ModelSnapshot> ReadModelSnapshot(const std::string& path);

}  // namespace bandit::client

#endif  // CLIENT_MODEL_SNAPSHOT_H_
