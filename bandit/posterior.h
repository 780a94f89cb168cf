// Bayesian linear regression (ridge) posterior for one arm.
//
// Model: reward = theta^T x + noise, prior theta ~ N(0, (v^2 / lambda) I). After weighted
// observations (x_i, r_i, w_i) at times t_i the sufficient statistics are
//
//   S = sum_i w_i g_i x_i x_i^T,   b = sum_i w_i g_i r_i x_i,   g_i = 2^{-(T_ref - t_i) / h}
//
// where h = half_life, T_ref is the reference time (reference_time()) and g_i = 1 when forgetting
// is off.
// The precision is A = lambda I + S (the prior never decays, so A stays invertible), the mean
// theta_hat = A^-1 b and the predictive standard deviation of theta^T x is sqrt(x^T A^-1 x)
// (times v, which policies apply).
//
// Reference time (forgetting on): T_ref = floor(T / q) * q, where T = as_of_time() is the latest
// observation time seen and q = half_life / kTimeQuantaPerHalfLife is the time quantum. T_ref only
// moves when an observation reaches a new quantum; only then are S, b and the counters rescaled
// and A^-1 refactored (O(d^3)), at most once per quantum of event time. Every other Update is an
// O(d^2) rank-one step, including an observation in (T_ref, T_ref + q), which enters with weight
// w 2^{(t - T_ref) / h} > w. T_ref is a function of T alone, so it (and the statistics) still do
// not depend on the order in which events are applied.
// Consequence: the reported posterior (theta, covariance, Mean, Variance, counters) is the one as
// of T_ref, not as of T. Relative to the prior, all observations weigh 2^{(T - T_ref)/h} times
// their weights as of T, a factor in [1, 2^{1/64}) (under 1.1% more); multiply S, b and the
// counters by 2^{-(T - T_ref)/h} for the statistics as of T exactly.
//
// Accuracy: S and b are the authoritative state (plain sums, so updates commute up to rounding:
// applying the same events in any order gives the same posterior). A^-1 and theta_hat are derived.
// Between refactorisations A^-1 follows Sherman-Morrison rank-one updates; every
// `kRefactorInterval` updates (and whenever forgetting rescales S) it is recomputed from S by a
// Cholesky factorisation, so rounding error cannot accumulate over millions of updates.
//
// Storage: one heap block per posterior (A^-1 full, theta, b, and S packed: its upper triangle),
// so a decode or a copy is one allocation and a cached arm costs 8 (d^2 + d(d+1)/2 + 2d) bytes
// plus the object, instead of five blocks holding S and A^-1 in full and a scratch vector.
// A^-1 stays in full storage because the scoring kernels stream it as a dense GEMV.
//
// Threading: a plain value type. Const methods may be called concurrently; anything else needs
// exclusive access. Publish a copy (e.g. shared_ptr<const Posterior>) to readers.
#ifndef BANDIT_POSTERIOR_H_
#define BANDIT_POSTERIOR_H_

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>

#include <Eigen/Core>

#include "absl/status/statusor.h"

namespace bandit {

struct PosteriorOptions {
  // Ridge strength (prior precision). Must be > 0. Default 1.
  double ridge_lambda = 1.0;
  // Half-life of exponential forgetting, in the same unit as the `time` passed to Update
  // (the server uses seconds). 0 means no forgetting. Must be >= 0.
  double forgetting_half_life = 0.0;
};

class Posterior {
 public:
  // Number of Sherman-Morrison steps between refactorisations of A^-1 from S.
  static constexpr int kRefactorInterval = 256;
  // Time quanta per half-life: the reference time advances in steps of half_life / 64, so an
  // observation's weight is overstated by at most 2^{1/64} - 1 (about 1.1%) relative to the
  // prior, while the O(d^3) rescale happens at most 64 times per half-life of event time.
  static constexpr double kTimeQuantaPerHalfLife = 64.0;

  // Prior posterior of dimension `dim` (>= 1). REQUIRES: options valid (see Validate).
  Posterior(int dim, const PosteriorOptions& options);
  // Copies allocate one block; a moved-from posterior has dim() == 0 and may only be assigned
  // to or destroyed.
  Posterior(const Posterior& other);
  Posterior& operator=(const Posterior& other);
  Posterior(Posterior&& other) noexcept;
  Posterior& operator=(Posterior&& other) noexcept;
  ~Posterior() = default;

  // Returns InvalidArgument naming the field when dim or options are out of range.
  static absl::Status Validate(int dim, const PosteriorOptions& options);

