// Streaming estimate of cumulative regret from what a live service sees.
//
// Regret of decision t is gap_t = max_a f(x_{t,a}) - f(x_{t,a_t}), f the true expected reward,
// which nobody observes. The estimator replaces it by its expectation under the *current*
// posteriors and re-scores past decisions with them (a gap judged when the decision was made, by
// an early flat posterior, is systematically too small: the posterior could not yet tell the
// arms apart):
//   gap_hat_t = E_post[max_a theta_a^T x_{t,a}] - theta_hat_{a_t}^T x_{t,a_t},
// the first term the expected maximum of independent N(theta_hat_a^T x, sigma_a^2 x^T A_a^-1 x),
// by 1-D quadrature. (The plug-in max_a theta_hat_a^T x is biased low where an arm that is truly
// best was explored too little for its mean to show it: in K = 10, d = 16 linear-Gaussian runs
// at 20k rounds it under-estimated LinUCB's regret by up to 36% at noise sd 1 and 27% at 0.5;
// the expected maximum stayed within 16% and 25% of the truth on the same runs.)
// sigma_a^2 is the arm's residual variance corrected for the degrees of freedom its ridge fit
// uses, p_a = tr(S_a A_a^-1): (rss_a + p_a s_pool^2) / n_a, s_pool^2 = sum rss / sum (n - p)
// (arms with < 2 observations, and unknown arms, get s_pool^2; 1 when no arm has data).
// Re-scoring every decision ever made is O(T K d^2); instead the estimator keeps
//   - a uniform reservoir (Vitter's algorithm R) of `reservoir_size` finalised decisions, and
//   - the last `recent_window` finalised decisions,
// and estimates
//   cumulative  = T * mean_{reservoir} gap_hat          (unbiased for sum_t gap_hat_t)
//   recent rate = mean_{recent} gap_hat                 (CLT interval)
//   series      = B buckets of consecutive decisions, each contributing its length times the mean
//                 gap_hat of the reservoir samples inside it (the overall mean if none).
//
// Pending decisions: the gap needs the decision's contexts and today's posteriors, not its
// reward, so a decision is observed when it is made (RegretSample::reward_final = false, reward
// = the imputed r0) and counts in decisions(), the cumulative total and the series from then
// on. Finalise(index, r0, r) records the real reward when it arrives. Pending samples are left
// out of the residual bias term only (their reward is not known). The posteriors they are
// scored with already hold the imputed r0 of every pending decision; that bias is one of the
// things the bias term below sees (through the finalised residuals it distorts).
//
// 95% interval: half-width z sqrt(sampling + model) + bias_bound.
//   sampling: T^2 (1 - n/T) s^2 / n, s^2 the sample variance of gap_hat over the reservoir;
//   model:    linearised at the argmaxes b_t of the posterior means, sum_t gap_t ~
//             sum_a theta_a^T D_a with D_a = sum_t (1[a = b_t] x_{t,a} - 1[a chosen at t] x_{t,a})
//             (scaled by T/n from the reservoir), so its posterior variance is
//             sum_a sigma_a^2 D_a^T A_a^-1 D_a (arms independent). O(K d^2).
//   bias_bound: both terms above assume the linear model is right and the world stationary.
//             When it is not (a linear model of logistic clicks; imputed rewards still in the
//             statistics; drift), each arm's mean is off by a systematic misfit e_a(x), and the
//             estimate of decision t is off by ~ e_{b_t}(x_t) - e_{c_t}(x_t), which does not
//             average out over t. Its size is read from the finalised samples' residuals
//             u_t = r_t - theta_hat_{c_t}^T x_t under today's posteriors, grouped into strata
//             (chosen arm) x (whether it was the posterior-mean argmax b_t): under a right model
//             every stratum mean is ~0 (its residuals are noise), under misfit the strata
//             differ (e.g. a linear fit of a convex link under-predicts where an arm is best and
//             over-predicts where it is explored). b^2 = sum_s n_s max(0, mean_s^2 - var_s / n_s)
//             / sum_s n_s is the RMS systematic misfit (the noise part var_s / n_s removed), and
//             bias_bound = T * (share of reservoir samples with c_t != b_t) * sqrt(2) * b:
//             decisions that chose b_t have linearised error e_{b_t} - e_{b_t} = 0, the others
//             ~sqrt(2) b (two arms, misfit independently). It is a bound on a systematic error,
//             so it adds to the half-width rather than in variance. It vanishes (b -> 0) as
//             every stratum's residual mean is consistent with noise.
//   Measured (tests/bandit/regret_calibration_test.cc: K = 10, d = 8, logistic clicks at ~18%,
//   delay 200, predicted-mean imputation, 10k rounds, 20 seeds): coverage at the end 20/20 for
//   LinUCB and for linear TS (half-way 20/20 both), where the interval without bias_bound
//   covered 14/20 (LinUCB) and 19/20 (TS); median |error| of the point estimate 6.3% and 5.0%
//   (the point estimate is unchanged by the bias term). The interval is wider (half-width
//   ~30% of the estimate there, against errors of up to 20%): conservative rather than tight.
//
// Drift: the estimate re-scores every kept decision with *today's* posteriors, so it is the
// regret the decisions made would have had in the world as the posteriors describe it now
// (with forgetting: the recent world), not the regret they had when made. After the world
// changes, decisions made before the change are judged by the new world's arm ranking. The
// interval is honest about it only through bias_bound: old finalised samples scored by today's
// posteriors have residuals whose stratum means are far from 0, which inflates b (with
// forgetting the posteriors follow the new world, so old residuals show the change; without
// forgetting the posteriors average the two worlds and all residuals do). No claim of coverage
// under drift is tested; read `recent_rate`, which covers only the recent window, for the
// current regret rate after a change.
//
// Cost: Observe O(K d) copy; Estimate O((reservoir + recent) K (d^2 + Q) + K d^2), Q ~ 100-500
// the CDF evaluations of the expected-maximum quadrature (arms that cannot be the maximum are
// skipped).
//
// Deterministic: reservoir slots come from (seed, index), so replicas that observe the same
// decisions in the same order hold the same reservoir.
//
// Threading: not thread-safe; the owner serialises Observe and Estimate.
#ifndef BANDIT_REGRET_H_
#define BANDIT_REGRET_H_

