// The request checks of spec/ (spec/request_validation.h, spec/model_spec.h) on every RPC's
// request message, parsed from raw bytes with protobuf's ParseFromArray (libprotobuf-mutator,
// which would mutate messages structurally, is not in Debian; byte mutations of valid seeds
// reach most fields anyway).
//
// Input: [u8 tag][u8 dim] then the serialized request; tag % 11 selects the message (the RPC),
// dim % 65 is the model dimension features are converted against.
// Checked: no crash; every rejection is InvalidArgument with a message; a spec that validates
// converts to the library types, passes its own immutability check and, rebuilt by
// spec::MakeSpec from those types (what `banditctl replay --out` does), validates again.
#include <cstdint>
#include <string>

#include <Eigen/Core>

#include "absl/status/status.h"
#include "bandit/policy.h"
#include "bandit/v1/bandit.pb.h"
#include "fuzz/fuzz_util.h"
#include "google/protobuf/stubs/logging.h"
#include "spec/model_spec.h"
#include "spec/request_validation.h"

namespace {

namespace v1 = bandit::v1;

void CheckRejection(const absl::Status& s) {
  FUZZ_CHECK(s.ok() || (absl::IsInvalidArgument(s) && !s.message().empty()));
}

void CheckName(const std::string& name, const char* field) {
  CheckRejection(spec::ValidateModelName(name, field));
}
void CheckId(const std::string& id, const char* field) {
  CheckRejection(spec::ValidateId(id, field));
}

void CheckFeatures(const v1::Features& f, int dim, const char* field) {
  Eigen::VectorXd out(dim);
  const absl::Status s = spec::FeaturesToVector(f, dim, field, out);
  CheckRejection(s);
  if (s.ok()) FUZZ_CHECK(out.allFinite());
}

// CreateModel / UpdateModel / ImportModel: defaults, validation, conversions.
bool CheckSpec(v1::ModelSpec spec) {
  spec::ApplySpecDefaults(&spec);
  const absl::Status s = spec::ValidateSpec(spec);
  CheckRejection(s);
  if (!s.ok()) return false;
  CheckRejection(spec::ValidateModelName(spec.name(), "spec.name"));
  FUZZ_CHECK(spec::CheckImmutableFields(spec, spec).ok());
  const bandit::PolicyConfig policy = spec::ToPolicyConfig(spec);
  const bandit::PosteriorOptions posterior = spec::ToPosteriorOptions(spec);
  const bandit::FeatureLayout layout = spec::ToFeatureLayout(spec);
  FUZZ_CHECK(spec::RewardWindowMicros(spec) > 0);
  FUZZ_CHECK(bandit::ValidatePolicyConfig(policy).ok());
  FUZZ_CHECK(bandit::Posterior::Validate(layout.dim(), posterior).ok());
  FUZZ_CHECK(spec::ToProtoPolicy(spec::ToPolicyKind(spec.policy())) == spec.policy());
  absl::StatusOr<v1::ModelSpec> rebuilt = spec::MakeSpec(spec.name(), policy, layout, posterior);
  CheckRejection(rebuilt.status());
  if (rebuilt.ok()) {
    FUZZ_CHECK(spec::ValidateSpec(*rebuilt).ok());
    FUZZ_CHECK(spec::CheckImmutableFields(spec, *rebuilt).ok());
  }
  return true;
}

template <typename M>
bool Parse(std::string_view bytes, M* m) {
  return m->ParseFromArray(bytes.data(), static_cast<int>(bytes.size()));
}

}  // namespace

// Invalid UTF-8 in a string field is a parse failure, which protobuf also logs: keep it quiet.
extern "C" int LLVMFuzzerInitialize(int*, char***) {
  google::protobuf::SetLogHandler(nullptr);
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  fuzz::Bytes in(data, size);
  const int tag = in.U8() % 11;
  const int dim = in.U8() % 65;
  const std::string_view msg = in.Rest();
  switch (tag) {
    case 0: {
      v1::CreateModelRequest req;
      if (Parse(msg, &req)) CheckSpec(req.spec());
      break;
    }
    case 1: {
      v1::UpdateModelRequest req;
      if (Parse(msg, &req)) CheckSpec(req.spec());
      break;
    }
    case 2: {
      v1::GetModelRequest req;
      if (Parse(msg, &req)) CheckName(req.name(), "name");
      break;
    }
    case 3: {
      v1::DeleteModelRequest req;
      if (Parse(msg, &req)) CheckName(req.name(), "name");
      break;
    }
    case 4: {
      v1::ChooseRequest req;
      if (!Parse(msg, &req)) break;
      CheckName(req.model(), "model");
      CheckFeatures(req.context(), dim, "context");
      for (const v1::Candidate& c : req.candidates()) {
        CheckId(c.arm_id(), "candidates[i].arm_id");
        CheckFeatures(c.features(), dim / 2, "candidates[i].features");
      }
      if (!req.event_id().empty()) CheckId(req.event_id(), "event_id");
      break;
    }
    case 5: {
      v1::RewardRequest req;
      if (!Parse(msg, &req)) break;
      CheckId(req.event_id(), "event_id");
      if (!req.model().empty()) CheckName(req.model(), "model");
      break;
    }
    case 6: {
      v1::ActivateRequest req;
      if (!Parse(msg, &req)) break;
      CheckId(req.event_id(), "event_id");
      if (!req.model().empty()) CheckName(req.model(), "model");
      break;
    }
    case 7: {
      v1::GetRegretRequest req;
      if (Parse(msg, &req)) CheckName(req.model(), "model");
      break;
    }
    case 8: {
      v1::GetArmRequest req;
      if (!Parse(msg, &req)) break;
      CheckName(req.model(), "model");
      CheckId(req.arm_id(), "arm_id");
      CheckFeatures(req.context(), dim, "context");
      CheckFeatures(req.arm_features(), dim / 2, "arm_features");
      break;
    }
    case 9: {
      v1::ExportDecisionsRequest req;
      if (Parse(msg, &req)) CheckName(req.model(), "model");
      break;
    }
    case 10: {
      v1::ImportModelRequest req;
      if (!Parse(msg, &req)) break;
      v1::ModelSpec spec = req.snapshot().spec();
      if (!CheckSpec(spec)) break;
      spec::ApplySpecDefaults(&spec);
      auto arms = spec::DecodeSnapshotArms(req.snapshot(), spec);
      CheckRejection(arms.status());
      if (arms.ok()) FUZZ_CHECK(arms->size() == static_cast<size_t>(req.snapshot().arms_size()));
      break;
    }
  }
  return 0;
}
