#include "replay/replay.h"

#include <algorithm>
#include <chrono>
#include <nlohmann/json.hpp>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "bandit/random.h"

namespace bandit::replay {
namespace {

double NowSeconds() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

std::string DefaultName(const ReplayTarget& t) {
  switch (t.kind) {
    case ReplayTarget::Kind::kLogged:
      return "logged";
    case ReplayTarget::Kind::kUniform:
      return "uniform";
    case ReplayTarget::Kind::kPolicy:
      break;
  }
  const PolicyConfig& c = t.policy;
  std::string name(PolicyKindName(c.kind));
  switch (c.kind) {
    case PolicyKind::kLinUcb:
      absl::StrAppend(&name, ":alpha=", c.alpha);
      break;
    case PolicyKind::kLinearTs:
      absl::StrAppend(&name, ":ts_scale=", c.ts_scale);
      break;
    case PolicyKind::kEpsilonGreedy:
      absl::StrAppend(&name, ":epsilon=", c.epsilon);
      break;
    case PolicyKind::kDecayingEpsilon:
      absl::StrAppend(&name, ":epsilon=", c.epsilon, ",epsilon_decay=", c.decay);
      break;
    case PolicyKind::kUcb1:
      absl::StrAppend(&name, ":ucb_c=", c.ucb_c);
      break;
    case PolicyKind::kBetaTs:
      break;
    case PolicyKind::kSoftmax:
      absl::StrAppend(&name, ":temperature=", c.temperature);
      break;
  }
  if (c.exploration_floor > 0) absl::StrAppend(&name, ",exploration_floor=", c.exploration_floor);
  return name;
}

}  // namespace

absl::StatusOr<ReplayTarget> ParseReplayTarget(std::string_view spec_view) {
  // Debian's Abseil has its own string_view; work on absl types from here on.
  const std::string spec_str(spec_view);
  const absl::string_view spec = spec_str;
  ReplayTarget t;
  t.name = std::string(spec);
  if (spec == "logged") {
    t.kind = ReplayTarget::Kind::kLogged;
    return t;
  }
  if (spec == "uniform") {
    t.kind = ReplayTarget::Kind::kUniform;
    return t;
  }
  const size_t colon = spec.find(':');
  const absl::string_view kind_name = spec.substr(0, colon);
  auto kind = ParsePolicyKind(std::string_view(kind_name.data(), kind_name.size()));
  if (!kind.ok()) return kind.status();
  t.policy.kind = *kind;
  if (colon != absl::string_view::npos) {
    for (absl::string_view kv : absl::StrSplit(spec.substr(colon + 1), ',', absl::SkipEmpty())) {
      const size_t eq = kv.find('=');
      double v;
      if (eq == absl::string_view::npos || !absl::SimpleAtod(kv.substr(eq + 1), &v)) {
        return absl::InvalidArgumentError(
            absl::StrCat("target \"", spec, "\": expected key=number, got \"", kv, "\""));
      }
      const absl::string_view key = kv.substr(0, eq);
      PolicyConfig& c = t.policy;
      if (key == "alpha")
        c.alpha = v;
      else if (key == "ts_scale")
        c.ts_scale = v;
      else if (key == "epsilon")
        c.epsilon = v;
      else if (key == "epsilon_decay")
        c.decay = v;
      else if (key == "ucb_c")
        c.ucb_c = v;
      else if (key == "temperature")
        c.temperature = v;
      else if (key == "exploration_floor")
        c.exploration_floor = v;
      else if (key == "optimistic_value")
        c.optimistic_value = v;
      else if (key == "optimistic_count")
        c.optimistic_count = v;
      else {
        return absl::InvalidArgumentError(
            absl::StrCat("target \"", spec, "\": unknown key \"", key, "\""));
      }
    }
  }
  if (auto s = ValidatePolicyConfig(t.policy); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("target \"", spec, "\": ", s.message()));
  }
  return t;
}

