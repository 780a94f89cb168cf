// Streaming off-policy estimators of a target policy's value from logged bandit feedback, and a
// cross-fitted ridge direct-method reward model for doubly robust estimation.
//
// Each logged event i carries the logged action a_i, its logging propensity p_i = mu(a_i | x_i),
// the reward r_i and, from the target policy pi, the probability pi_i = pi(a_i | x_i). The
// importance weight is w_i = pi_i / p_i. The quantity estimated is the target's expected reward
// per decision, V(pi) = E_x sum_a pi(a|x) E[r | x, a].
//
// Estimators (n events; every interval is value +- z * se, z = 1.96 by default):
//
//   Replay (rejection sampling, Li et al. 2011). The target draws its own action for x_i; the
//     event is kept ("matched") when it equals a_i. V = mean of r over the m matched events.
//     Unbiased only when the log is uniform random (then the kept events are a sample of the
//     target's own traffic); with a non-uniform log it estimates a reweighted value and is
//     biased. se^2 = s_r^2 / m (s_r^2 the sample variance of the matched rewards). ESS = m,
//     which is about n / K for a uniform log over K actions.
//
//   IPS (inverse propensity scoring, Horvitz-Thompson). V = (1/n) sum w_i r_i. Unbiased when
//     p_i > 0 wherever pi puts mass and the propensities are the true ones. Variance grows with
//     E[w^2 r^2]: tiny propensities (OBD has 1e-6) make it heavy-tailed.
//     se^2 = s^2 / n, s^2 the sample variance of the terms w_i r_i.
//
//   Clipped IPS. As IPS with w_i replaced by min(w_i, M), M = clip (default 100). Bias is
//     -(1/n) E sum (w - M)_+ r <= 0 for non-negative rewards (it under-estimates); variance is
//     bounded by M^2 E[r^2] / n. se as for IPS on the clipped terms.
//
//   SNIPS (self-normalised IPS, a ratio estimator). V = sum w_i r_i / sum w_i. Biased O(1/n) but
//     invariant to adding a constant to rewards and usually of much lower variance than IPS.
//     Delta method: se^2 = sum_i w_i^2 (r_i - V)^2 / (sum_i w_i)^2.
//
//   DR (doubly robust, Dudik et al. 2011). With a reward model rhat,
//     term_i = sum_a pi(a|x_i) rhat(x_i, a) + w_i (r_i - rhat(x_i, a_i)),   V = mean term_i.
//     Unbiased when either the propensities or rhat are correct (rhat must not have been fitted
//     on event i: see CrossFitRewardModel). Variance is that of IPS with r replaced by the
//     residual r - rhat, usually much smaller. se^2 = s^2 / n over the terms.
//
// Gamma interval (IPS and clipped IPS; Fay & Feuer 1997, Statistics in Medicine 16:791). IPS is
//   a weighted sum of rare events (clicks), so with few clicks its sampling distribution is
//   right-skewed and the symmetric CLT interval under-covers on the upper side. Fay and Feuer
//   treat sum_i w_i r_i as a weighted sum of Poisson counts and match a gamma distribution to
//   its mean and variance. With the terms t_i = w_i r_i (w_i clipped for clipped IPS),
//     y = sum t_i / n,   v = sum t_i^2 / n^2,   w_M = R max_i w_i / n,
//     lo = G^-1(alpha/2; shape y^2/v, scale v/y)                     (0 when y = 0)
//     hi = G^-1(1 - alpha/2; shape (y+w_M)^2/(v+w_M^2), scale (v+w_M^2)/(y+w_M))
//   where G^-1 is the gamma quantile, alpha = 2 (1 - Phi(z)) and R = max(gamma_reward_bound,
//   largest reward seen). The upper limit adds one more event of the largest possible size
//   (the +1 of the exact Poisson limit), which makes the interval conservative by construction;
//   with equal weights it is exactly the Garwood Poisson interval. v is the raw second moment
//   (the Poisson variance), not the central one, which for non-rare rewards (r of mean p)
//   overstates the variance by ~1 / (1 - p): wider, still conservative. For non-negative
//   rewards that are not 0/1 the same formulas apply to the non-negative terms t_i. When any
//   term is negative (a negative reward) the gamma model does not apply and gamma_lo/gamma_hi
//   fall back to the CLT interval (gamma_method = kClt).
//
//   Headline: `lo`/`hi` stay the CLT interval for every estimator (one method, comparable across
//   the table, and what the coverage tests and existing consumers read); the gamma interval is
//   reported beside it for IPS and clipped IPS. Its cost is its width when a single event could
//   carry a very large weight: w_M is the largest weight over ALL events, clicked or not (on the
//   OBD BTS log, a uniform target has max w = 178, so w_M = 0.018 at n = 10,000 and the upper
//   limit is 0.067 for an estimate of 0.003, against the CLT's 0.0045). Read it as the
//   conservative bound when few events carry the estimate; read the CLT interval when the
//   clicked terms are many and of similar size.
//
// ESS for the weighted estimators is Kish's effective sample size (sum w)^2 / sum w^2 (of the
// clipped weights for clipped IPS), n when every w = 1.
//
// Learning targets: when pi changes along the log (a policy that learns from earlier events)
// but pi_i depends only on events before i, the terms are a martingale difference sequence
// around the average value of the sequence of policies, so the same estimators and intervals
// (martingale CLT) apply to that average.
//
// Threading: value types; not thread-safe for concurrent mutation.
#ifndef BANDIT_OFF_POLICY_H_
#define BANDIT_OFF_POLICY_H_

