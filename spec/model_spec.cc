#include "spec/model_spec.h"

#include <cmath>
#include <unordered_set>

#include "absl/strings/str_cat.h"
#include "bandit/absl_compat.h"
#include "spec/request_validation.h"

namespace spec {
namespace {

using bandit::v1::ModelSpec;

constexpr int kMaxDim = 4096;
constexpr int kMaxCandidatesLimit = 100000;

double Seconds(const google::protobuf::Duration& d) { return d.seconds() + d.nanos() * 1e-9; }

absl::Status Bad(std::string_view field, std::string_view rule, double got) {
  return absl::InvalidArgumentError(
      absl::StrCat("spec.", bandit::Sv(field), " ", bandit::Sv(rule), ", got ", got));
}

}  // namespace

bandit::PolicyKind ToPolicyKind(bandit::v1::Policy p) {
  switch (p) {
    case bandit::v1::LINEAR_TS:
      return bandit::PolicyKind::kLinearTs;
    case bandit::v1::EPSILON_GREEDY:
      return bandit::PolicyKind::kEpsilonGreedy;
    case bandit::v1::DECAYING_EPSILON:
      return bandit::PolicyKind::kDecayingEpsilon;
    case bandit::v1::UCB1:
      return bandit::PolicyKind::kUcb1;
    case bandit::v1::BETA_TS:
      return bandit::PolicyKind::kBetaTs;
    case bandit::v1::SOFTMAX:
      return bandit::PolicyKind::kSoftmax;
    case bandit::v1::LINUCB:
    case bandit::v1::POLICY_UNSPECIFIED:
    default:
      return bandit::PolicyKind::kLinUcb;
  }
}

bandit::v1::Policy ToProtoPolicy(bandit::PolicyKind kind) {
  switch (kind) {
    case bandit::PolicyKind::kLinUcb:
      return bandit::v1::LINUCB;
    case bandit::PolicyKind::kLinearTs:
      return bandit::v1::LINEAR_TS;
    case bandit::PolicyKind::kEpsilonGreedy:
      return bandit::v1::EPSILON_GREEDY;
    case bandit::PolicyKind::kDecayingEpsilon:
      return bandit::v1::DECAYING_EPSILON;
    case bandit::PolicyKind::kUcb1:
      return bandit::v1::UCB1;
    case bandit::PolicyKind::kBetaTs:
      return bandit::v1::BETA_TS;
    case bandit::PolicyKind::kSoftmax:
      return bandit::v1::SOFTMAX;
  }
  return bandit::v1::LINUCB;
}

void ApplySpecDefaults(ModelSpec* spec) {
  if (spec->policy() == bandit::v1::POLICY_UNSPECIFIED) spec->set_policy(bandit::v1::LINUCB);
  if (!spec->has_bias()) spec->set_bias(true);
  if (!spec->has_alpha()) spec->set_alpha(1.0);
  if (!spec->has_ts_scale()) spec->set_ts_scale(1.0);
  if (!spec->has_ridge_lambda()) spec->set_ridge_lambda(1.0);
  if (!spec->has_reward_window()) spec->mutable_reward_window()->set_seconds(3600);
  if (!spec->has_reward_min()) spec->set_reward_min(0.0);
  if (!spec->has_reward_max()) spec->set_reward_max(1.0);
  if (!spec->has_max_candidates()) spec->set_max_candidates(1000);
  if (!spec->has_epsilon()) spec->set_epsilon(0.1);
  if (!spec->has_epsilon_decay()) spec->set_epsilon_decay(100.0);
  if (!spec->has_ucb_c()) spec->set_ucb_c(2.0);
  if (!spec->has_temperature()) spec->set_temperature(0.1);
  if (spec->imputation() == bandit::v1::IMPUTATION_UNSPECIFIED) {
    spec->set_imputation(bandit::v1::IMPUTE_DEFAULT_REWARD);
  }
  if (spec->late_rewards() == bandit::v1::LATE_REWARDS_UNSPECIFIED) {
    spec->set_late_rewards(bandit::v1::REJECT_LATE);
  }
}

absl::Status ValidateModelName(std::string_view name, std::string_view field) {
  if (name.empty() || name.size() > 64) {
    return absl::InvalidArgumentError(
        absl::StrCat(bandit::Sv(field), " must be 1 to 64 characters of [a-z0-9_-], got \"",
                     bandit::Sv(name), "\""));
  }
  for (char c : name) {
    if (!((c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_' || c == '-')) {
      return absl::InvalidArgumentError(absl::StrCat(
          bandit::Sv(field), " must match [a-z0-9_-]{1,64}, got \"", bandit::Sv(name), "\""));
    }
  }
  return absl::OkStatus();
}

absl::Status ValidateSpec(const ModelSpec& spec) {
  if (auto s = ValidateModelName(spec.name(), "spec.name"); !s.ok()) return s;
  if (!bandit::v1::Policy_IsValid(spec.policy()) ||
      spec.policy() == bandit::v1::POLICY_UNSPECIFIED) {
    return Bad("policy", "must be a known policy", spec.policy());
  }
  if (spec.context_dim() < 0 || spec.context_dim() > kMaxDim) {
    return Bad("context_dim", absl::StrCat("must be in [0, ", kMaxDim, "]"), spec.context_dim());
  }
  if (spec.arm_feature_dim() < 0 || spec.arm_feature_dim() > kMaxDim) {
    return Bad("arm_feature_dim", absl::StrCat("must be in [0, ", kMaxDim, "]"),
               spec.arm_feature_dim());
  }
  if (ToFeatureLayout(spec).dim() < 1) {
    return absl::InvalidArgumentError(
        "spec.context_dim: the model has no features (context_dim + arm_feature_dim = 0 and "
        "bias off)");
  }
  auto finite = [](double v) { return std::isfinite(v); };
  if (!finite(spec.alpha()) || spec.alpha() < 0) return Bad("alpha", "must be >= 0", spec.alpha());
  if (!finite(spec.ts_scale()) || spec.ts_scale() <= 0)
    return Bad("ts_scale", "must be > 0", spec.ts_scale());
  if (!finite(spec.ridge_lambda()) || !(spec.ridge_lambda() >= kMinRidgeLambda) ||
      !(spec.ridge_lambda() <= kMaxRidgeLambda))
    return Bad("ridge_lambda", "must be in [1e-100, 1e100]", spec.ridge_lambda());
  if (!finite(spec.exploration_floor()) || spec.exploration_floor() < 0 ||
      spec.exploration_floor() >= 1)
    return Bad("exploration_floor", "must be in [0, 1)", spec.exploration_floor());
  if (Seconds(spec.forgetting_half_life()) < 0)
    return Bad("forgetting_half_life", "must be >= 0 s", Seconds(spec.forgetting_half_life()));
  if (Seconds(spec.reward_window()) < 1e-3)
    return Bad("reward_window", "must be >= 1 ms (in s)", Seconds(spec.reward_window()));
  if (Seconds(spec.reward_window()) > 366.0 * 86400)
    return Bad("reward_window", "must be <= 366 days (in s)", Seconds(spec.reward_window()));
  if (!finite(spec.reward_min()) || !finite(spec.reward_max()) ||
      spec.reward_min() >= spec.reward_max())
    return absl::InvalidArgumentError(
        absl::StrCat("spec.reward_min must be < spec.reward_max, got [", spec.reward_min(), ", ",
                     spec.reward_max(), "]"));
  if (std::abs(spec.reward_min()) > kMaxAbsReward || std::abs(spec.reward_max()) > kMaxAbsReward)
    return absl::InvalidArgumentError(absl::StrCat("spec.reward_min and spec.reward_max must be in [",
                                                   -kMaxAbsReward, ", ", kMaxAbsReward, "], got [",
                                                   spec.reward_min(), ", ", spec.reward_max(), "]"));
  if (!finite(spec.default_reward()) || spec.default_reward() < spec.reward_min() ||
      spec.default_reward() > spec.reward_max())
    return Bad("default_reward", "must be inside [reward_min, reward_max]", spec.default_reward());
  if (spec.max_candidates() < 1 || spec.max_candidates() > kMaxCandidatesLimit)
    return Bad("max_candidates", absl::StrCat("must be in [1, ", kMaxCandidatesLimit, "]"),
               spec.max_candidates());
  if (!bandit::v1::Imputation_IsValid(spec.imputation()) ||
      spec.imputation() == bandit::v1::IMPUTATION_UNSPECIFIED) {
    return Bad("imputation", "must be a known imputation", spec.imputation());
  }
  if (!bandit::v1::LateRewards_IsValid(spec.late_rewards()) ||
      spec.late_rewards() == bandit::v1::LATE_REWARDS_UNSPECIFIED) {
    return Bad("late_rewards", "must be REJECT_LATE or LEARN_LATE", spec.late_rewards());
  }
  if (absl::Status s = bandit::ValidatePolicyConfig(ToPolicyConfig(spec)); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("spec: ", s.message()));
  }
  return absl::OkStatus();
}

absl::Status CheckImmutableFields(const ModelSpec& current, const ModelSpec& requested) {
  auto immutable = [](std::string_view field) {
    return absl::InvalidArgumentError(
        absl::StrCat("spec.", bandit::Sv(field), " cannot change after the model is created"));
  };
  if (current.name() != requested.name()) return immutable("name");
  if (current.context_dim() != requested.context_dim()) return immutable("context_dim");
  if (current.arm_feature_dim() != requested.arm_feature_dim()) return immutable("arm_feature_dim");
  if (current.bias() != requested.bias()) return immutable("bias");
  if (current.ridge_lambda() != requested.ridge_lambda()) return immutable("ridge_lambda");
  if (Seconds(current.forgetting_half_life()) != Seconds(requested.forgetting_half_life()))
    return immutable("forgetting_half_life");
  return absl::OkStatus();
}

bandit::PolicyConfig ToPolicyConfig(const ModelSpec& spec) {
  bandit::PolicyConfig c;
  c.kind = ToPolicyKind(spec.policy());
  c.alpha = spec.alpha();
  c.ts_scale = spec.ts_scale();
  c.epsilon = spec.epsilon();
  c.decay = spec.epsilon_decay();
  c.ucb_c = spec.ucb_c();
  c.temperature = spec.temperature();
  c.exploration_floor = spec.exploration_floor();
  c.optimistic_value = spec.optimistic_value();
  c.optimistic_count = spec.optimistic_count();
  return c;
}

bandit::PosteriorOptions ToPosteriorOptions(const ModelSpec& spec) {
  bandit::PosteriorOptions o;
  o.ridge_lambda = spec.ridge_lambda();
  o.forgetting_half_life = Seconds(spec.forgetting_half_life());
  return o;
}

bandit::FeatureLayout ToFeatureLayout(const ModelSpec& spec) {
  bandit::FeatureLayout l;
  l.bias = !spec.has_bias() || spec.bias();
  l.context_dim = spec.context_dim();
  l.arm_feature_dim = spec.arm_feature_dim();
  return l;
}

int64_t RewardWindowMicros(const ModelSpec& spec) {
  return spec.reward_window().seconds() * 1000000 + spec.reward_window().nanos() / 1000;
}

absl::StatusOr<ModelSpec> MakeSpec(std::string_view name, const bandit::PolicyConfig& policy,
                                   const bandit::FeatureLayout& layout,
                                   const bandit::PosteriorOptions& posterior) {
  ModelSpec m;
  m.set_name(std::string(name));
  m.set_policy(ToProtoPolicy(policy.kind));
  m.set_context_dim(layout.context_dim);
  m.set_arm_feature_dim(layout.arm_feature_dim);
  m.set_bias(layout.bias);
  m.set_alpha(policy.alpha);
  m.set_ts_scale(policy.ts_scale);
  m.set_ridge_lambda(posterior.ridge_lambda);
  m.set_exploration_floor(policy.exploration_floor);
  m.set_epsilon(policy.epsilon);
  m.set_epsilon_decay(policy.decay);
  m.set_ucb_c(policy.ucb_c);
  m.set_temperature(policy.temperature);
  m.set_optimistic_value(policy.optimistic_value);
  m.set_optimistic_count(policy.optimistic_count);
  if (posterior.forgetting_half_life > 0) {
    const double h = posterior.forgetting_half_life;
    // Beyond int64 seconds a Duration cannot carry it (and the cast below would be undefined).
    if (!(h < 0x1p63)) {
      return absl::InvalidArgumentError(absl::StrCat(
          "spec.forgetting_half_life ", h, " s does not fit a Duration (int64 seconds)"));
    }
    const double whole = std::floor(h);
    const int64_t seconds = static_cast<int64_t>(whole);
    const int32_t nanos = static_cast<int32_t>(std::llround((h - whole) * 1e9));
    // Import compares the posteriors' half-life with seconds + nanos * 1e-9 exactly.
    if (static_cast<double>(seconds) + nanos * 1e-9 != h) {
      return absl::InvalidArgumentError(
          absl::StrCat("spec.forgetting_half_life ", h,
                       " s is not exactly representable as a Duration; use whole seconds"));
    }
    m.mutable_forgetting_half_life()->set_seconds(seconds);
    m.mutable_forgetting_half_life()->set_nanos(nanos);
  }
  ApplySpecDefaults(&m);
  if (absl::Status s = ValidateSpec(m); !s.ok()) return s;
  return m;
}

namespace {

// Statistics within kMaxAbsStatistic (model_spec.h says why). InvalidArgument naming the first
// that is not.
absl::Status CheckStatistics(const bandit::Posterior& p, const std::string& field) {
  auto bad = [&](const std::string& what, double v) {
    return absl::InvalidArgumentError(absl::StrCat(
        field, " statistic ", what, " = ", v, " exceeds ", kMaxAbsStatistic,
        " in magnitude: no learning reaches it, and updates from it could overflow"));
  };
  if (!(std::abs(p.weight_sum()) <= kMaxAbsStatistic)) return bad("weight_sum", p.weight_sum());
  if (!(std::abs(p.reward_sum()) <= kMaxAbsStatistic)) return bad("reward_sum", p.reward_sum());
  if (!(std::abs(p.reward_sq_sum()) <= kMaxAbsStatistic))
    return bad("reward_sq_sum", p.reward_sq_sum());
  for (int i = 0; i < p.dim(); ++i) {
    if (!(std::abs(p.stats_xr()(i)) <= kMaxAbsStatistic)) {
      return bad(absl::StrCat("b[", i, "]"), p.stats_xr()(i));
    }
    for (int j = i; j < p.dim(); ++j) {
      if (!(std::abs(p.stats_xx(i, j)) <= kMaxAbsStatistic)) {
        return bad(absl::StrCat("S[", i, "][", j, "]"), p.stats_xx(i, j));
      }
    }
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<std::vector<std::pair<std::string, bandit::Posterior>>> DecodeSnapshotArms(
    const bandit::v1::ModelSnapshot& snap, const ModelSpec& spec) {
  const bandit::FeatureLayout layout = ToFeatureLayout(spec);
  const bandit::PosteriorOptions po = ToPosteriorOptions(spec);
  std::vector<std::pair<std::string, bandit::Posterior>> arms;
  arms.reserve(snap.arms_size());
  std::unordered_set<std::string_view> seen;
  for (int i = 0; i < snap.arms_size(); ++i) {
    const bandit::v1::ArmSnapshot& a = snap.arms(i);
    const std::string field = absl::StrCat("snapshot.arms[", i, "]");
    if (absl::Status s = ValidateId(a.arm_id(), field + ".arm_id"); !s.ok()) return s;
    if (!seen.insert(a.arm_id()).second) {
      return absl::InvalidArgumentError(
          absl::StrCat(field, ".arm_id \"", a.arm_id(), "\" is duplicated"));
    }
    absl::StatusOr<bandit::Posterior> p = bandit::Posterior::Decode(a.posterior());
    if (!p.ok()) {
      return absl::InvalidArgumentError(absl::StrCat(field, ".posterior: ", p.status().message()));
    }
    if (p->dim() != layout.dim()) {
      return absl::InvalidArgumentError(absl::StrCat(field, ".posterior has dimension ", p->dim(),
                                                     "; the spec implies ", layout.dim()));
    }
    if (p->options().ridge_lambda != po.ridge_lambda ||
        p->options().forgetting_half_life != po.forgetting_half_life) {
      return absl::InvalidArgumentError(absl::StrCat(
          field, ".posterior was trained with another ridge_lambda or forgetting_half_life"));
    }
    if (absl::Status s = CheckStatistics(*p, field + ".posterior"); !s.ok()) return s;
    arms.emplace_back(a.arm_id(), *std::move(p));
  }
  return arms;
}

}  // namespace spec