struct ReplayEngine::Target {
  ReplayTarget spec;
  std::unique_ptr<Policy> policy;  // null for baselines
  std::vector<Posterior> full;     // per arm index
  std::vector<Posterior> replay;   // per arm index
  OffPolicyAccumulator acc;
  Rng rng;
  Decision decision;
  int64_t replay_updates = 0;
  Target(ReplayTarget s, const OffPolicyOptions& o, uint64_t seed)
      : spec(std::move(s)), acc(o), rng(seed) {}
};

ReplayEngine::~ReplayEngine() = default;

absl::StatusOr<std::unique_ptr<ReplayEngine>> ReplayEngine::Create(const ReplayOptions& options,
                                                                   int context_dim,
                                                                   int arm_feature_dim) {
  if (context_dim < 0 || arm_feature_dim < 0) {
    return absl::InvalidArgumentError("dimensions must be >= 0");
  }
  std::unique_ptr<ReplayEngine> e(new ReplayEngine());
  e->options_ = options;
  e->layout_ = FeatureLayout{.bias = options.bias,
                             .context_dim = context_dim,
                             .arm_feature_dim = options.use_arm_features ? arm_feature_dim : 0};
  const int dim = e->layout_.dim();
  if (dim < 1) return absl::InvalidArgumentError("feature dimension is 0: enable bias");
  if (auto s = Posterior::Validate(dim, options.posterior); !s.ok()) return s;
  if (auto s = Posterior::Validate(dim, options.reward_model); !s.ok()) return s;
  if (auto s = ValidateOffPolicyOptions(options.estimators); !s.ok()) return s;
  std::vector<ReplayTarget> all;
  if (options.include_baselines) {
    all.push_back({ReplayTarget::Kind::kLogged, "", {}});
    all.push_back({ReplayTarget::Kind::kUniform, "", {}});
  }
  all.insert(all.end(), options.targets.begin(), options.targets.end());
  if (all.empty()) return absl::InvalidArgumentError("no targets to evaluate");
  for (size_t i = 0; i < all.size(); ++i) {
    ReplayTarget t = all[i];
    if (t.name.empty()) t.name = DefaultName(t);
    if (t.kind == ReplayTarget::Kind::kPolicy) {
      if (auto s = ValidatePolicyConfig(t.policy); !s.ok()) {
        return absl::InvalidArgumentError(absl::StrCat("target ", t.name, ": ", s.message()));
      }
    }
    auto target = std::make_unique<Target>(t, options.estimators, options.seed + i);
    if (t.kind == ReplayTarget::Kind::kPolicy) target->policy = MakePolicy(t.policy);
    e->targets_.push_back(std::move(target));
  }
  if (options.doubly_robust) {
    e->dm_ = std::make_unique<CrossFitRewardModel>(dim, options.reward_model);
  }
  return e;
}

int ReplayEngine::AddArm(const std::string& id) {
  const int index = static_cast<int>(arm_ids_.size());
  arm_index_.emplace(id, index);
  arm_ids_.push_back(id);
  for (auto& t : targets_) {
    if (!t->policy) continue;
    t->full.emplace_back(layout_.dim(), options_.posterior);
    t->replay.emplace_back(layout_.dim(), options_.posterior);
  }
  return index;
}

absl::Status ReplayEngine::MapArms(const LoggedEvent& e) {
  if (e.num_actions() < 1)
    return absl::InvalidArgumentError(absl::StrCat("line ", e.line, ": no candidates"));
  if (e.logged_index < 0 || e.logged_index >= e.num_actions()) {
    return absl::InvalidArgumentError(
        absl::StrCat("line ", e.line, ": logged index ", e.logged_index, " out of range"));
  }
  // Readers that share one action vector between rows (OBD) let us skip the lookups.
  if (e.actions.get() == cached_actions_) return absl::OkStatus();
  const auto& ids = *e.actions;
  arms_.resize(ids.size());
  for (size_t k = 0; k < ids.size(); ++k) {
    auto it = arm_index_.find(ids[k]);
    arms_[k] = it != arm_index_.end() ? it->second : AddArm(ids[k]);
  }
  cached_actions_ = e.actions.get();
  cached_actions_owner_ = e.actions;  // keeps the pointer from being reused by another vector
  return absl::OkStatus();
}