#include <array>
#include <cstdint>
#include <optional>
#include <string_view>
#include <vector>

#include <Eigen/Core>

#include "absl/status/status.h"
#include "bandit/posterior.h"

namespace bandit {

enum class OffPolicyEstimator { kReplay = 0, kIps = 1, kClippedIps = 2, kSnips = 3, kDr = 4 };
inline constexpr int kNumOffPolicyEstimators = 5;
inline constexpr std::array<OffPolicyEstimator, kNumOffPolicyEstimators> kAllOffPolicyEstimators = {
    OffPolicyEstimator::kReplay, OffPolicyEstimator::kIps, OffPolicyEstimator::kClippedIps,
    OffPolicyEstimator::kSnips, OffPolicyEstimator::kDr};

// "replay", "ips", "clipped_ips", "snips", "dr".
std::string_view OffPolicyEstimatorName(OffPolicyEstimator e);

struct OffPolicyOptions {
  // Weight cap M of clipped IPS. Must be > 0. Default 100.
  double clip = 100.0;
  // Normal quantile of the two-sided interval. Default 1.959964 (95%).
  double z = 1.959963984540054;
  // Largest possible reward R, the size of the one extra event in the gamma interval's upper
  // limit (together with the largest weight). Must be > 0. Default 1 (click rewards). If a larger
  // reward is seen, that is used instead.
  double gamma_reward_bound = 1.0;
};

absl::Status ValidateOffPolicyOptions(const OffPolicyOptions& options);

// What one logged event contributes.
struct OffPolicyEvent {
  double propensity = 1.0;   // p_i in (0, 1]
  double reward = 0.0;       // r_i
  double target_prob = 0.0;  // pi(a_i | x_i) in [0, 1]
  // Replay: whether the target's own draw for x_i equals a_i. Unset: the event does not take
  // part in the replay estimate.
  std::optional<bool> replay_match;
  // DR: sum_a pi(a|x_i) rhat(x_i, a) and rhat(x_i, a_i). Both or neither; neither means the DR
  // terms fall back to rhat = 0 (DR = IPS for that event).
  std::optional<double> dm_target;
  std::optional<double> dm_logged;
};

// How an interval was computed.
enum class IntervalMethod { kClt = 0, kGamma = 1 };
// "clt", "gamma".
std::string_view IntervalMethodName(IntervalMethod m);

struct OffPolicyEstimate {
  double value = 0.0;
  double std_error = 0.0;
  double lo = 0.0;  // value - z * std_error (CLT; the headline interval of every estimator)
  double hi = 0.0;  // value + z * std_error
  // The Fay-Feuer gamma interval at the same level (IPS and clipped IPS with no negative term:
  // gamma_method = kGamma). Otherwise gamma_method = kClt and [gamma_lo, gamma_hi] = [lo, hi].
  IntervalMethod gamma_method = IntervalMethod::kClt;
  double gamma_lo = 0.0;
  double gamma_hi = 0.0;
  double ess = 0.0;  // effective sample size (replay: matched events)
  int64_t events = 0;  // events that entered the estimate (replay: matched)
};

// Accumulates the sufficient sums of every estimator in one pass: O(1) per event, no allocation.
class OffPolicyAccumulator {
 public:
  explicit OffPolicyAccumulator(const OffPolicyOptions& options = {}) : options_(options) {}

