// Off-policy estimators against a simulator whose true target value is known exactly.
#include "bandit/off_policy.h"

#include <array>
#include <cmath>
#include <cstdio>
#include <string>

#include <gtest/gtest.h>

#include "bandit/random.h"

namespace bandit {
namespace {

// A discrete world: 4 equally likely contexts, 4 actions, Bernoulli rewards with mean kMu[s][a].
constexpr int kS = 4;
constexpr int kK = 4;
constexpr double kMu[kS][kK] = {
    {0.10, 0.30, 0.50, 0.20}, {0.60, 0.20, 0.10, 0.30}, {0.25, 0.25, 0.70, 0.40}, {0.05, 0.15, 0.20, 0.80}};
// Target: 0.7 on the context's best action, 0.1 elsewhere.
double TargetProb(int s, int a) {
  int best = 0;
  for (int b = 1; b < kK; ++b) {
    if (kMu[s][b] > kMu[s][best]) best = b;
  }
  return a == best ? 0.7 : 0.1;
}
// Non-uniform logging: prefers action (s + 1) % K, which is never the best, min propensity 0.1.
double NonUniformLogging(int s, int a) { return a == (s + 1) % kK ? 0.7 : 0.1; }
double UniformLogging(int, int) { return 1.0 / kK; }

double TrueValue() {
  double v = 0.0;
  for (int s = 0; s < kS; ++s) {
    for (int a = 0; a < kK; ++a) v += TargetProb(s, a) * kMu[s][a] / kS;
  }
  return v;
}

int Draw(Rng& rng, double (*prob)(int, int), int s) {
  double u = rng.Uniform();
  for (int a = 0; a < kK - 1; ++a) {
    u -= prob(s, a);
    if (u < 0) return a;
  }
  return kK - 1;
}

// One simulated log of n events; DR uses a deliberately biased reward model mu + 0.15, so its
// unbiasedness must come from the propensities.
OffPolicyAccumulator SimulateLog(uint64_t seed, int n, double (*logging)(int, int)) {
  Rng rng(seed);
  OffPolicyAccumulator acc;
  for (int i = 0; i < n; ++i) {
    const int s = static_cast<int>(rng.Below(kS));
    const int a = Draw(rng, logging, s);
    const double r = rng.Uniform() < kMu[s][a] ? 1.0 : 0.0;
    OffPolicyEvent e;
    e.propensity = logging(s, a);
    e.reward = r;
    e.target_prob = TargetProb(s, a);
    e.replay_match = Draw(rng, TargetProb, s) == a;
    double dm = 0.0;
    for (int b = 0; b < kK; ++b) dm += TargetProb(s, b) * (kMu[s][b] + 0.15);
    e.dm_target = dm;
    e.dm_logged = kMu[s][a] + 0.15;
    acc.Add(e);
  }
  return acc;
}

TEST(OffPolicyAccumulatorTest, MatchesHandComputedSums) {
  OffPolicyAccumulator acc(OffPolicyOptions{.clip = 2.0});
  // w = 0.5/0.25 = 2, 0.1/0.5 = 0.2, 1/0.2 = 5 (clipped to 2).
  acc.Add({.propensity = 0.25, .reward = 1.0, .target_prob = 0.5, .replay_match = true,
           .dm_target = 0.3, .dm_logged = 0.4});
  acc.Add({.propensity = 0.5, .reward = 0.0, .target_prob = 0.1, .replay_match = false,
           .dm_target = 0.2, .dm_logged = 0.1});
  acc.Add({.propensity = 0.2, .reward = 1.0, .target_prob = 1.0, .replay_match = true,
           .dm_target = 0.5, .dm_logged = 0.5});
  const auto ips = acc.Estimate(OffPolicyEstimator::kIps);
  EXPECT_DOUBLE_EQ(ips.value, (2.0 + 0.0 + 5.0) / 3);
  EXPECT_NEAR(ips.ess, 7.2 * 7.2 / (4 + 0.04 + 25), 1e-12);
  const auto clipped = acc.Estimate(OffPolicyEstimator::kClippedIps);
  EXPECT_DOUBLE_EQ(clipped.value, (2.0 + 0.0 + 2.0) / 3);
  const auto snips = acc.Estimate(OffPolicyEstimator::kSnips);
  EXPECT_DOUBLE_EQ(snips.value, 7.0 / 7.2);
  const double v = 7.0 / 7.2;
  const double num = 4 * (1 - v) * (1 - v) + 0.04 * v * v + 25 * (1 - v) * (1 - v);
  EXPECT_NEAR(snips.std_error, std::sqrt(num) / 7.2, 1e-12);
  const auto dr = acc.Estimate(OffPolicyEstimator::kDr);
  EXPECT_NEAR(dr.value, ((0.3 + 2 * 0.6) + (0.2 - 0.2 * 0.1) + (0.5 + 5 * 0.5)) / 3, 1e-12);
  const auto replay = acc.Estimate(OffPolicyEstimator::kReplay);
  EXPECT_EQ(replay.events, 2);
  EXPECT_DOUBLE_EQ(replay.value, 1.0);
  EXPECT_DOUBLE_EQ(replay.ess, 2.0);
  // IPS interval: sample sd of {2, 0, 5} is sqrt(19/3) (n - 1 denominator), se = that / sqrt(3).
  EXPECT_NEAR(ips.std_error, std::sqrt(19.0 / 3.0 / 3.0), 1e-12);
  EXPECT_NEAR(ips.hi - ips.value, 1.959963984540054 * ips.std_error, 1e-12);
}

TEST(OffPolicyAccumulatorTest, MergeEqualsOnePass) {
  OffPolicyAccumulator a = SimulateLog(1, 500, NonUniformLogging);
  OffPolicyAccumulator b = SimulateLog(2, 700, NonUniformLogging);
  OffPolicyAccumulator both = SimulateLog(1, 500, NonUniformLogging);
  both.Merge(b);
  a.Merge(b);
  for (OffPolicyEstimator e : kAllOffPolicyEstimators) {
    EXPECT_DOUBLE_EQ(a.Estimate(e).value, both.Estimate(e).value);
    EXPECT_DOUBLE_EQ(a.Estimate(e).std_error, both.Estimate(e).std_error);
  }
}

struct Case {
  const char* name;
  double (*logging)(int, int);
  bool replay_valid;  // replay is unbiased only under a uniform log
};

class CoverageTest : public testing::TestWithParam<Case> {};

// Every weight is <= 0.7 / 0.1 = 7 and rewards are in [0, 1], so per-event terms are bounded and
// the CLT holds well at n = 2000. Over 200 independent seeds the number of 95% intervals that
// cover the truth is Binomial(200, 0.95): mean 190, sd 3.1; requiring >= 180 (90%) fails with
// probability < 0.2% for a correct interval, while a biased or badly mis-scaled one fails it.
TEST_P(CoverageTest, IntervalsCoverTheTruth) {
  const Case c = GetParam();
  const double truth = TrueValue();
  std::array<int, kNumOffPolicyEstimators> covered{};
  constexpr int kSeeds = 200;
  for (int seed = 1; seed <= kSeeds; ++seed) {
    const OffPolicyAccumulator acc = SimulateLog(1000 + seed, 2000, c.logging);
    for (OffPolicyEstimator e : kAllOffPolicyEstimators) {
      const OffPolicyEstimate est = acc.Estimate(e);
      if (est.lo <= truth && truth <= est.hi) ++covered[static_cast<int>(e)];
    }
  }
  for (OffPolicyEstimator e : kAllOffPolicyEstimators) {
    std::printf("%s log, %s: %d/200 intervals cover %.4f\n", c.name,
                std::string(OffPolicyEstimatorName(e)).c_str(), covered[static_cast<int>(e)], truth);
    if (e == OffPolicyEstimator::kReplay && !c.replay_valid) continue;
    EXPECT_GE(covered[static_cast<int>(e)], 180)
        << OffPolicyEstimatorName(e) << " covered " << covered[static_cast<int>(e)] << "/200";
  }
  // And replay under the non-uniform log is visibly biased (it covers 2/200 here), which is why
  // the header calls it valid for uniform logs only.
  if (!c.replay_valid) {
    EXPECT_LT(covered[static_cast<int>(OffPolicyEstimator::kReplay)], 100);
  }
}

// With n = 200000 the standard errors are ~1e-3 (sd of a term <= 7 / sqrt(n) = 0.016 at worst,
// in practice ~0.002): each estimate must be within 4.5 se of the truth (a 1-in-150000 miss for
// an unbiased estimator) and se must be below 0.005, so "converges" is tested, not just covered.
TEST_P(CoverageTest, EstimatesConverge) {
  const Case c = GetParam();
  const double truth = TrueValue();
  const OffPolicyAccumulator acc = SimulateLog(77, 200000, c.logging);
  for (OffPolicyEstimator e : kAllOffPolicyEstimators) {
    if (e == OffPolicyEstimator::kReplay && !c.replay_valid) continue;
    const OffPolicyEstimate est = acc.Estimate(e);
    EXPECT_LT(est.std_error, 0.005) << OffPolicyEstimatorName(e);
    EXPECT_NEAR(est.value, truth, 4.5 * est.std_error) << OffPolicyEstimatorName(e);
  }
}

INSTANTIATE_TEST_SUITE_P(Logs, CoverageTest,
                         testing::Values(Case{"uniform", UniformLogging, true},
                                         Case{"non_uniform", NonUniformLogging, false}),
                         [](const auto& info) { return std::string(info.param.name); });

// Under a uniform log about n / K events match, and replay reports the match count as its ESS.
TEST(ReplayTest, UniformLogMatchesAboutOneInK) {
  const OffPolicyAccumulator acc = SimulateLog(5, 40000, UniformLogging);
  const OffPolicyEstimate replay = acc.Estimate(OffPolicyEstimator::kReplay);
  // Matched ~ Binomial(40000, 1/4): mean 10000, sd 87.
  EXPECT_NEAR(replay.ess, 10000, 500);
  EXPECT_EQ(replay.events, static_cast<int64_t>(replay.ess));
}

TEST(CrossFitRewardModelTest, PredictsFromTheOtherFoldOnly) {
  CrossFitRewardModel model(1, PosteriorOptions{.lambda = 1e-6});
  Eigen::VectorXd x(1);
  x << 1.0;
  // Fold 0 (even events) sees reward 1, fold 1 (odd) reward 0 for action 0.
  for (int i = 0; i < 10; ++i) model.Fit(i, 0, x, i % 2 == 0 ? 1.0 : 0.0);
  EXPECT_NEAR(model.Predict(/*event_index=*/3, 0, x), 1.0, 1e-5);  // odd event: fold 0's model
  EXPECT_NEAR(model.Predict(/*event_index=*/4, 0, x), 0.0, 1e-5);  // even event: fold 1's model
  EXPECT_EQ(model.Predict(4, 7, x), 0.0);                          // unseen action: prior mean
}

TEST(OffPolicyOptionsTest, RejectsNonPositiveClip) {
  EXPECT_FALSE(ValidateOffPolicyOptions(OffPolicyOptions{.clip = 0.0}).ok());
  EXPECT_FALSE(ValidateOffPolicyOptions(OffPolicyOptions{.clip = 100.0, .z = -1}).ok());
  EXPECT_TRUE(ValidateOffPolicyOptions(OffPolicyOptions{}).ok());
}

}  // namespace
}  // namespace bandit