void ReplayEngine::BuildFeatures(const LoggedEvent& e) {
  const int k = e.num_actions();
  x_.resize(layout_.dim(), bandit::FeatureColumns(layout_, k));  // no-op while K is unchanged
  // Pass() checked the sizes; the arm features are arm_feature_dim x K column-major, i.e.
  // candidate-major as BuildFeatures takes them.
  const absl::Span<const double> context(e.context.data(), e.context.size());
  const absl::Span<const double> arm_features =
      layout_.arm_feature_dim > 0
          ? absl::Span<const double>(e.arm_features->data(), e.arm_features->size())
          : absl::Span<const double>();
  bandit::BuildFeatures(layout_, context, arm_features, k, x_);
}

absl::Status ReplayEngine::Pass(LogReader& reader, int pass, int passes, double start) {
  const bool evaluate = pass == passes;
  const bool fit_dm = dm_ != nullptr && pass == 1;
  LoggedEvent e;
  int64_t index = 0;
  const double pass_start = NowSeconds();
  double last_report = pass_start;
  auto report = [&](double now) {
    if (!options_.progress) return;
    ReplayProgress p;
    p.pass = pass;
    p.passes = passes;
    p.events = index;
    p.elapsed_seconds = now - start;
    p.rows_per_second = now > pass_start ? index / (now - pass_start) : 0.0;
    p.fraction = std::clamp((pass - 1 + reader.progress()) / passes, 0.0, 1.0);
    p.eta_seconds = p.fraction > 0 ? p.elapsed_seconds * (1 - p.fraction) / p.fraction : 0.0;
    options_.progress(p);
  };
  OffPolicyEvent ope;
  while (options_.max_events == 0 || index < options_.max_events) {
    auto got = reader.Next(&e);
    if (!got.ok()) return got.status();
    if (!*got) break;
    if (e.context.size() != layout_.context_dim) {
      return absl::InvalidArgumentError(absl::StrCat("line ", e.line, ": context has ",
                                                     e.context.size(), " values, expected ",
                                                     layout_.context_dim));
    }
    const int arm_dim = layout_.arm_feature_dim;
    if (arm_dim > 0 && (!e.arm_features || e.arm_features->rows() != arm_dim ||
                        e.arm_features->cols() != e.num_actions())) {
      return absl::InvalidArgumentError(absl::StrCat("line ", e.line, ": arm features are not ",
                                                     arm_dim, " x ", e.num_actions()));
    }
    if (auto s = MapArms(e); !s.ok()) return s;
    BuildFeatures(e);
    const int k = e.num_actions();
    const int logged = e.logged_index;
    const auto x_logged = x_.col(bandit::FeatureColumn(layout_, logged));
    if (fit_dm) dm_->Fit(index, arms_[logged], x_logged, e.reward);
    if (evaluate) {
      if (dm_ != nullptr) {
        rhat_.resize(k);
        for (int c = 0; c < k; ++c) {
          rhat_[c] = dm_->Predict(index, arms_[c], x_.col(bandit::FeatureColumn(layout_, c)));
        }
      }
      ptrs_.resize(k);
      for (auto& t : targets_) {
        ope = OffPolicyEvent();
        ope.propensity = e.propensity;
        ope.reward = e.reward;
        switch (t->spec.kind) {
          case ReplayTarget::Kind::kLogged:
            ope.target_prob = e.propensity;
            ope.replay_match = true;
            if (dm_) ope.dm_target = ope.dm_logged = rhat_[logged];
            break;
          case ReplayTarget::Kind::kUniform: {
            ope.target_prob = 1.0 / k;
            ope.replay_match = static_cast<int>(t->rng.Below(k)) == logged;
            if (dm_) {
              double s = 0.0;
              for (int c = 0; c < k; ++c) s += rhat_[c];
              ope.dm_target = s / k;
              ope.dm_logged = rhat_[logged];
            }
            break;
          }
          case ReplayTarget::Kind::kPolicy: {
            const int arm = arms_[logged];
            // Full learner: probabilities for IPS / SNIPS / DR.
            for (int c = 0; c < k; ++c) ptrs_[c] = &t->full[arms_[c]];
            Candidates full{x_, ptrs_, index};
            t->policy->Probabilities(full, &probs_);
            ope.target_prob = std::clamp(probs_[logged], 0.0, 1.0);
            if (dm_) {
              double s = 0.0;
              for (int c = 0; c < k; ++c) s += probs_[c] * rhat_[c];
              ope.dm_target = s;
              ope.dm_logged = rhat_[logged];
            }
            // Replay learner: its own draw.
            for (int c = 0; c < k; ++c) ptrs_[c] = &t->replay[arms_[c]];
            Candidates rep{x_, ptrs_, index};
            // Only the pick matters here: skip Choose's sort of the ranking.
            t->policy->ChooseUnranked(rep, t->rng, &t->decision);
            const bool match = t->decision.chosen == logged;
            ope.replay_match = match;
            // Learn after evaluating: the estimate at event i uses only events before i.
            t->full[arm].Update(x_logged, e.reward, 1.0, e.timestamp);
            if (match) {
              t->replay[arm].Update(x_logged, e.reward, 1.0, e.timestamp);
              ++t->replay_updates;
            }
            break;
          }
        }
        t->acc.Add(ope);
      }
    }
    ++index;
    if ((index & 1023) == 0 && options_.progress) {
      const double now = NowSeconds();
      if (now - last_report >= options_.progress_interval_seconds) {
        report(now);
        last_report = now;
      }
    }
  }
  const double end = NowSeconds();
  report(end);
  if (evaluate) {
    events_ = index;
    rows_per_second_ = end > pass_start ? index / (end - pass_start) : 0.0;
  }
  read_ = reader.stats();
  return absl::OkStatus();
}

