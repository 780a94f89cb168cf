#include "bandit/gaussian_max.h"

#include <gtest/gtest.h>

#include <cmath>
#include <numeric>
#include <vector>

#include "bandit/quadrature.h"
#include "bandit/random.h"

namespace bandit {
namespace {

double Phi(double z) { return 0.5 * std::erfc(-z / std::sqrt(2.0)); }

double SumOfProbabilities(const std::vector<double>& means, const std::vector<double>& sds) {
  double sum = 0.0;
  for (int k = 0; k < static_cast<int>(means.size()); ++k) {
    sum += ProbabilityOfMax(means, sds, k);
  }
  return sum;
}

TEST(QuadratureTest, KronrodRuleIsExactForDegree22AndGaussForDegree13) {
  // One panel, no refinement: K15 integrates polynomials of degree <= 22 exactly and G7 those
  // of degree <= 13, so the constants are right iff both hit 1 / (n + 1) on [0, 1].
  auto x22 = [](double x) { return std::pow(x, 22); };
  auto x13 = [](double x) { return std::pow(x, 13); };
  EXPECT_NEAR(internal::GaussKronrod15(x22, 0.0, 1.0).kronrod, 1.0 / 23.0, 1e-15);
  EXPECT_NEAR(internal::GaussKronrod15(x13, 0.0, 1.0).gauss, 1.0 / 14.0, 1e-15);
  // Degree 14 is beyond G7, so the error estimate is non-zero and refinement fixes it.
  auto x30 = [](double x) { return std::pow(x, 30); };
  EXPECT_GT(std::abs(internal::GaussKronrod15(x30, 0.0, 1.0).kronrod -
                     internal::GaussKronrod15(x30, 0.0, 1.0).gauss),
            1e-8);
  EXPECT_NEAR(internal::IntegrateAdaptive(x30, 0.0, 1.0, 1, 1e-13), 1.0 / 31.0, 1e-13);
}

TEST(ProbabilityOfMaxTest, SingleArmIsCertain) {
  const std::vector<double> m = {0.3}, s = {2.0};
  EXPECT_EQ(ProbabilityOfMax(m, s, 0), 1.0);
}

TEST(ProbabilityOfMaxTest, TwoArmsMatchClosedForm) {
  // X1 - X2 ~ N(m1 - m2, s1^2 + s2^2), so P(X1 > X2) = Phi((m1 - m2) / sqrt(s1^2 + s2^2)).
  struct Case {
    double m1, s1, m2, s2;
  };
  const Case cases[] = {
      {0.0, 1.0, 0.0, 1.0},  {1.0, 1.0, 0.0, 1.0},    {0.0, 1.0, 3.0, 0.5},    {0.2, 0.1, 0.0, 3.0},
      {5.0, 1e-6, 5.0, 1.0}, {5.0, 1.0, 5.3, 1e-6},   {-2.0, 4.0, 1.0, 0.01},  {0.0, 1.0, 9.0, 1.0},
      {0.0, 1.0, -9.0, 1.0}, {1e3, 1e2, 1.1e3, 1e-3}, {0.0, 1e-3, 1e-3, 1e-3},
  };
  for (const Case& c : cases) {
    const std::vector<double> m = {c.m1, c.m2}, s = {c.s1, c.s2};
    const double expected = Phi((c.m1 - c.m2) / std::hypot(c.s1, c.s2));
    EXPECT_NEAR(ProbabilityOfMax(m, s, 0), expected, 1e-9)
        << c.m1 << " " << c.s1 << " " << c.m2 << " " << c.s2;
    EXPECT_NEAR(ProbabilityOfMax(m, s, 1), 1.0 - expected, 1e-9);
  }
}

TEST(ProbabilityOfMaxTest, IdenticalArmsShareEqually) {
  for (int n : {2, 3, 10, 100, 1000}) {
    const std::vector<double> m(n, 1.5), s(n, 0.7);
    for (int k : {0, n / 2, n - 1}) {
      EXPECT_NEAR(ProbabilityOfMax(m, s, k), 1.0 / n, 1e-9) << "K=" << n;
    }
  }
}

TEST(ProbabilityOfMaxTest, MatchesMonteCarloForTenArms) {
  // Close means and a mix of widths so that several arms have real probability.
  const std::vector<double> m = {0.0, 0.3, -0.2, 0.5, 0.1, 0.45, -1.0, 0.2, 0.35, 0.0};
  const std::vector<double> s = {1.0, 0.5, 2.0, 0.1, 0.8, 0.3, 3.0, 0.05, 0.6, 1e-3};
  const int n = static_cast<int>(m.size());
  constexpr int kDraws = 1000000;
  std::vector<int> wins(n, 0);
  Rng rng(42);
  for (int t = 0; t < kDraws; ++t) {
    int best = 0;
    double best_value = -INFINITY;
    for (int j = 0; j < n; ++j) {
      const double v = m[j] + s[j] * rng.Normal();
      if (v > best_value) {
        best_value = v;
        best = j;
      }
    }
    ++wins[best];
  }
  double sum = 0.0;
  for (int k = 0; k < n; ++k) {
    const double p = ProbabilityOfMax(m, s, k);
    sum += p;
    // The win count is Binomial(n, p): 4 standard errors plus the integration error.
    const double tolerance = 4.0 * std::sqrt(p * (1.0 - p) / kDraws) + 1e-6;
    EXPECT_NEAR(static_cast<double>(wins[k]) / kDraws, p, tolerance) << "arm " << k;
  }
  EXPECT_NEAR(sum, 1.0, 1e-6);
}

TEST(ProbabilityOfMaxTest, PointMasses) {
  {
    // The larger point mass wins whenever the continuous arm falls below it.
    const std::vector<double> m = {1.0, 2.0, 0.0}, s = {0.0, 0.0, 0.5};
    EXPECT_EQ(ProbabilityOfMax(m, s, 0), 0.0);
    EXPECT_NEAR(ProbabilityOfMax(m, s, 1), Phi(4.0), 1e-12);
    EXPECT_NEAR(ProbabilityOfMax(m, s, 2), 1.0 - Phi(4.0), 1e-9);
  }
  {
    // Two tied point masses at 0 and N(0, 1): the continuous arm wins half the time, the
    // point masses split the other half.
    const std::vector<double> m = {0.0, 0.0, 0.0}, s = {0.0, 1.0, 0.0};
    EXPECT_NEAR(ProbabilityOfMax(m, s, 0), 0.25, 1e-12);
    EXPECT_NEAR(ProbabilityOfMax(m, s, 1), 0.5, 1e-9);
    EXPECT_NEAR(ProbabilityOfMax(m, s, 2), 0.25, 1e-12);
  }
  {
    // Only point masses: a deterministic argmax with equal tie shares.
    const std::vector<double> m = {3.0, 1.0, 3.0, 3.0}, s = {0.0, 0.0, 0.0, 0.0};
    EXPECT_NEAR(ProbabilityOfMax(m, s, 0), 1.0 / 3.0, 1e-15);
    EXPECT_EQ(ProbabilityOfMax(m, s, 1), 0.0);
    EXPECT_NEAR(SumOfProbabilities(m, s), 1.0, 1e-15);
  }
  {
    // Point mass c against N(m, s) and N(m', s'): P(point) = Phi((c-m)/s) Phi((c-m')/s').
    const std::vector<double> m = {0.5, 0.0, 1.0}, s = {0.0, 1.0, 2.0};
    EXPECT_NEAR(ProbabilityOfMax(m, s, 0), Phi(0.5) * Phi(-0.25), 1e-12);
    EXPECT_NEAR(SumOfProbabilities(m, s), 1.0, 1e-9);
  }
}

TEST(ProbabilityOfMaxTest, SumsToOneAcrossScales) {
  Rng rng(7);
  for (int trial = 0; trial < 50; ++trial) {
    const int n = 2 + static_cast<int>(rng.Below(30));
    std::vector<double> m(n), s(n);
    for (int j = 0; j < n; ++j) {
      m[j] = rng.Normal();
      // sds over 8 orders of magnitude, some exact point masses.
      s[j] = rng.Below(10) == 0 ? 0.0 : std::pow(10.0, -6.0 + 8.0 * rng.Uniform());
    }
    EXPECT_NEAR(SumOfProbabilities(m, s), 1.0, 1e-6) << "trial " << trial;
  }
}

TEST(ProbabilityOfMaxTest, SumsToOneForManyArms) {
  // K = 500 nearly exchangeable arms: each probability is small, the error bound is absolute.
  Rng rng(11);
  const int n = 500;
  std::vector<double> m(n), s(n);
  for (int j = 0; j < n; ++j) {
    m[j] = 0.1 * rng.Normal();
    s[j] = 0.5 + rng.Uniform();
  }
  EXPECT_NEAR(SumOfProbabilities(m, s), 1.0, 1e-6);
}

}  // namespace
}  // namespace bandit