  // Adds one observation: context x (size dim()), reward r, weight w >= 0, at `time`.
  // With forgetting on, the observation enters with weight w 2^{-(T_ref - time) / half_life}
  // (discounted when older than reference_time(), grown by less than 2^{1/64} when newer); a time
  // in a later quantum first advances T_ref and discounts the existing statistics. The result
  // does not depend on the order in which events are applied. Cost: O(d^2), or O(d^3) when T_ref
  // advances or every kRefactorInterval calls.
  // REQUIRES: x.size() == dim(), all values finite, w >= 0.
  void Update(const Eigen::Ref<const Eigen::VectorXd>& x, double r, double w = 1.0,
              double time = 0.0);

  // Replaces the reward r_old of an observation already added by Update(x, r_old, w, time) with
  // r_new: b += w g (r_new - r_old) x with the same discount g the observation carries now, so
  // the statistics equal those of Update(x, r_new, w, time) alone (exactly, up to rounding).
  // S, A^-1, weight_sum and update_count are unchanged. The server learns each decision at once
  // with an imputed reward and corrects it when the real one arrives. Cost: O(d^2).
  // REQUIRES: that Update was applied to this posterior (or to one it was merged into); x, w
  // and time as given to it; r_old, r_new finite.
  void Correct(const Eigen::Ref<const Eigen::VectorXd>& x, double r_old, double r_new,
               double w = 1.0, double time = 0.0);

  // A copy aged to `time`'s quantum without an observation: the statistics Update(x, r, w, time)
  // would discount to before adding anything (S, b and the counters times
  // 2^{-(Q(time) - T_ref) / h}, Q the quantisation of the file comment; T_ref := Q(time),
  // as_of := max(as_of, time)), with A^-1 and theta refactored. update_count() is unchanged.
  // Identity (a plain copy) when forgetting is off, when there is no observation yet, or when
  // Q(time) <= reference_time(). A pure function of (*this, Q(time)), so scoring every arm "as of
  // now" keeps the order-independence of the statistics: two posteriors that saw the same events
  // in any order give the same copy. Equals Update(x, 0, /*w=*/0, time) on a copy except for
  // update_count (which that would increment). Readers should cache the copy per arm and quantum
  // (it changes at most once per quantum). Cost: O(d^2) copy, plus O(d^3) when it ages.
  Posterior DiscountedTo(double time) const;

  // Adds another posterior's statistics (same dim and options), e.g. merging replica shards.
  // With forgetting, the result is discounted to the later of the two reference times (for
  // posteriors built by Update, that of the merged newest event, as if one posterior had seen
  // all events). Cost: O(d^3).
  // REQUIRES: other.dim() == dim(), other.options() == options().
  void Merge(const Posterior& other);

  int dim() const { return dim_; }
  const PosteriorOptions& options() const { return options_; }

  // Views into the posterior's block: valid while it lives and is not assigned to.
  // Posterior mean theta_hat = A^-1 b.
  Eigen::Map<const Eigen::VectorXd> theta() const { return {theta_ptr(), dim_}; }
  // A^-1 (symmetric, full storage, column-major, leading dimension dim()).
  Eigen::Map<const Eigen::MatrixXd> covariance() const { return {cov_ptr(), dim_, dim_}; }
  // Precision A = lambda I + S, computed on demand (O(d^2) copy).
  Eigen::MatrixXd Precision() const;
  // S as a full symmetric matrix, unpacked on demand (O(d^2) copy: not for hot paths).
  Eigen::MatrixXd stats_xx() const;
  // S(i, j) = S(j, i) from the packed upper triangle, O(1).
  double stats_xx(int i, int j) const;
  Eigen::Map<const Eigen::VectorXd> stats_xr() const { return {b_ptr(), dim_}; }  // b
  // Whether every statistic and derived value (S, b, A^-1, theta, counters) is finite. O(d^2).
  bool AllFinite() const;

  // theta_hat^T x.
  double Mean(const Eigen::Ref<const Eigen::VectorXd>& x) const { return theta().dot(x); }
  // x^T A^-1 x (>= 0).
  double Variance(const Eigen::Ref<const Eigen::VectorXd>& x) const;
  // sqrt(x^T A^-1 x).
  double StdDev(const Eigen::Ref<const Eigen::VectorXd>& x) const;