absl::Status ReplayEngine::Run(LogReader& reader) {
  if (ran_) return absl::FailedPreconditionError("ReplayEngine::Run may be called once");
  ran_ = true;
  const double start = NowSeconds();
  passes_ = dm_ ? 2 : 1;
  for (int pass = 1; pass <= passes_; ++pass) {
    if (pass > 1) {
      if (auto s = reader.Rewind(); !s.ok()) return s;
    }
    if (auto s = Pass(reader, pass, passes_, start); !s.ok()) return s;
  }
  seconds_ = NowSeconds() - start;
  return absl::OkStatus();
}

ReplayResult ReplayEngine::Result() const {
  ReplayResult r;
  r.events = events_;
  r.passes = passes_;
  r.seconds = seconds_;
  r.rows_per_second = rows_per_second_;
  r.read = read_;
  r.arm_ids = arm_ids_;
  for (const auto& t : targets_) {
    TargetResult tr;
    tr.name = t->spec.name;
    tr.replay_updates = t->replay_updates;
    for (OffPolicyEstimator est : kAllOffPolicyEstimators) {
      tr.estimates[static_cast<int>(est)] = t->acc.Estimate(est);
    }
    r.targets.push_back(std::move(tr));
  }
  return r;
}

absl::StatusOr<std::vector<std::pair<std::string, Posterior>>> ReplayEngine::LearnedPosteriors(
    int target) const {
  if (target < 0 || target >= static_cast<int>(targets_.size()) || !targets_[target]->policy) {
    return absl::InvalidArgumentError(absl::StrCat("target ", target, " is not a policy target"));
  }
  std::vector<std::pair<std::string, Posterior>> out;
  out.reserve(arm_ids_.size());
  for (size_t a = 0; a < arm_ids_.size(); ++a) {
    out.emplace_back(arm_ids_[a], targets_[target]->full[a]);
  }
  return out;
}

