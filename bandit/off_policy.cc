#include "bandit/off_policy.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "bandit/incomplete_gamma.h"

namespace bandit {

std::string_view OffPolicyEstimatorName(OffPolicyEstimator e) {
  switch (e) {
    case OffPolicyEstimator::kReplay:
      return "replay";
    case OffPolicyEstimator::kIps:
      return "ips";
    case OffPolicyEstimator::kClippedIps:
      return "clipped_ips";
    case OffPolicyEstimator::kSnips:
      return "snips";
    case OffPolicyEstimator::kDr:
      return "dr";
  }
  return "unknown";
}

std::string_view IntervalMethodName(IntervalMethod m) {
  switch (m) {
    case IntervalMethod::kClt:
      return "clt";
    case IntervalMethod::kGamma:
      return "gamma";
  }
  return "unknown";
}

absl::Status ValidateOffPolicyOptions(const OffPolicyOptions& options) {
  if (!(options.clip > 0.0) || !std::isfinite(options.clip)) {
    return absl::InvalidArgumentError(absl::StrCat("clip must be > 0, got ", options.clip));
  }
  if (!(options.z > 0.0) || !std::isfinite(options.z)) {
    return absl::InvalidArgumentError(absl::StrCat("z must be > 0, got ", options.z));
  }
  if (!(options.gamma_reward_bound > 0.0) || !std::isfinite(options.gamma_reward_bound)) {
    return absl::InvalidArgumentError(
        absl::StrCat("gamma_reward_bound must be > 0, got ", options.gamma_reward_bound));
  }
  return absl::OkStatus();
}

void OffPolicyAccumulator::Add(const OffPolicyEvent& e) {
  ++n_;
  const double w = e.target_prob / e.propensity;
  const double cw = std::min(w, options_.clip);
  const double r = e.reward;
  w_.Add(w);
  cw_.Add(cw);
  ips_.Add(w * r);
  clipped_.Add(cw * r);
  w2r_ += w * w * r;
  max_w_ = std::max(max_w_, w);
  max_reward_ = std::max(max_reward_, r);
  if (w * r < 0.0) negative_term_ = true;
  if (e.replay_match.has_value() && *e.replay_match) {
    ++matched_;
    replay_.Add(r);
  }
  double dm_target = 0.0;
  double dm_logged = 0.0;
  if (e.dm_target.has_value() && e.dm_logged.has_value()) {
    dm_target = *e.dm_target;
    dm_logged = *e.dm_logged;
  }
  dr_.Add(dm_target + w * (r - dm_logged));
}

void OffPolicyAccumulator::Merge(const OffPolicyAccumulator& o) {
  n_ += o.n_;
  matched_ += o.matched_;
  replay_.Merge(o.replay_);
  w_.Merge(o.w_);
  cw_.Merge(o.cw_);
  ips_.Merge(o.ips_);
  clipped_.Merge(o.clipped_);
  dr_.Merge(o.dr_);
  w2r_ += o.w2r_;
  max_w_ = std::max(max_w_, o.max_w_);
  max_reward_ = std::max(max_reward_, o.max_reward_);
  negative_term_ = negative_term_ || o.negative_term_;
}

// Mean of `count` terms with the CLT interval; the sample variance uses the n - 1 denominator.
OffPolicyEstimate OffPolicyAccumulator::MeanEstimate(const Moments& m, double count,
                                                     double ess) const {
  OffPolicyEstimate out;
  out.events = static_cast<int64_t>(count);
  out.ess = ess;
  if (count <= 0) return out;
  out.value = m.sum / count;
  if (count > 1) {
    const double var = std::max(0.0, (m.sum_sq - count * out.value * out.value) / (count - 1));
    out.std_error = std::sqrt(var / count);
  }
  out.lo = out.value - options_.z * out.std_error;
  out.hi = out.value + options_.z * out.std_error;
  out.gamma_lo = out.lo;
  out.gamma_hi = out.hi;
  return out;
}

void OffPolicyAccumulator::AddGammaInterval(const Moments& terms, double max_weight,
                                            OffPolicyEstimate& out) const {
  if (negative_term_ || n_ == 0) return;  // keeps the CLT copy and gamma_method = kClt
  const double n = static_cast<double>(n_);
  // Two-sided level of the CLT interval: alpha = 2 (1 - Phi(z)).
  const double alpha = std::erfc(options_.z / std::sqrt(2.0));
  const double y = terms.sum / n;
  const double v = terms.sum_sq / (n * n);
  const double w_m = max_weight * std::max(options_.gamma_reward_bound, max_reward_) / n;
  out.gamma_method = IntervalMethod::kGamma;
  // y > 0 implies v > 0 here (non-negative terms, one of them positive).
  out.gamma_lo = y > 0.0 ? (v / y) * InverseRegularizedGammaP(y * y / v, alpha / 2) : 0.0;
  const double y_up = y + w_m;
  const double v_up = v + w_m * w_m;
  out.gamma_hi = y_up > 0.0
                     ? (v_up / y_up) * InverseRegularizedGammaP(y_up * y_up / v_up, 1 - alpha / 2)
                     : 0.0;
}

OffPolicyEstimate OffPolicyAccumulator::Estimate(OffPolicyEstimator e) const {
  const double n = static_cast<double>(n_);
  const double kish = w_.sum_sq > 0 ? w_.sum * w_.sum / w_.sum_sq : 0.0;
  switch (e) {
    case OffPolicyEstimator::kReplay:
      return MeanEstimate(replay_, static_cast<double>(matched_), static_cast<double>(matched_));
    case OffPolicyEstimator::kIps: {
      OffPolicyEstimate out = MeanEstimate(ips_, n, kish);
      AddGammaInterval(ips_, max_w_, out);
      return out;
    }
    case OffPolicyEstimator::kClippedIps: {
      OffPolicyEstimate out =
          MeanEstimate(clipped_, n, cw_.sum_sq > 0 ? cw_.sum * cw_.sum / cw_.sum_sq : 0.0);
      AddGammaInterval(clipped_, std::min(max_w_, options_.clip), out);
      return out;
    }
    case OffPolicyEstimator::kDr:
      return MeanEstimate(dr_, n, kish);
    case OffPolicyEstimator::kSnips: {
      OffPolicyEstimate out;
      out.events = n_;
      out.ess = kish;
      if (w_.sum <= 0) return out;
      const double v = ips_.sum / w_.sum;
      out.value = v;
      // sum w^2 (r - V)^2 = sum (w r)^2 - 2 V sum w^2 r + V^2 sum w^2.
      const double num = std::max(0.0, ips_.sum_sq - 2.0 * v * w2r_ + v * v * w_.sum_sq);
      out.std_error = std::sqrt(num) / w_.sum;
      out.lo = v - options_.z * out.std_error;
      out.hi = v + options_.z * out.std_error;
      out.gamma_lo = out.lo;
      out.gamma_hi = out.hi;
      return out;
    }
  }
  return {};
}

void CrossFitRewardModel::Fit(int64_t event_index, int action,
                              const Eigen::Ref<const Eigen::VectorXd>& x, double r) {
  while (static_cast<int>(folds_[0].size()) <= action) {
    for (auto& fold : folds_) fold.emplace_back(dim_, options_);
  }
  folds_[FoldOf(event_index)][action].Update(x, r);
}

double CrossFitRewardModel::Predict(int64_t event_index, int action,
                                    const Eigen::Ref<const Eigen::VectorXd>& x) const {
  const auto& fold = folds_[1 - FoldOf(event_index)];
  if (action < 0 || action >= static_cast<int>(fold.size())) return 0.0;
  return fold[action].Mean(x);
}

}  // namespace bandit