  // Observation counters, discounted like S: sum of w g, sum of w g r and sum of w g r^2.
  // Context-free baselines (UCB1, Beta-Bernoulli TS) read these.
  double weight_sum() const { return weight_sum_; }
  double reward_sum() const { return reward_sum_; }
  double reward_sq_sum() const { return reward_sq_sum_; }
  // Undiscounted number of Update calls (merged posteriors add theirs); saturates at INT64_MAX.
  int64_t update_count() const { return update_count_; }
  // Latest observation time seen (0 before any update).
  double as_of_time() const { return as_of_; }
  // The time T_ref the statistics are discounted to (see the file comment): with forgetting,
  // floor(as_of_time() / q) * q with q = half_life / kTimeQuantaPerHalfLife (a posterior decoded
  // from a version-1 encoding keeps T_ref = its as_of_time() until the next quantum is reached);
  // without forgetting, as_of_time().
  double reference_time() const { return ref_time_; }

  // Residual variance estimate sum w (r - theta^T x)^2 / sum w, from the sufficient statistics;
  // returns `fallback` until there are at least 2 observations of weight.
  double ResidualVariance(double fallback) const;

  // Versioned little-endian encoding (format in posterior.cc). Derived state is not stored;
  // Decode recomputes it, so Decode(Encode(p)) equals p up to refactorisation rounding.
  std::string Encode() const;
  // Reads versions 1 (no reference time: T_ref = as_of) and 2. Returns InvalidArgument on a
  // truncated or corrupt buffer, an unknown version, non-finite values or negative weight sums;
  // never crashes on arbitrary bytes.
  static absl::StatusOr<Posterior> Decode(std::string_view bytes);

 private:
  // Recomputes A^-1 and theta_hat from S and b by one Cholesky factorisation; false (state
  // unchanged) when A is not positive definite, which only decoded statistics can be.
  bool Refactor();
  void Rescale(double factor);
  // Advances T_ref to `time`'s quantum when later (rescaling, *rescaled = true) and returns the
  // weight factor of an observation at `time` relative to T_ref (1 without forgetting).
  double AgeToTime(double time, bool* rescaled);
  // floor(t / q) * q (t itself if that overflows).
  double QuantiseTime(double t) const;

  struct NoInit {};
  // Allocates the block without initialising it (Decode fills it).
  Posterior(int dim, const PosteriorOptions& options, NoInit);

  // Doubles in the block of a posterior of dimension d.
  static size_t BlockDoubles(int d) {
    return static_cast<size_t>(d) * d + 2 * static_cast<size_t>(d) +
           static_cast<size_t>(d) * (d + 1) / 2;
  }
  // Offset of S(i, j), i <= j, in the packed upper triangle (column j holds rows 0..j).
  static size_t Packed(int i, int j) { return static_cast<size_t>(j) * (j + 1) / 2 + i; }
  // Block layout: A^-1 (d x d, column-major) | theta (d) | b (d) | S packed (d(d+1)/2). A^-1
  // and theta are adjacent because scoring reads both.
  double* cov_ptr() { return block_.get(); }
  const double* cov_ptr() const { return block_.get(); }
  double* theta_ptr() { return block_.get() + static_cast<size_t>(dim_) * dim_; }
  const double* theta_ptr() const { return block_.get() + static_cast<size_t>(dim_) * dim_; }
  double* b_ptr() { return theta_ptr() + dim_; }
  const double* b_ptr() const { return theta_ptr() + dim_; }
  double* s_ptr() { return b_ptr() + dim_; }
  const double* s_ptr() const { return b_ptr() + dim_; }
  Eigen::Map<Eigen::MatrixXd> cov_mut() { return {cov_ptr(), dim_, dim_}; }
  Eigen::Map<Eigen::VectorXd> theta_mut() { return {theta_ptr(), dim_}; }
  Eigen::Map<Eigen::VectorXd> b_mut() { return {b_ptr(), dim_}; }
  // The packed S as one vector (element-wise operations: rescale, merge).
  Eigen::Map<Eigen::VectorXd> s_packed() { return {s_ptr(), dim_ * (dim_ + 1) / 2}; }
  Eigen::Map<const Eigen::VectorXd> s_packed() const { return {s_ptr(), dim_ * (dim_ + 1) / 2}; }
  // theta <- A^-1 b (symmetric GEMV).
  void UpdateTheta();

  static std::unique_ptr<double[]> AllocateBlock(int d);
  // Every member but dim_ and block_ (the copy and move assignments share it).
  void CopyScalarsFrom(const Posterior& other);

  PosteriorOptions options_;
  int dim_ = 0;
  std::unique_ptr<double[]> block_;
  double weight_sum_ = 0.0;
  double reward_sum_ = 0.0;
  double reward_sq_sum_ = 0.0;
  int64_t update_count_ = 0;
  double as_of_ = 0.0;
  double ref_time_ = 0.0;  // T_ref
  int steps_since_refactor_ = 0;
};

}  // namespace bandit

#endif  // BANDIT_POSTERIOR_H_
