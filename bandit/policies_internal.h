// The concrete policies behind MakePolicy (one .cc each) and the helpers they share.
// Internal to bandit/: callers use MakePolicy; tests may use the classes directly.
//
// Threading: every class here is immutable after construction (see policy.h); the shared
// scratch buffers are thread_local, so concurrent calls on one instance are safe.
#ifndef BANDIT_POLICIES_INTERNAL_H_
#define BANDIT_POLICIES_INTERNAL_H_

#include <memory>
#include <span>
#include <vector>

#include "bandit/policy.h"
#include "bandit/random.h"

namespace bandit {
namespace internal {

// Fills ranking (resized to K, index = k) with the posterior mean theta_k^T x_k and the
// predictive sd sqrt(x_k^T A_k^-1 x_k) of every candidate; score is left at 0.
void FillLinearScores(const Candidates& candidates, std::vector<ArmScore>* ranking);

// Index of the largest score, ties broken uniformly at random (draws from rng only when there
// is a tie). REQUIRES: !scored.empty().
int ArgmaxUniformTies(std::span<const ArmScore> scored, Rng& rng);
// 1 / #ties if scored[k] has the largest score, else 0 (the law of ArgmaxUniformTies).
double ArgmaxProbability(std::span<const ArmScore> scored, int k);

// P(X_k is the largest) for independent X_j ~ Beta(a_j, b_j), a_j, b_j >= 1, by adaptive
// quadrature of pdf_k * prod_{j != k} CDF_j over arm k's support (absolute error < 1e-6).
double ProbabilityOfMaxBeta(std::span<const double> a, std::span<const double> b, int k);
// Regularized incomplete beta I_x(a, b) (the Beta(a, b) CDF), a, b > 0.
double RegularizedIncompleteBeta(double a, double b, double x);

}  // namespace internal

// LinUCB: score = AdjustedMean + alpha * sd; deterministic argmax with random tie-breaking.
class LinUcbPolicy final : public Policy {
 public:
  explicit LinUcbPolicy(const PolicyConfig& config) : Policy(config) {}

 protected:
  void ScoreAndPick(const Candidates& candidates, Rng& rng, Decision* out) const override;
  double BaseProbability(const Candidates& candidates, std::span<const ArmScore> scored,
                         int k) const override;
};

// Linear Thompson sampling on the 1-D predictive score of each arm:
// score_k = AdjustedMean_k + ts_scale * sd_k * N(0, 1); propensity by ProbabilityOfMax, the
// whole distribution by ProbabilitiesOfMax.
class LinearTsPolicy final : public Policy {
 public:
  explicit LinearTsPolicy(const PolicyConfig& config) : Policy(config) {}

 protected:
  void ScoreAndPick(const Candidates& candidates, Rng& rng, Decision* out) const override;
  double BaseProbability(const Candidates& candidates, std::span<const ArmScore> scored,
                         int k) const override;
  void BaseProbabilities(const Candidates& candidates, std::span<const ArmScore> scored,
                         std::span<double> out) const override;

 private:
  // means[j] = AdjustedMean_j, sds[j] = ts_scale * sd_j: the sampled scores' laws.
  void FillScoreLaws(const Candidates& candidates, std::span<const ArmScore> scored,
                     std::vector<double>* means, std::vector<double>* sds) const;
};

// Epsilon-greedy on AdjustedMean (score = adjusted mean): with probability Epsilon(round) a
// uniform candidate, else the greedy one (ties uniform).
class EpsilonGreedyPolicy : public Policy {
 public:
  explicit EpsilonGreedyPolicy(const PolicyConfig& config) : Policy(config) {}

  // The exploration probability at `round`; the constant config.epsilon here.
  virtual double Epsilon(int64_t round) const;

 protected:
  void ScoreAndPick(const Candidates& candidates, Rng& rng, Decision* out) const final;
  double BaseProbability(const Candidates& candidates, std::span<const ArmScore> scored,
                         int k) const final;
};

// Epsilon-greedy with epsilon_t = min(1, epsilon * decay / (decay + t)), t = candidates.round.
class DecayingEpsilonPolicy final : public EpsilonGreedyPolicy {
 public:
  explicit DecayingEpsilonPolicy(const PolicyConfig& config) : EpsilonGreedyPolicy(config) {}

  double Epsilon(int64_t round) const override;
};

// UCB1 (context-free): n_a = weight_sum, mean_a = reward_sum / n_a (optimistic adjustment
// applied), score = mean_a + ucb_c * sqrt(ln(max(N, 1)) / n_a), N = sum of n over candidates;
// n_a == 0 scores +inf. ArmScore.mean is the empirical mean, ArmScore.sd is 0.
class Ucb1Policy final : public Policy {
 public:
  explicit Ucb1Policy(const PolicyConfig& config) : Policy(config) {}

 protected:
  void ScoreAndPick(const Candidates& candidates, Rng& rng, Decision* out) const override;
  double BaseProbability(const Candidates& candidates, std::span<const ArmScore> scored,
                         int k) const override;
};

// Beta-Bernoulli Thompson sampling (context-free) on Beta(1 + s + n0 v0, 1 + n - s + n0 (1 - v0)),
// n = weight_sum, s = clamp(reward_sum, 0, n); optimistic initialisation adds n0 pseudo-
// observations of value v0 (clamped to [0, 1]), the Beta-Bernoulli form of AdjustedMean.
// ArmScore.mean / sd are the Beta mean and sd; score is the sample.
class BetaTsPolicy final : public Policy {
 public:
  explicit BetaTsPolicy(const PolicyConfig& config) : Policy(config) {}

 protected:
  void ScoreAndPick(const Candidates& candidates, Rng& rng, Decision* out) const override;
  double BaseProbability(const Candidates& candidates, std::span<const ArmScore> scored,
                         int k) const override;

 private:
  // Beta parameters of candidate k.
  void BetaParams(const Posterior& p, double* a, double* b) const;
};

// Boltzmann exploration: P(k) proportional to exp(AdjustedMean_k / temperature) (score = the
// adjusted mean), sampled by inverse CDF.
class SoftmaxPolicy final : public Policy {
 public:
  explicit SoftmaxPolicy(const PolicyConfig& config) : Policy(config) {}

 protected:
  void ScoreAndPick(const Candidates& candidates, Rng& rng, Decision* out) const override;
  double BaseProbability(const Candidates& candidates, std::span<const ArmScore> scored,
                         int k) const override;
};

// Factories used by MakePolicy. REQUIRES: ValidatePolicyConfig(config).ok().
std::unique_ptr<Policy> MakeLinUcb(const PolicyConfig& config);
std::unique_ptr<Policy> MakeLinearTs(const PolicyConfig& config);
std::unique_ptr<Policy> MakeEpsilonGreedy(const PolicyConfig& config);
std::unique_ptr<Policy> MakeDecayingEpsilon(const PolicyConfig& config);
std::unique_ptr<Policy> MakeUcb1(const PolicyConfig& config);
std::unique_ptr<Policy> MakeBetaTs(const PolicyConfig& config);
std::unique_ptr<Policy> MakeSoftmax(const PolicyConfig& config);

}  // namespace bandit

#endif  // BANDIT_POLICIES_INTERNAL_H_