  // REQUIRES: propensity in (0, 1], target_prob in [0, 1], all finite.
  void Add(const OffPolicyEvent& event);
  // Adds another accumulator's sums (same options), e.g. from a parallel shard.
  void Merge(const OffPolicyAccumulator& other);

  // The estimate; all zero with infinite-free, zero-width interval when there are no events.
  OffPolicyEstimate Estimate(OffPolicyEstimator e) const;

  int64_t events() const { return n_; }
  const OffPolicyOptions& options() const { return options_; }

 private:
  // Sum and sum of squares of one per-event term.
  struct Moments {
    double sum = 0.0;
    double sum_sq = 0.0;
    void Add(double v) {
      sum += v;
      sum_sq += v * v;
    }
    void Merge(const Moments& o) {
      sum += o.sum;
      sum_sq += o.sum_sq;
    }
  };
  OffPolicyEstimate MeanEstimate(const Moments& m, double count, double ess) const;
  // Sets the gamma fields of `out` from the terms' moments and the largest weight.
  void AddGammaInterval(const Moments& terms, double max_weight, OffPolicyEstimate& out) const;

  OffPolicyOptions options_;
  int64_t n_ = 0;
  int64_t matched_ = 0;
  Moments replay_;      // r over matched events
  Moments w_;           // w
  Moments cw_;          // min(w, M)
  Moments ips_;         // w r
  Moments clipped_;     // min(w, M) r
  Moments dr_;          // DR terms
  double w2r_ = 0.0;    // sum w^2 r (SNIPS delta method)
  double max_w_ = 0.0;  // largest w (gamma interval's w_M)
  double max_reward_ = 0.0;
  bool negative_term_ = false;  // some w r < 0: no gamma interval
};

// Direct-method reward model: one ridge posterior per action and per fold, on the same feature
// vectors the policies see. Two folds by event-index parity: event i belongs to fold i % 2 and is
// predicted by the model of the other fold, so rhat(x_i, .) never saw r_i (cross-fitting), which
// keeps DR's correction term unbiased.
//
// Usage: a first pass calls Fit for every event; a second pass calls Predict. (Predict during the
// first pass gives a progressive, past-only cross-fit, also valid but noisier early on.)
class CrossFitRewardModel {
 public:
  static constexpr int kFolds = 2;

  // dim >= 1; options valid (Posterior::Validate).
  CrossFitRewardModel(int dim, const PosteriorOptions& options) : dim_(dim), options_(options) {}

  int dim() const { return dim_; }
  int actions() const { return static_cast<int>(folds_[0].size()); }
  static int FoldOf(int64_t event_index) { return static_cast<int>(event_index & 1); }

  // Adds (x, r) for `action` (dense index >= 0; models grow on demand) to the event's fold.
  // REQUIRES: x.size() == dim().
  void Fit(int64_t event_index, int action, const Eigen::Ref<const Eigen::VectorXd>& x, double r);

  // rhat(x, action) from the model of the fold event_index does not belong to; 0 (the prior
  // mean) for an action that fold never saw.
  double Predict(int64_t event_index, int action, const Eigen::Ref<const Eigen::VectorXd>& x) const;

 private:
  int dim_;
  PosteriorOptions options_;
  std::array<std::vector<Posterior>, kFolds> folds_;
};

}  // namespace bandit

#endif  // BANDIT_OFF_POLICY_H_
