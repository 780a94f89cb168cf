#include "replay/model_snapshot.h"

#include <fstream>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "spec/model_spec.h"

namespace bandit::replay {

absl::StatusOr<bandit::v1::ModelSnapshot> MakeModelSnapshot(
    const SnapshotSpec& snapshot_spec,
    const std::vector<std::pair<std::string, Posterior>>& arms) {
  absl::StatusOr<bandit::v1::ModelSpec> model_spec =
      spec::MakeSpec(snapshot_spec.name, snapshot_spec.policy, snapshot_spec.layout,
                     snapshot_spec.posterior);
  if (!model_spec.ok()) return model_spec.status();
  bandit::v1::ModelSnapshot snap;
  snap.set_format_version(spec::kSnapshotFormatVersion);
  *snap.mutable_spec() = *std::move(model_spec);
  for (const auto& [id, posterior] : arms) {
    bandit::v1::ArmSnapshot* a = snap.add_arms();
    a->set_arm_id(id);
    a->set_posterior(posterior.Encode());
  }
  // The server's import check, so that what we write is what it accepts.
  if (auto decoded = spec::DecodeSnapshotArms(snap, snap.spec()); !decoded.ok()) {
    return decoded.status();
  }
  return snap;
}

absl::Status WriteModelSnapshot(const bandit::v1::ModelSnapshot& snapshot,
                                const std::string& path) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) return absl::InternalError(absl::StrCat("cannot open ", path, " for writing"));
  if (!snapshot.SerializeToOstream(&out)) {
    return absl::InternalError(absl::StrCat("cannot serialise the snapshot to ", path));
  }
  out.close();
  if (!out) return absl::InternalError(absl::StrCat("write to ", path, " failed"));
  return absl::OkStatus();
}

absl::StatusOr<bandit::v1::ModelSnapshot> ReadModelSnapshot(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path));
  std::stringstream buf;
  buf << in.rdbuf();
  bandit::v1::ModelSnapshot snap;
  if (!snap.ParseFromString(buf.str())) {
    return absl::InvalidArgumentError(absl::StrCat(path, " is not a binary ModelSnapshot"));
  }
  return snap;
}

}  // namespace bandit::replay
