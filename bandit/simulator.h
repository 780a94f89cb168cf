// Synthetic click environments with known true parameters, and a runner that reports the true
// expected regret of any policy on them (the ground truth the regret estimator is tested on).
//
// Environment (K arms, d features, first feature a constant 1 so arms differ in base rate):
//   context x_t = [1, z / sqrt(d - 1)], z ~ N(0, I_{d-1})      (|x| ~ sqrt(2))
//   kLinearGaussian:    r = theta_a^T x + N(0, noise_sd^2), theta_a ~ N(0, I)
//   kLogisticBernoulli: r ~ Bernoulli(sigmoid(theta_a^T x)), theta_a = [base_logit + N(0, 0.5^2),
//                       N(0, logit_scale^2 I)]; base_logit sets the typical click rate
// The environment's own seed fixes theta; the run's seed fixes contexts and rewards.
//
// Threading: Environment is immutable after construction; Simulate is a pure function.
#ifndef BANDIT_SIMULATOR_H_
#define BANDIT_SIMULATOR_H_

#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "bandit/policy.h"
#include "bandit/posterior.h"
#include "bandit/random.h"
#include "bandit/regret.h"

namespace bandit {

enum class EnvironmentKind { kLinearGaussian, kLogisticBernoulli };

struct EnvironmentOptions {
  EnvironmentKind kind = EnvironmentKind::kLinearGaussian;
  int arms = 10;           // K >= 1
  int dim = 16;            // d >= 1
  double noise_sd = 1.0;   // linear-Gaussian reward noise
  double base_logit = -1.5;   // logistic: intercept around which arms' base rates spread
  double logit_scale = 1.0;   // logistic: spread of the feature weights
  uint64_t seed = 1;
};

class Environment {
 public:
  explicit Environment(const EnvironmentOptions& options);
  // The same environment with the given true parameters (d x K) instead of drawn ones; the
  // multitask simulator builds related tasks this way. options.seed is kept but unused.
  // REQUIRES: theta.rows() == options.dim, theta.cols() == options.arms, finite.
  Environment(const EnvironmentOptions& options, Eigen::MatrixXd theta);

  const EnvironmentOptions& options() const { return options_; }
  int arms() const { return options_.arms; }
  int dim() const { return options_.dim; }
  const Eigen::MatrixXd& theta() const { return theta_; }  // d x K, true parameters

  void SampleContext(Rng& rng, Eigen::VectorXd* x) const;
  double ExpectedReward(const Eigen::Ref<const Eigen::VectorXd>& x, int arm) const;
  double SampleReward(const Eigen::Ref<const Eigen::VectorXd>& x, int arm, Rng& rng) const;
  // max_a ExpectedReward(x, a).
  double BestExpectedReward(const Eigen::Ref<const Eigen::VectorXd>& x) const;

 private:
  EnvironmentOptions options_;
  Eigen::MatrixXd theta_;
};

// When the chosen arm's posterior learns from a decision whose reward is still pending.
enum class LearnAt {
  kFinalisation,        // once the real reward arrives (delay rounds later): the default
  kDecisionImputed,     // at once with an imputed reward r0, Posterior::Correct(r0 -> r) later
};

// What r0 is when learning at decision time.
enum class Imputation {
  kDefaultReward,   // r0 = default_reward
  kPredictedMean,   // r0 = the chosen arm's posterior mean at decision time, clipped to
                    // [reward_min, reward_max]
};

struct FeedbackOptions {
  // Rounds between a decision and its reward: the reward of decision t is revealed after
  // decision t + delay (0: right after the decision, before the next one). >= 0.
  int64_t delay = 0;
  LearnAt learn_at = LearnAt::kFinalisation;
  Imputation imputation = Imputation::kDefaultReward;
  double default_reward = 0.0;
  double reward_min = 0.0;  // clip of the predicted-mean imputation
  double reward_max = 1.0;
  // Observe each decision's RegretSample when it is made (reward field = r0, or the reward if
  // already known), so the estimate covers pending decisions; false: when it is finalised
  // (then decisions still pending are missing from the estimate). Same thing when delay == 0.
  bool regret_at_decision = true;
};

struct SimulationOptions {
  int64_t rounds = 20000;
  uint64_t seed = 7;
  PosteriorOptions posterior;      // per-arm prior / forgetting
  int checkpoints = 20;            // points in the regret curve
  bool estimate_regret = true;     // also run a RegretEstimator over the stream
  RegretOptions regret;
  // Also estimate at every checkpoint (SimulationResult::checkpoint_estimates). Default false.
  bool estimate_at_checkpoints = false;
  FeedbackOptions feedback;        // default: immediate rewards, as before
  // Drift: from round `drift_round` on (0: never) every arm's parameters are those of a fresh
  // Environment with the same options and seed `drift_seed` (all arms redrawn at once).
  int64_t drift_round = 0;
  uint64_t drift_seed = 1000003;
  // With forgetting, score every arm as of the decision time (Posterior::DiscountedTo on read,
  // cached per arm and time quantum) rather than as of its own last update. Default false (the
  // old behaviour: an arm nobody chooses keeps its old confidence).
  bool score_as_of_decision = false;
};

struct SimulationResult {
  // true_regret[i] = cumulative expected regret after rounds_at[i] rounds
  std::vector<int64_t> rounds_at;
  std::vector<double> true_regret;
  double total_reward = 0.0;
  double final_true_regret = 0.0;
  RegretEstimate estimate;  // at the end, if estimate_regret
  // estimate at each rounds_at[i], if estimate_at_checkpoints (the last equals `estimate`).
  std::vector<RegretEstimate> checkpoint_estimates;
};

// Runs `policy` online: context, choose (scoring every arm as of now if score_as_of_decision),
// learn (now with r0 or at finalisation), reveal rewards `delay` rounds later, update the chosen
// arm. With default options: immediate reward, update the chosen arm, exactly as before.
// Posterior times are decision rounds.
SimulationResult Simulate(const Environment& env, const PolicyConfig& policy,
                          const SimulationOptions& options);

}  // namespace bandit

#endif  // BANDIT_SIMULATOR_H_
