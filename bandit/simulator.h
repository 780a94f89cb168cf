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

struct SimulationOptions {
  int64_t rounds = 20000;
  uint64_t seed = 7;
  PosteriorOptions posterior;      // per-arm prior / forgetting
  int checkpoints = 20;            // points in the regret curve
  bool estimate_regret = true;     // also run a RegretEstimator over the stream
  RegretOptions regret;
};

struct SimulationResult {
  // true_regret[i] = cumulative expected regret after rounds_at[i] rounds
  std::vector<int64_t> rounds_at;
  std::vector<double> true_regret;
  double total_reward = 0.0;
  double final_true_regret = 0.0;
  RegretEstimate estimate;  // at the end, if estimate_regret
};

// Runs `policy` online: context, choose, immediate reward, update the chosen arm.
SimulationResult Simulate(const Environment& env, const PolicyConfig& policy,
                          const SimulationOptions& options);

}  // namespace bandit

#endif  // BANDIT_SIMULATOR_H_
