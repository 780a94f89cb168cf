#include "bandit/simulator.h"

#include <cmath>

#include <gtest/gtest.h>

#include "bandit/policy.h"
#include "bandit/random.h"

namespace bandit {
namespace {

TEST(EnvironmentTest, ContextHasAConstantAndUnitScaleRest) {
  EnvironmentOptions opts;
  opts.dim = 9;
  const Environment env(opts);
  EXPECT_EQ(env.theta().rows(), 9);
  EXPECT_EQ(env.theta().cols(), 10);
  Rng rng(1);
  Eigen::VectorXd x;
  double sq = 0.0;
  constexpr int kN = 20000;
  for (int i = 0; i < kN; ++i) {
    env.SampleContext(rng, &x);
    ASSERT_EQ(x.size(), 9);
    EXPECT_EQ(x(0), 1.0);
    sq += x.tail(8).squaredNorm();
  }
  // E|z|^2 / (d - 1) = 1; the sample mean of a chi-square(8) / 8 has sd sqrt(2/8 / kN) = 0.0035.
  EXPECT_NEAR(sq / kN, 1.0, 4 * 0.0035);
}

TEST(EnvironmentTest, ThetaIsFixedByTheEnvironmentSeed) {
  EnvironmentOptions a, b;
  b.seed = a.seed + 1;
  EXPECT_EQ(Environment(a).theta(), Environment(a).theta());
  EXPECT_NE(Environment(a).theta(), Environment(b).theta());
}

TEST(EnvironmentTest, LinearRewardsAreMeanPlusNoise) {
  EnvironmentOptions opts;
  opts.noise_sd = 0.5;
  const Environment env(opts);
  Rng rng(2);
  Eigen::VectorXd x;
  env.SampleContext(rng, &x);
  EXPECT_DOUBLE_EQ(env.ExpectedReward(x, 3), env.theta().col(3).dot(x));
  EXPECT_DOUBLE_EQ(env.BestExpectedReward(x), (env.theta().transpose() * x).maxCoeff());
  double sum = 0.0, sq = 0.0;
  constexpr int kN = 20000;
  for (int i = 0; i < kN; ++i) {
    const double r = env.SampleReward(x, 3, rng) - env.ExpectedReward(x, 3);
    sum += r;
    sq += r * r;
  }
  // Mean of kN N(0, 0.25) draws: sd 0.5 / sqrt(kN) = 0.0035; variance estimate sd
  // 0.25 sqrt(2 / kN) = 0.0025.
  EXPECT_NEAR(sum / kN, 0.0, 4 * 0.0035);
  EXPECT_NEAR(sq / kN, 0.25, 4 * 0.0025);
}

TEST(EnvironmentTest, LogisticRewardsAreBernoulliOfTheSigmoid) {
  EnvironmentOptions opts;
  opts.kind = EnvironmentKind::kLogisticBernoulli;
  const Environment env(opts);
  Rng rng(3);
  Eigen::VectorXd x;
  env.SampleContext(rng, &x);
  const double p = 1.0 / (1.0 + std::exp(-env.theta().col(0).dot(x)));
  EXPECT_DOUBLE_EQ(env.ExpectedReward(x, 0), p);
  double clicks = 0.0;
  constexpr int kN = 20000;
  for (int i = 0; i < kN; ++i) {
    const double r = env.SampleReward(x, 0, rng);
    ASSERT_TRUE(r == 0.0 || r == 1.0);
    clicks += r;
  }
  EXPECT_NEAR(clicks / kN, p, 4 * std::sqrt(p * (1 - p) / kN));
  // Base logits spread around base_logit = -1.5 with sd 0.5: all ten within 4 sd.
  for (int a = 0; a < env.arms(); ++a) EXPECT_NEAR(env.theta()(0, a), -1.5, 2.0);
}

TEST(SimulateTest, IsReproducibleFromTheSeed) {
  EnvironmentOptions eopts;
  eopts.arms = 4;
  eopts.dim = 3;
  const Environment env(eopts);
  PolicyConfig policy;
  policy.kind = PolicyKind::kLinearTs;
  SimulationOptions opts;
  opts.rounds = 500;
  opts.checkpoints = 5;
  const SimulationResult a = Simulate(env, policy, opts);
  const SimulationResult b = Simulate(env, policy, opts);
  EXPECT_EQ(a.final_true_regret, b.final_true_regret);
  EXPECT_EQ(a.total_reward, b.total_reward);
  EXPECT_EQ(a.estimate.cumulative, b.estimate.cumulative);
  ASSERT_EQ(a.rounds_at, (std::vector<int64_t>{100, 200, 300, 400, 500}));
  ASSERT_EQ(a.true_regret.size(), 5u);
  EXPECT_EQ(a.true_regret.back(), a.final_true_regret);
  for (size_t i = 1; i < a.true_regret.size(); ++i) {
    EXPECT_GE(a.true_regret[i], a.true_regret[i - 1]);  // expected regret per round is >= 0
  }
  EXPECT_EQ(a.estimate.decisions, 500);
  opts.seed += 1;
  EXPECT_NE(Simulate(env, policy, opts).total_reward, a.total_reward);
}

// The acceptance criteria, on the linear-Gaussian environment with K = 10, d = 16 over
// 20,000 rounds (fixed seeds). Hyperparameters:
//   noise_sd = 0.5: the signal theta_a^T x has sd ~ sqrt(2) (base rate and context parts of unit
//     variance each), so rewards are informative but noisy; at noise 1 greedy's learning phase
//     costs as much as ~1/3 of its exploration cost over 10k rounds, blurring the linear-growth
//     check for epsilon-greedy.
//   lambda = noise_sd^2 = 0.25: the posterior's prior theta ~ N(0, (v^2 / lambda) I) with
//     v = noise_sd is then exactly the environment's N(0, I), so the posteriors are calibrated.
//   alpha = 1 (two predictive sds, since sd is unscaled and v = 0.5): below ~1.5 sds LinUCB locks
//     out arms that are best in a corner of context space and its late regret rate stays high.
//   ts_scale = v = 0.5: Thompson sampling from the calibrated posterior.
class LinearGaussianRegretTest : public testing::Test {
 protected:
  static void SetUpTestSuite() {
    EnvironmentOptions eopts;
    eopts.kind = EnvironmentKind::kLinearGaussian;
    eopts.arms = 10;
    eopts.dim = 16;
    eopts.noise_sd = 0.5;
    eopts.seed = 1;
    const Environment env(eopts);
    SimulationOptions opts;
    opts.rounds = 20000;
    opts.seed = 7;
    opts.checkpoints = 2;  // 10k and 20k
    opts.posterior.ridge_lambda = 0.25;
    opts.regret.seed = 3;

    PolicyConfig linucb;
    linucb.kind = PolicyKind::kLinUcb;
    linucb.alpha = 1.0;
    PolicyConfig linear_ts;
    linear_ts.kind = PolicyKind::kLinearTs;
    linear_ts.ts_scale = 0.5;
    PolicyConfig greedy;
    greedy.kind = PolicyKind::kEpsilonGreedy;
    greedy.epsilon = 0.1;
    linucb_ = new SimulationResult(Simulate(env, linucb, opts));
    linear_ts_ = new SimulationResult(Simulate(env, linear_ts, opts));
    greedy_ = new SimulationResult(Simulate(env, greedy, opts));
  }
  static void TearDownTestSuite() {
    delete linucb_;
    delete linear_ts_;
    delete greedy_;
  }

