// ModelSnapshot import (replay/model_snapshot.h ReadModelSnapshot, then the checks ImportModel
// runs: format_version, spec::ApplySpecDefaults + spec::ValidateSpec, spec::DecodeSnapshotArms)
// on arbitrary bytes written to a snapshot file.
//
// Checked: no crash; rejections are InvalidArgument; a snapshot that passes the import checks is
// rebuilt by MakeModelSnapshot from its library types (what `banditctl replay --out` writes) and
// that rebuilt snapshot passes the same checks with the same posterior bytes.
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/match.h"
#include "bandit/v1/bandit.pb.h"
#include "fuzz/fuzz_util.h"
#include "google/protobuf/stubs/logging.h"
#include "replay/model_snapshot.h"
#include "spec/model_spec.h"

namespace {

namespace v1 = bandit::v1;

// What ModelAdmin::ImportModel checks before it writes anything.
absl::StatusOr<std::vector<std::pair<std::string, bandit::Posterior>>> ImportChecks(
    const v1::ModelSnapshot& snap, v1::ModelSpec* spec) {
  if (snap.format_version() != spec::kSnapshotFormatVersion) {
    return absl::InvalidArgumentError("format_version");
  }
  *spec = snap.spec();
  spec::ApplySpecDefaults(spec);
  if (absl::Status s = spec::ValidateSpec(*spec); !s.ok()) return s;
  return spec::DecodeSnapshotArms(snap, *spec);
}

}  // namespace

// Invalid UTF-8 in a string field is a parse failure, which protobuf also logs: keep it quiet.
extern "C" int LLVMFuzzerInitialize(int*, char***) {
  google::protobuf::SetLogHandler(nullptr);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string path = fuzz::WriteScratchFile(
      "model.snapshot", std::string_view(reinterpret_cast<const char*>(data), size));
  absl::StatusOr<v1::ModelSnapshot> snap = bandit::replay::ReadModelSnapshot(path);
  if (!snap.ok()) {
    FUZZ_CHECK(absl::IsInvalidArgument(snap.status()));
    return 0;
  }
  v1::ModelSpec spec;
  auto arms = ImportChecks(*snap, &spec);
  if (!arms.ok()) {
    FUZZ_CHECK(absl::IsInvalidArgument(arms.status()));
    return 0;
  }
  bandit::replay::SnapshotSpec rebuilt_spec;
  rebuilt_spec.name = spec.name();
  rebuilt_spec.policy = spec::ToPolicyConfig(spec);
  rebuilt_spec.layout = spec::ToFeatureLayout(spec);
  rebuilt_spec.posterior = spec::ToPosteriorOptions(spec);
  absl::StatusOr<v1::ModelSnapshot> rebuilt = bandit::replay::MakeModelSnapshot(rebuilt_spec, *arms);
  // MakeSpec refuses a half-life a Duration cannot carry exactly (this one came from a Duration,
  // but seconds near INT64_MAX round up to 2^63 as a double); nothing else.
  if (!rebuilt.ok() && absl::IsInvalidArgument(rebuilt.status()) &&
      absl::StrContains(rebuilt.status().message(), "forgetting_half_life")) {
    return 0;
  }
  if (!rebuilt.ok()) {
    std::fprintf(stderr, "MakeModelSnapshot: %s\n", rebuilt.status().ToString().c_str());
    std::abort();
  }
  v1::ModelSpec rebuilt_checked;
  auto again = ImportChecks(*rebuilt, &rebuilt_checked);
  FUZZ_CHECK(again.ok());
  FUZZ_CHECK(spec::CheckImmutableFields(spec, rebuilt_checked).ok());
  FUZZ_CHECK(rebuilt->arms_size() == snap->arms_size());
  for (int i = 0; i < rebuilt->arms_size(); ++i) {
    FUZZ_CHECK(rebuilt->arms(i).posterior() == (*arms)[i].second.Encode());
  }
  return 0;
}
