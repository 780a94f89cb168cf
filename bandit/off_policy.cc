#include "bandit/off_policy.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"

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

absl::Status ValidateOffPolicyOptions(const OffPolicyOptions& options) {
  if (!(options.clip > 0.0) || !std::isfinite(options.clip)) {
    return absl::InvalidArgumentError(absl::StrCat("clip must be > 0, got ", options.clip));
  }
  if (!(options.z > 0.0) || !std::isfinite(options.z)) {
    return absl::InvalidArgumentError(absl::StrCat("z must be > 0, got ", options.z));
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
  return out;
}

OffPolicyEstimate OffPolicyAccumulator::Estimate(OffPolicyEstimator e) const {
  const double n = static_cast<double>(n_);
  const double kish = w_.sum_sq > 0 ? w_.sum * w_.sum / w_.sum_sq : 0.0;
  switch (e) {
    case OffPolicyEstimator::kReplay:
      return MeanEstimate(replay_, static_cast<double>(matched_), static_cast<double>(matched_));
    case OffPolicyEstimator::kIps:
      return MeanEstimate(ips_, n, kish);
    case OffPolicyEstimator::kClippedIps:
      return MeanEstimate(clipped_, n, cw_.sum_sq > 0 ? cw_.sum * cw_.sum / cw_.sum_sq : 0.0);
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
