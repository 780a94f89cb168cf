// Off-policy estimators against a simulator whose true target value is known exactly, and the
// incomplete-gamma functions behind the Fay-Feuer gamma interval against closed forms and tables.
#include "bandit/off_policy.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <string>

#include <gtest/gtest.h>

#include "bandit/incomplete_gamma.h"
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
  std::array<int, kNumOffPolicyEstimators> gamma_covered{};
  constexpr int kSeeds = 200;
  for (int seed = 1; seed <= kSeeds; ++seed) {
    const OffPolicyAccumulator acc = SimulateLog(1000 + seed, 2000, c.logging);
    for (OffPolicyEstimator e : kAllOffPolicyEstimators) {
      const OffPolicyEstimate est = acc.Estimate(e);
      if (est.lo <= truth && truth <= est.hi) ++covered[static_cast<int>(e)];
      if (est.gamma_lo <= truth && truth <= est.gamma_hi) ++gamma_covered[static_cast<int>(e)];
    }
  }
  // The gamma interval (IPS, clipped IPS) is conservative: it must cover at least as often as
  // the CLT one, and >= 180/200 by the same binomial argument.
  for (OffPolicyEstimator e : {OffPolicyEstimator::kIps, OffPolicyEstimator::kClippedIps}) {
    const int i = static_cast<int>(e);
    std::printf("%s log, %s gamma: %d/200 intervals cover %.4f (clt %d/200)\n", c.name,
                std::string(OffPolicyEstimatorName(e)).c_str(), gamma_covered[i], truth,
                covered[i]);
    EXPECT_GE(gamma_covered[i], 180) << OffPolicyEstimatorName(e);
    EXPECT_GE(gamma_covered[i], covered[i]) << OffPolicyEstimatorName(e);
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

// An event that takes part in IPS/SNIPS only (no replay draw, no reward model).
OffPolicyEvent Event(double propensity, double reward, double target_prob) {
  OffPolicyEvent e;
  e.propensity = propensity;
  e.reward = reward;
  e.target_prob = target_prob;
  return e;
}

// A rare-click world shaped like the OBD BTS log: a skewed logging policy whose rarest action
// (propensity 0.01, weight 25 under a uniform target) has the highest click rate, CTR ~1%, so
// about 2 of the ~100 clicks per log carry weight 25 and IPS is right-skewed.
constexpr int kRareK = 4;
constexpr double kRareLogging[kRareK] = {0.85, 0.10, 0.04, 0.01};
constexpr double kRareCtr[kRareK] = {0.004, 0.006, 0.010, 0.020};
constexpr double kRareTruth = (0.004 + 0.006 + 0.010 + 0.020) / 4;  // uniform target: 0.01

OffPolicyAccumulator SimulateRareClickLog(uint64_t seed, int n) {
  Rng rng(seed);
  OffPolicyAccumulator acc;
  for (int i = 0; i < n; ++i) {
    double u = rng.Uniform();
    int a = 0;
    while (a < kRareK - 1 && u >= kRareLogging[a]) u -= kRareLogging[a++];
    acc.Add(Event(kRareLogging[a], rng.Uniform() < kRareCtr[a] ? 1.0 : 0.0, 1.0 / kRareK));
  }
  return acc;
}

// Same 200-seed binomial argument as above (>= 180 fails with probability < 0.2% for a correct
// 95% interval). Here the CLT interval is the one expected to fall short (asserted only to be
// no better than the gamma one); the gamma interval must still reach 90%.
TEST(GammaIntervalTest, CoversRareClickIpsAtLeastAsOftenAsClt) {
  int clt = 0;
  int gamma = 0;
  int clt_high = 0;  // truth above the CLT interval: the skew's under-covered side
  for (int seed = 1; seed <= 200; ++seed) {
    const OffPolicyEstimate ips =
        SimulateRareClickLog(5000 + seed, 10000).Estimate(OffPolicyEstimator::kIps);
    ASSERT_EQ(ips.gamma_method, IntervalMethod::kGamma);
    if (ips.lo <= kRareTruth && kRareTruth <= ips.hi) ++clt;
    if (kRareTruth > ips.hi) ++clt_high;
    if (ips.gamma_lo <= kRareTruth && kRareTruth <= ips.gamma_hi) ++gamma;
  }
  std::printf("rare-click IPS: clt %d/200 (%d misses above), gamma %d/200 cover %.4f\n", clt,
              clt_high, gamma, kRareTruth);
  EXPECT_GE(gamma, 180);
  EXPECT_GE(gamma, clt);
}

// The gamma function pieces, against closed forms: P(1, x) = 1 - e^-x, P(1/2, x) = erf(sqrt x),
// on both sides of the series / continued-fraction switch at x = a + 1.
TEST(IncompleteGammaTest, MatchesClosedForms) {
  for (double x : {1e-8, 0.01, 0.3, 1.0, 1.49, 1.51, 2.0, 5.0, 20.0, 50.0}) {
    EXPECT_NEAR(RegularizedGammaP(1.0, x), -std::expm1(-x), 1e-14) << x;
    EXPECT_NEAR(RegularizedGammaQ(1.0, x) / std::exp(-x), 1.0, 1e-12) << x;
    EXPECT_NEAR(RegularizedGammaP(0.5, x), std::erf(std::sqrt(x)), 1e-14) << x;
    EXPECT_NEAR(RegularizedGammaQ(0.5, x) / std::erfc(std::sqrt(x)), 1.0, 1e-12) << x;
  }
  EXPECT_EQ(RegularizedGammaP(3.0, 0.0), 0.0);
  EXPECT_EQ(RegularizedGammaQ(3.0, 0.0), 1.0);
}

// For integer a = k, P(k, m) = Pr(Poisson(m) >= k) = 1 - sum_{j<k} e^-m m^j / j!.
double PoissonCdf(int x, double m) {
  double term = std::exp(-m);
  double sum = term;
  for (int j = 1; j <= x; ++j) {
    term *= m / j;
    sum += term;
  }
  return sum;
}

TEST(IncompleteGammaTest, IntegerShapeIsThePoissonTail) {
  for (int k : {1, 2, 5, 10, 40}) {
    for (double m : {0.5, 3.0, 10.0, 45.0}) {
      EXPECT_NEAR(RegularizedGammaQ(k, m), PoissonCdf(k - 1, m), 1e-13) << k << " " << m;
    }
  }
}

// Chi-square with k degrees of freedom is Gamma(k/2, scale 2). 0.975 and 0.025 quantiles from
// the standard tables (k = 2 is exact: -2 ln(1 - p); k = 1 is z_{(1+p)/2}^2), to the 7 or more
// significant digits given; so the tolerance is 5e-7 relative.
TEST(IncompleteGammaTest, InverseGivesChiSquareQuantiles) {
  struct Row {
    int k;
    double q975;
    double q025;
  };
  for (const Row& r : {Row{1, 5.023886187, 0.0009820691}, Row{2, 7.377758908, 0.05063561596},
                       Row{10, 20.48317735, 3.246972780}, Row{100, 129.5611972, 74.22192747}}) {
    EXPECT_NEAR(2 * InverseRegularizedGammaP(r.k / 2.0, 0.975) / r.q975, 1.0, 5e-7) << r.k;
    EXPECT_NEAR(2 * InverseRegularizedGammaP(r.k / 2.0, 0.025) / r.q025, 1.0, 5e-7) << r.k;
  }
  EXPECT_NEAR(2 * InverseRegularizedGammaP(1.0, 0.975), -2 * std::log(0.025), 1e-13);
}

// Exact (Garwood) Poisson limits for x events: L = P^-1(x, alpha/2), U = P^-1(x + 1, 1 - alpha/2),
// characterised by Pr(Poisson(L) >= x) = alpha/2 and Pr(Poisson(U) <= x) = alpha/2. Checked
// through the independent Poisson sum above (1e-12: both sides are double sums of ~x terms), and
// against the textbook values for x = 0 (U = -ln 0.025 = 3.688879), 1 and 10.
TEST(IncompleteGammaTest, InverseGivesExactPoissonLimits) {
  for (int x : {1, 2, 5, 10, 46, 69}) {
    const double lo = InverseRegularizedGammaP(x, 0.025);
    const double hi = InverseRegularizedGammaP(x + 1, 0.975);
    EXPECT_NEAR(1.0 - PoissonCdf(x - 1, lo), 0.025, 1e-12) << x;
    EXPECT_NEAR(PoissonCdf(x, hi), 0.025, 1e-12) << x;
  }
  EXPECT_NEAR(InverseRegularizedGammaP(1, 0.975), 3.688879454, 1e-8);
  EXPECT_NEAR(InverseRegularizedGammaP(1, 0.025), 0.02531780798, 1e-10);
  EXPECT_NEAR(InverseRegularizedGammaP(2, 0.975), 5.571643390, 1e-8);
  EXPECT_NEAR(InverseRegularizedGammaP(10, 0.025), 4.795389, 1e-6);
  EXPECT_NEAR(InverseRegularizedGammaP(11, 0.975), 18.390356, 1e-6);
}

// Round trip over shapes from 0.05 to 1e5 and tail probabilities down to 1e-10: the tail that is
// solved for (P below 1/2, Q above) comes back to the accuracy of P itself. That is limited by
// the prefactor's exponent a ln x - x - lgamma(a), whose terms are ~a ln a and are rounded to
// ~1e-16 of that: 1e-12 + 1e-15 a ln a relative (seen: 4e-14 for a <= 100, 1e-12 at a = 1e3,
// 2.3e-10 at a = 1e5, against allowances of 5e-13, 8e-12 and 1.2e-9).
TEST(IncompleteGammaTest, InverseRoundTrips) {
  for (double a : {0.05, 0.2, 0.5, 1.0, 1.7, 3.0, 10.0, 100.0, 1e3, 1e5}) {
    for (double p : {1e-10, 1e-4, 0.025, 0.3, 0.5, 0.7, 0.975, 1 - 1e-4, 1 - 1e-10}) {
      if (a < 0.1 && p < 1e-4) continue;  // x ~ (p a Gamma(a))^(1/a) underflows a double
      const double x = InverseRegularizedGammaP(a, p);
      const double tol = 1e-12 + 1e-15 * a * std::log(std::max(a, 1.0));
      ASSERT_TRUE(std::isfinite(x) && x > 0) << a << " " << p;
      if (p <= 0.5) {
        EXPECT_NEAR(RegularizedGammaP(a, x) / p, 1.0, tol) << a << " " << p;
      } else {
        EXPECT_NEAR(RegularizedGammaQ(a, x) / (1 - p), 1.0, tol) << a << " " << p;
      }
    }
  }
  EXPECT_EQ(InverseRegularizedGammaP(2.0, 0.0), 0.0);
  EXPECT_TRUE(std::isinf(InverseRegularizedGammaP(2.0, 1.0)));
}

// n events of equal weight w, x of them clicked: y = x w / n, v = x w^2 / n^2 and w_M = w / n,
// so both gamma shapes are x and x + 1 with scale w / n: the interval is exactly the Garwood
// interval times w / n.
TEST(GammaIntervalTest, EqualWeightsGiveTheScaledGarwoodInterval) {
  for (int clicks : {0, 1, 10}) {
    OffPolicyAccumulator acc;
    for (int i = 0; i < 1000; ++i) {
      acc.Add(Event(0.5, i < clicks ? 1.0 : 0.0, 1.0));  // w=2
    }
    const OffPolicyEstimate ips = acc.Estimate(OffPolicyEstimator::kIps);
    EXPECT_EQ(ips.gamma_method, IntervalMethod::kGamma);
    const double scale = 2.0 / 1000;
    const double lo = clicks == 0 ? 0.0 : InverseRegularizedGammaP(clicks, 0.025);
    EXPECT_NEAR(ips.gamma_lo, scale * lo, 1e-13) << clicks;
    EXPECT_NEAR(ips.gamma_hi, scale * InverseRegularizedGammaP(clicks + 1, 0.975), 1e-13);
    if (clicks == 10) {
      EXPECT_NEAR(ips.gamma_lo, scale * 4.795389, 1e-8);
      EXPECT_NEAR(ips.gamma_hi, scale * 18.390356, 1e-8);
    }
  }
}

// Unequal weights: the hand formula with w_M the largest weight over all events, clicked or not
// (the unclicked event of weight 10 sets the upper limit's extra event), and the clipped version
// with that weight capped at M.
TEST(GammaIntervalTest, UsesTheLargestWeightOfAnyEvent) {
  OffPolicyAccumulator acc(OffPolicyOptions{.clip = 4.0});
  acc.Add(Event(0.5, 1.0, 1.0));  // w = 2, clicked
  acc.Add(Event(0.2, 1.0, 0.6));  // w = 3, clicked
  acc.Add(Event(0.1, 0.0, 1.0));  // w = 10, not clicked
  acc.Add(Event(1.0, 0.0, 0.5));  // w = 0.5
  const double n = 4;
  const auto expected = [&](double w_max) {
    const double y = 5.0 / n;
    const double v = 13.0 / (n * n);
    const double wm = w_max / n;
    const double lo = v / y * InverseRegularizedGammaP(y * y / v, 0.025);
    const double yu = y + wm;
    const double vu = v + wm * wm;
    return std::array<double, 2>{lo, vu / yu * InverseRegularizedGammaP(yu * yu / vu, 0.975)};
  };
  const OffPolicyEstimate ips = acc.Estimate(OffPolicyEstimator::kIps);
  EXPECT_NEAR(ips.gamma_lo, expected(10.0)[0], 1e-13);
  EXPECT_NEAR(ips.gamma_hi, expected(10.0)[1], 1e-13);
  const OffPolicyEstimate clipped = acc.Estimate(OffPolicyEstimator::kClippedIps);
  EXPECT_EQ(clipped.gamma_method, IntervalMethod::kGamma);
  EXPECT_NEAR(clipped.gamma_lo, expected(4.0)[0], 1e-13);  // clicked weights 2, 3 are < M
  EXPECT_NEAR(clipped.gamma_hi, expected(4.0)[1], 1e-13);
  EXPECT_LT(clipped.gamma_hi, ips.gamma_hi);
  // Gamma: right-skewed, so the upper limit is further from the estimate than the lower one.
  EXPECT_GT(ips.gamma_hi - ips.value, ips.value - ips.gamma_lo);
  // Merging shards keeps the largest weight.
  OffPolicyAccumulator first(OffPolicyOptions{.clip = 4.0});
  OffPolicyAccumulator second(OffPolicyOptions{.clip = 4.0});
  first.Add(Event(0.5, 1.0, 1.0));
  first.Add(Event(0.2, 1.0, 0.6));
  second.Add(Event(0.1, 0.0, 1.0));
  second.Add(Event(1.0, 0.0, 0.5));
  first.Merge(second);
  EXPECT_DOUBLE_EQ(first.Estimate(OffPolicyEstimator::kIps).gamma_hi, ips.gamma_hi);
}

// Rewards above gamma_reward_bound enlarge the extra event; a negative reward makes a negative
// term, where the gamma model does not apply: gamma_* fall back to the CLT interval.
TEST(GammaIntervalTest, RewardScaleAndNegativeFallback) {
  OffPolicyAccumulator small;
  OffPolicyAccumulator big;
  for (int i = 0; i < 100; ++i) {
    small.Add(Event(0.5, i < 5 ? 1.0 : 0.0, 0.5));
    big.Add(Event(0.5, i < 5 ? 3.0 : 0.0, 0.5));
  }
  // Every term scales by 3 and so does R: the interval is scale-equivariant.
  const OffPolicyEstimate s = small.Estimate(OffPolicyEstimator::kIps);
  const OffPolicyEstimate b = big.Estimate(OffPolicyEstimator::kIps);
  EXPECT_NEAR(b.gamma_lo, 3 * s.gamma_lo, 1e-13);
  EXPECT_NEAR(b.gamma_hi, 3 * s.gamma_hi, 1e-13);

  big.Add(Event(0.5, -1.0, 0.5));
  for (OffPolicyEstimator e : {OffPolicyEstimator::kIps, OffPolicyEstimator::kClippedIps}) {
    const OffPolicyEstimate est = big.Estimate(e);
    EXPECT_EQ(est.gamma_method, IntervalMethod::kClt);
    EXPECT_EQ(est.gamma_lo, est.lo);
    EXPECT_EQ(est.gamma_hi, est.hi);
  }
  // The other estimators never report a gamma interval.
  EXPECT_EQ(small.Estimate(OffPolicyEstimator::kSnips).gamma_method, IntervalMethod::kClt);
  EXPECT_EQ(small.Estimate(OffPolicyEstimator::kSnips).gamma_hi,
            small.Estimate(OffPolicyEstimator::kSnips).hi);
}

// Under a uniform log about n / K events match, and replay reports the match count as its ESS.
TEST(ReplayTest, UniformLogMatchesAboutOneInK) {
  const OffPolicyAccumulator acc = SimulateLog(5, 40000, UniformLogging);
  const OffPolicyEstimate replay = acc.Estimate(OffPolicyEstimator::kReplay);
  // Matched ~ Binomial(40000, 1/4): mean 10000, sd 87.
  EXPECT_NEAR(replay.ess, 10000, 500);
  EXPECT_EQ(replay.events, static_cast<int64_t>(replay.ess));
}

TEST(CrossFitRewardModelTest, PredictsFromTheOtherFoldOnly) {
  CrossFitRewardModel model(1, PosteriorOptions{.ridge_lambda = 1e-6});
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
  EXPECT_FALSE(ValidateOffPolicyOptions(OffPolicyOptions{.gamma_reward_bound = 0.0}).ok());
  EXPECT_TRUE(ValidateOffPolicyOptions(OffPolicyOptions{}).ok());
}

}  // namespace
}  // namespace bandit