  static double Growth(const SimulationResult& r) { return r.true_regret[1] / r.true_regret[0]; }
  static void Report(const char* name, const SimulationResult& r) {
    const RegretEstimate& e = r.estimate;
    RecordProperty(std::string(name) + "_regret_10k", std::to_string(r.true_regret[0]));
    RecordProperty(std::string(name) + "_regret_20k", std::to_string(r.true_regret[1]));
    RecordProperty(std::string(name) + "_estimate",
                   std::to_string(e.cumulative) + " [" + std::to_string(e.cumulative_lo) + ", " +
                       std::to_string(e.cumulative_hi) + "]");
  }

  static SimulationResult* linucb_;
  static SimulationResult* linear_ts_;
  static SimulationResult* greedy_;
};
SimulationResult* LinearGaussianRegretTest::linucb_ = nullptr;
SimulationResult* LinearGaussianRegretTest::linear_ts_ = nullptr;
SimulationResult* LinearGaussianRegretTest::greedy_ = nullptr;

TEST_F(LinearGaussianRegretTest, LinearPoliciesGrowSublinearlyAndGreedyLinearly) {
  Report("linucb", *linucb_);
  Report("linear_ts", *linear_ts_);
  Report("epsilon_greedy", *greedy_);
  EXPECT_LE(Growth(*linucb_), 1.5);
  EXPECT_LE(Growth(*linear_ts_), 1.5);
  EXPECT_GE(Growth(*greedy_), 1.8);
  EXPECT_LE(linucb_->final_true_regret, greedy_->final_true_regret / 3);
  EXPECT_LE(linear_ts_->final_true_regret, greedy_->final_true_regret / 3);
}

TEST_F(LinearGaussianRegretTest, EstimatorIsWithin30PercentOfTheTrueRegret) {
  for (const SimulationResult* r : {linucb_, linear_ts_}) {
    EXPECT_EQ(r->estimate.decisions, 20000);
    EXPECT_NEAR(r->estimate.cumulative, r->final_true_regret, 0.3 * r->final_true_regret);
    EXPECT_LE(r->estimate.cumulative_lo, r->estimate.cumulative);
    EXPECT_GE(r->estimate.cumulative_hi, r->estimate.cumulative);
    ASSERT_FALSE(r->estimate.series.empty());
    EXPECT_EQ(r->estimate.series.back().decisions, 20000);
  }
}

}  // namespace
}  // namespace bandit
