// Bayesian linear regression (ridge) posterior for one arm.
//
// Model: reward = theta^T x + noise, prior theta ~ N(0, (v^2 / lambda) I). After weighted
// observations (x_i, r_i, w_i) at times t_i the sufficient statistics are
//
//   S = sum_i w_i g_i x_i x_i^T,   b = sum_i w_i g_i r_i x_i,   g_i = 2^{-(T - t_i) / half_life}
//
// where T is the latest observation time seen ("as of" time) and g_i = 1 when forgetting is off.
// The precision is A = lambda I + S (the prior never decays, so A stays invertible), the mean
// theta_hat = A^-1 b and the predictive standard deviation of theta^T x is sqrt(x^T A^-1 x)
// (times v, which policies apply).
//
// Accuracy: S and b are the authoritative state (plain sums, so updates commute up to rounding:
// applying the same events in any order gives the same posterior). A^-1 and theta_hat are derived.
// Between refactorisations A^-1 follows Sherman-Morrison rank-one updates; every
// `kRefactorInterval` updates (and whenever forgetting rescales S) it is recomputed from S by a
// Cholesky factorisation, so rounding error cannot accumulate over millions of updates.
//
// Threading: a plain value type. Const methods may be called concurrently; anything else needs
// exclusive access. Publish a copy (e.g. shared_ptr<const Posterior>) to readers.
#ifndef BANDIT_POSTERIOR_H_
#define BANDIT_POSTERIOR_H_

#include <cstdint>
#include <string>
#include <string_view>

#include <Eigen/Core>

#include "absl/status/statusor.h"

namespace bandit {

struct PosteriorOptions {
  // Ridge strength (prior precision). Must be > 0. Default 1.
  double lambda = 1.0;
  // Half-life of exponential forgetting, in the same unit as the `time` passed to Update
  // (the server uses seconds). 0 means no forgetting. Must be >= 0.
  double half_life = 0.0;
};

class Posterior {
 public:
  // Number of Sherman-Morrison steps between refactorisations of A^-1 from S.
  static constexpr int kRefactorInterval = 256;

  // Prior posterior of dimension `dim` (>= 1). REQUIRES: options valid (see Validate).
  Posterior(int dim, const PosteriorOptions& options);

  // Returns InvalidArgument naming the field when dim or options are out of range.
  static absl::Status Validate(int dim, const PosteriorOptions& options);

  // Adds one observation: context x (size dim()), reward r, weight w >= 0, at `time`.
  // With forgetting on, an observation older than as_of_time() is discounted by its age, and a
  // newer one first discounts the existing statistics, so the result does not depend on the
  // order in which events are applied. Cost: O(d^2), or O(d^3) when S is rescaled or refactored.
  // REQUIRES: x.size() == dim(), all values finite, w >= 0.
  void Update(const Eigen::Ref<const Eigen::VectorXd>& x, double r, double w = 1.0,
              double time = 0.0);

  // Adds another posterior's statistics (same dim and options), e.g. merging replica shards.
  // REQUIRES: other.dim() == dim().
  void Merge(const Posterior& other);

  int dim() const { return static_cast<int>(b_.size()); }
  const PosteriorOptions& options() const { return options_; }

  // Posterior mean theta_hat = A^-1 b.
  const Eigen::VectorXd& theta() const { return theta_; }
  // A^-1 (symmetric, full storage).
  const Eigen::MatrixXd& covariance() const { return cov_; }
  // Precision A = lambda I + S, computed on demand (O(d^2) copy).
  Eigen::MatrixXd Precision() const;
  const Eigen::MatrixXd& stats_xx() const { return s_; }  // S
  const Eigen::VectorXd& stats_xr() const { return b_; }  // b

  // theta_hat^T x.
  double Mean(const Eigen::Ref<const Eigen::VectorXd>& x) const { return theta_.dot(x); }
  // x^T A^-1 x (>= 0).
  double Variance(const Eigen::Ref<const Eigen::VectorXd>& x) const;
  // sqrt(x^T A^-1 x).
  double StdDev(const Eigen::Ref<const Eigen::VectorXd>& x) const;

  // Observation counters, discounted like S: sum of w g, sum of w g r and sum of w g r^2.
  // Context-free baselines (UCB1, Beta-Bernoulli TS) read these.
  double weight_sum() const { return weight_sum_; }
  double reward_sum() const { return reward_sum_; }
  double reward_sq_sum() const { return reward_sq_sum_; }
  // Undiscounted number of Update calls (merged posteriors add theirs).
  int64_t update_count() const { return update_count_; }
  // Latest observation time seen (0 before any update).
  double as_of_time() const { return as_of_; }

  // Residual variance estimate sum w (r - theta^T x)^2 / sum w, from the sufficient statistics;
  // returns `fallback` until there are at least 2 observations of weight.
  double ResidualVariance(double fallback) const;

  // Versioned little-endian encoding (format in posterior.cc). Derived state is not stored;
  // Decode recomputes it, so Decode(Encode(p)) equals p up to refactorisation rounding.
  std::string Encode() const;
  // Returns InvalidArgument on a truncated or corrupt buffer, an unknown version, or
  // non-finite values; never crashes on arbitrary bytes.
  static absl::StatusOr<Posterior> Decode(std::string_view bytes);

 private:
  void Refactor();
  void Rescale(double factor);

  PosteriorOptions options_;
  Eigen::MatrixXd s_;    // S, symmetric, full storage
  Eigen::VectorXd b_;    // b
  Eigen::MatrixXd cov_;  // A^-1
  Eigen::VectorXd theta_;
  Eigen::VectorXd scratch_;  // A^-1 x during updates; sized once so Update does not allocate
  double weight_sum_ = 0.0;
  double reward_sum_ = 0.0;
  double reward_sq_sum_ = 0.0;
  int64_t update_count_ = 0;
  double as_of_ = 0.0;
  int steps_since_refactor_ = 0;
};

}  // namespace bandit

#endif  // BANDIT_POSTERIOR_H_
