#include "client/model_snapshot.h"

#include <cmath>
#include <fstream>
#include <sstream>
#include <unordered_set>

#include "absl/strings/str_cat.h"
#include "bandit/absl_compat.h"

namespace bandit::client {
namespace {

bool ValidModelName(const std::string& name) {
  if (name.empty() || name.size() > 64) return false;
  for (char c : name) {
    if (!((c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_' || c == '-')) return false;
  }
  return true;
}

}  // namespace

absl::StatusOr<bandit::v1::ModelSnapshot> MakeModelSnapshot(
    const SnapshotSpec& spec, const std::vector<std::pair<std::string, Posterior>>& arms) {
  if (!ValidModelName(spec.name)) {
    return absl::InvalidArgumentError(
        absl::StrCat("model name must match [a-z0-9_-]{1,64}, got \"", spec.name, "\""));
  }
  if (spec.context_dim < 0 || spec.arm_feature_dim < 0) {
    return absl::InvalidArgumentError("context_dim and arm_feature_dim must be >= 0");
  }
  if (auto s = ValidatePolicyConfig(spec.policy); !s.ok()) return s;
  const int dim = (spec.bias ? 1 : 0) + spec.context_dim + spec.arm_feature_dim;
  if (auto s = Posterior::Validate(dim, spec.posterior); !s.ok()) return s;

  bandit::v1::ModelSnapshot snap;
  snap.set_format_version(1);
  bandit::v1::ModelSpec* m = snap.mutable_spec();
  m->set_name(spec.name);
  // PolicyKind's numbers are the proto enum's (both are "never reused" lists of the same seven).
  m->set_policy(static_cast<bandit::v1::Policy>(static_cast<int>(spec.policy.kind)));
  m->set_context_dim(spec.context_dim);
  m->set_arm_feature_dim(spec.arm_feature_dim);
  m->set_bias(spec.bias);
  m->set_alpha(spec.policy.alpha);
  m->set_ts_scale(spec.policy.ts_scale);
  m->set_ridge_lambda(spec.posterior.ridge_lambda);
  m->set_exploration_floor(spec.policy.exploration_floor);
  m->set_epsilon(spec.policy.epsilon);
  m->set_epsilon_decay(spec.policy.decay);
  m->set_ucb_c(spec.policy.ucb_c);
  m->set_temperature(spec.policy.temperature);
  m->set_optimistic_value(spec.policy.optimistic_value);
  m->set_optimistic_count(spec.policy.optimistic_count);
  if (spec.posterior.forgetting_half_life > 0) {
    const double h = spec.posterior.forgetting_half_life;
    const double whole = std::floor(h);
    const int64_t seconds = static_cast<int64_t>(whole);
    const int32_t nanos = static_cast<int32_t>(std::llround((h - whole) * 1e9));
    // The server compares the posteriors' half-life with seconds + nanos * 1e-9 exactly.
    if (static_cast<double>(seconds) + nanos * 1e-9 != h) {
      return absl::InvalidArgumentError(absl::StrCat(
          "half-life ", h, " s is not exactly representable as a Duration; use whole seconds"));
    }
    m->mutable_forgetting_half_life()->set_seconds(seconds);
    m->mutable_forgetting_half_life()->set_nanos(nanos);
  }

  std::unordered_set<std::string> seen;
  for (size_t i = 0; i < arms.size(); ++i) {
    const auto& [id, p] = arms[i];
    if (id.empty() || !seen.insert(id).second) {
      return absl::InvalidArgumentError(
          absl::StrCat("arm ", i, ": id \"", id, "\" is empty or duplicated"));
    }
    if (p.dim() != dim) {
      return absl::InvalidArgumentError(absl::StrCat("arm \"", id, "\": posterior dimension ",
                                                     p.dim(), ", the spec implies ", dim));
    }
    if (p.options().ridge_lambda != spec.posterior.ridge_lambda ||
        p.options().forgetting_half_life != spec.posterior.forgetting_half_life) {
      return absl::InvalidArgumentError(
          absl::StrCat("arm \"", id, "\": posterior lambda / half-life differ from the spec's"));
    }
    bandit::v1::ArmSnapshot* a = snap.add_arms();
    a->set_arm_id(id);
    a->set_posterior(p.Encode());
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

}  // namespace bandit::client