absl::StatusOr<ReplayResult> Replay(LogReader& reader, const ReplayOptions& options) {
  auto engine = ReplayEngine::Create(options, reader.context_dim(), reader.arm_feature_dim());
  if (!engine.ok()) return engine.status();
  if (auto s = (*engine)->Run(reader); !s.ok()) return s;
  return (*engine)->Result();
}

std::string FormatReplayTable(const ReplayResult& r,
                              absl::Span<const OffPolicyEstimator> estimators) {
  size_t name_w = 6;
  for (const auto& t : r.targets) name_w = std::max(name_w, t.name.size());
  const int w = static_cast<int>(name_w);
  std::string out =
      absl::StrFormat("%-*s  %-11s  %9s  %23s  %9s  %9s  %7s  %7s  %s\n", w, "target", "estimator",
                      "value", "95% interval (CLT)", "std_err", "ess", "n", "matched",
                      "95% gamma (Fay-Feuer, IPS)");
  for (const auto& t : r.targets) {
    // "matched": events the replay learner learned from (policy targets only).
    const bool baseline = t.name == "logged" || t.name == "uniform";
    for (OffPolicyEstimator est : estimators) {
      const OffPolicyEstimate& e = t.estimate(est);
      // The gamma interval exists for IPS and clipped IPS with non-negative terms only.
      const std::string gamma = e.gamma_method == IntervalMethod::kGamma
                                    ? absl::StrFormat("[%9.6f, %9.6f]", e.gamma_lo, e.gamma_hi)
                                    : std::string("-");
      absl::StrAppendFormat(
          &out, "%-*s  %-11s  %9.6f  [%10.6f, %10.6f]  %9.6f  %9.1f  %7d  %7s  %s\n", w, t.name,
          std::string(OffPolicyEstimatorName(est)), e.value, e.lo, e.hi, e.std_error, e.ess,
          e.events, baseline ? std::string("-") : absl::StrCat(t.replay_updates), gamma);
    }
  }
  absl::StrAppendFormat(
      &out, "%d events over %d arms, %d skipped, %d filtered, %d pass(es), %.2f s, %.0f rows/s\n",
      r.events, r.arm_ids.size(), r.read.skipped, r.read.filtered, r.passes, r.seconds,
      r.rows_per_second);
  for (const std::string& m : r.read.messages) absl::StrAppend(&out, "skipped: ", m, "\n");
  return out;
}

std::string FormatReplayJson(const ReplayResult& r,
                             absl::Span<const OffPolicyEstimator> estimators) {
  nlohmann::json j;
  j["events"] = r.events;
  j["skipped"] = r.read.skipped;
  j["filtered"] = r.read.filtered;
  j["passes"] = r.passes;
  j["seconds"] = r.seconds;
  j["rows_per_second"] = r.rows_per_second;
  j["skipped_messages"] = r.read.messages;
  j["targets"] = nlohmann::json::array();
  for (const auto& t : r.targets) {
    nlohmann::json tj;
    tj["name"] = t.name;
    tj["replay_updates"] = t.replay_updates;
    tj["estimates"] = nlohmann::json::object();
    for (OffPolicyEstimator est : estimators) {
      const OffPolicyEstimate& e = t.estimate(est);
      nlohmann::json ej = {{"value", e.value},         {"lo", e.lo},   {"hi", e.hi},
                           {"std_error", e.std_error}, {"ess", e.ess}, {"events", e.events}};
      if (e.gamma_method == IntervalMethod::kGamma) {
        ej["gamma_lo"] = e.gamma_lo;
        ej["gamma_hi"] = e.gamma_hi;
      }
      tj["estimates"][std::string(OffPolicyEstimatorName(est))] = std::move(ej);
    }
    j["targets"].push_back(std::move(tj));
  }
  return j.dump(2);
}

}  // namespace bandit::replay