#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <Eigen/Core>

#include "absl/status/statusor.h"
#include "bandit/posterior.h"

namespace bandit {

// One finalised decision, as kept for re-scoring.
struct RegretSample {
  int64_t index = 0;                // 0-based order of finalisation
  double time = 0.0;                // decision time (seconds)
  std::vector<std::string> arms;    // candidate arm ids
  Eigen::MatrixXd features;         // dim x K, or dim x 1 shared by every candidate
  int chosen = 0;                   // index into arms
  double propensity = 1.0;
  double reward = 0.0;              // the reward learned from (received, default or imputed)
  // False while the decision's reward is pending (`reward` is then the imputed r0): such a
  // sample counts in the regret estimate (its gap needs no reward) but not in the residual
  // bias term. Finalise sets it. Encoded only when false (version 2); version 1 means true.
  bool reward_final = true;

  // Versioned little-endian encoding; Decode rejects corrupt bytes with InvalidArgument.
  std::string Encode() const;
  static absl::StatusOr<RegretSample> Decode(std::string_view bytes);
};

struct RegretOptions {
  int reservoir_size = 4096;  // >= 1
  int recent_window = 1000;   // >= 1
  int buckets = 20;           // points in the cumulative series, >= 1
  // Add the residual bias term (bias_bound, see the file comment) to the interval. Default
  // true. Off only where sample rewards are not real rewards of the scored model (placeholders).
  bool residual_bias = true;
  uint64_t seed = 0;
};

struct RegretPoint {
  int64_t decisions = 0;   // decisions up to this point
  double cumulative = 0.0;  // estimated cumulative regret at this point
};

struct RegretEstimate {
  int64_t decisions = 0;
  double reward_sum = 0.0;
  double cumulative = 0.0;
  double cumulative_lo = 0.0;  // 95% interval (sampling + model sd, plus bias_bound)
  double cumulative_hi = 0.0;
  double bias_bound = 0.0;     // the residual bias term in the interval (see the file comment)
  double misfit_rms = 0.0;     // b: systematic misfit per decision the residuals show
  int64_t pending_samples = 0;  // reservoir samples whose reward is not final
  double recent_rate = 0.0;    // mean regret per decision over the recent window
  double recent_lo = 0.0;
  double recent_hi = 0.0;
  int64_t recent_count = 0;
  std::vector<RegretPoint> series;
};

class RegretEstimator {
 public:
  // Maps an arm id to its current posterior; nullptr means the arm is still at the prior.
  using PosteriorLookup = std::function<const Posterior*(std::string_view arm)>;

  explicit RegretEstimator(const RegretOptions& options);

  // The reservoir slot decision `index` takes, or nullopt if it is not kept. Pure function of
  // (seed, index, size): Vitter's algorithm R with a hashed, not sequential, random stream.
  static std::optional<int> ReservoirSlot(uint64_t seed, int64_t index, int size);

  // Records a finalised decision. FAILED_PRECONDITION (nothing recorded) unless
  // sample.index == decisions(): samples must be observed in order.
  absl::Status Observe(RegretSample sample);

  // The real reward of decision `index` arrived: the kept copies (reservoir slot, recent ring)
  // of that decision take r_new and reward_final = true, and reward_sum() moves by
  // r_new - r_old. Decisions no longer kept only move reward_sum(). O(1).
  void Finalise(int64_t index, double r_old, double r_new);

  // Where decision `index` is kept now: its reservoir slot, and its recent-ring position
  // (index % recent_window), each nullopt when that part no longer holds it. The server
  // rewrites those persisted slots when it finalises a decision.
  std::optional<int> ReservoirSlotHolding(int64_t index) const;
  std::optional<int> RecentSlotHolding(int64_t index) const;

  // Re-scores the kept decisions with the posteriors `lookup` returns; `prior` stands in for
  // arms it does not know.
  RegretEstimate Estimate(const PosteriorLookup& lookup, const Posterior& prior) const;

  int64_t decisions() const { return decisions_; }
  double reward_sum() const { return reward_sum_; }
  const RegretOptions& options() const { return options_; }
  // Reservoir slots (may hold fewer than reservoir_size before that many decisions).
  const std::vector<RegretSample>& reservoir() const { return reservoir_; }
  // Recent decisions, oldest first.
  std::vector<const RegretSample*> Recent() const;

  // Rebuilds state from persisted parts (the server stores each slot under its own key).
  // REQUIRES: samples consistent with what Observe would have kept.
  void Restore(int64_t decisions, double reward_sum, std::vector<RegretSample> reservoir,
               std::vector<RegretSample> recent_oldest_first);

 private:
  RegretOptions options_;
  int64_t decisions_ = 0;
  double reward_sum_ = 0.0;
  std::vector<RegretSample> reservoir_;
  std::vector<RegretSample> recent_;  // ring buffer
  int64_t recent_next_ = 0;           // total ever pushed into the ring
};

}  // namespace bandit

#endif  // BANDIT_REGRET_H_
