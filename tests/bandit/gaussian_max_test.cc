#include "bandit/gaussian_max.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <span>
#include <string>
#include <numeric>
#include <vector>

#include "bandit/quadrature.h"
#include "bandit/random.h"

namespace bandit {
namespace {

// ---- Reference ----

constexpr double kInvSqrt2 = 0.70710678118654752440;
constexpr double kLogSqrt2Pi = 0.91893853320467274178;
// Integration half-width in units of sd_k: the normal mass beyond 8.5 sd is 1e-17.
constexpr double kHalfWidth = 8.5;
// Phi(-8.3) = 5e-17: below m_j - 8.3 sd_j arm j's CDF, and hence the whole product, is
// negligible; above m_j + 8.3 sd_j its CDF is 1 to double precision.
constexpr double kNegligibleZ = 8.3;
constexpr double kTolerance = 1e-9;

// log Phi(z), accurate in both tails: erfc keeps relative accuracy for negative z (down to
// z ~ -38, past which the asymptotic series takes over) and log1p keeps it as Phi -> 1.
double LogNormalCdf(double z) {
  if (z < -38.0) {
    // Mills ratio: Phi(z) ~ phi(z) / -z * (1 - 1/z^2 + 3/z^4).
    const double z2 = z * z;
    return -0.5 * z2 - kLogSqrt2Pi - std::log(-z) + std::log1p(-1.0 / z2 + 3.0 / (z2 * z2));
  }
  if (z < 0.0) return std::log(0.5 * std::erfc(-z * kInvSqrt2));
  return std::log1p(-0.5 * std::erfc(z * kInvSqrt2));
}

// Arm j's CDF at s = m_k + sd_k z is Phi(offset + slope * z).
struct ActiveArm {
  double offset;
  double slope;
};

// The previous implementation (adaptive Gauss-Kronrod to 1e-9, up to 2000 panels), kept as the
// reference that the fixed rule is checked against.
double ReferenceProbabilityOfMax(std::span<const double> means, std::span<const double> sds, int k) {
  const int n = static_cast<int>(means.size());
  if (n == 1) return 1.0;
  // Point masses: the largest one, M, is a hard lower limit for everybody else.
  double point_max = -std::numeric_limits<double>::infinity();
  int point_ties = 0;
  for (int j = 0; j < n; ++j) {
    if (sds[j] > 0.0) continue;
    if (means[j] > point_max) {
      point_max = means[j];
      point_ties = 1;
    } else if (means[j] == point_max) {
      ++point_ties;
    }
  }

  if (sds[k] <= 0.0) {
    // A point mass wins when it is the largest point mass (ties split equally) and every
    // continuous arm falls below it.
    if (means[k] < point_max) return 0.0;
    double log_p = 0.0;
    for (int j = 0; j < n; ++j) {
      if (sds[j] > 0.0) log_p += LogNormalCdf((point_max - means[j]) / sds[j]);
    }
    return std::exp(log_p) / point_ties;
  }

  const double mk = means[k];
  const double sk = sds[k];
  // Lower limit in z-space: the largest of -8.5, the point-mass bound and each other arm's
  // negligible-CDF point (one factor below 1e-16 makes the whole product negligible).
  double z_lo = -kHalfWidth;
  if (point_ties > 0) z_lo = std::max(z_lo, (point_max - mk) / sk);
  for (int j = 0; j < n; ++j) {
    if (j == k || sds[j] <= 0.0) continue;
    z_lo = std::max(z_lo, (means[j] - kNegligibleZ * sds[j] - mk) / sk);
  }
  const double z_hi = kHalfWidth;
  if (z_lo >= z_hi) return 0.0;

  // Arms whose CDF is 1 to double precision over the whole interval drop out. The buffer is
  // thread-local so that a warmed-up call does not allocate.
  thread_local std::vector<ActiveArm> active;
  active.clear();
  const double s_lo = mk + sk * z_lo;
  for (int j = 0; j < n; ++j) {
    if (j == k || sds[j] <= 0.0) continue;
    if ((s_lo - means[j]) / sds[j] > kNegligibleZ) continue;
    active.push_back({(mk - means[j]) / sds[j], sk / sds[j]});
  }
  if (active.empty()) {
    // Only the normal tail above z_lo remains; the 8.5 sd upper cut is irrelevant here.
    return 0.5 * std::erfc(z_lo * kInvSqrt2);
  }

  // Panel breakpoints: 8 equal panels, plus, for arms much narrower than arm k (their CDF
  // steps within a fraction of a panel, which quadrature nodes could straddle unnoticed), the
  // centre and both ends of the step. Capped so the cost stays bounded; beyond the cap the
  // adaptive refinement is relied on alone.
  constexpr int kBasePanels = 8;
  constexpr int kMaxNarrowArms = 32;
  constexpr double kNarrowSlope = 16.0;
  thread_local std::vector<double> breaks;
  breaks.clear();
  for (int i = 0; i <= kBasePanels; ++i) {
    breaks.push_back(z_lo + (z_hi - z_lo) * i / kBasePanels);
  }
  int narrow = 0;
  for (const ActiveArm& a : active) {
    if (a.slope <= kNarrowSlope || narrow == kMaxNarrowArms) continue;
    const double centre = -a.offset / a.slope;
    const double half = kNegligibleZ / a.slope;
    if (centre - half >= z_hi) continue;
    ++narrow;
    for (double z : {centre - half, centre, centre + half}) {
      if (z > z_lo && z < z_hi) breaks.push_back(z);
    }
  }
  if (narrow > 0) std::sort(breaks.begin(), breaks.end());

  auto integrand = [](double z) {
    double log_f = -0.5 * z * z - kLogSqrt2Pi;
    for (const ActiveArm& a : active) {
      log_f += LogNormalCdf(a.offset + a.slope * z);
      if (log_f < -745.0) return 0.0;  // exp underflows; the remaining factors are <= 1
    }
    return std::exp(log_f);
  };
  // 8 panels of 15 points (120 evaluations) when the integrand is smooth.
  const double p = internal::IntegrateAdaptive(integrand, breaks, 1, kTolerance);
  return std::clamp(p, 0.0, 1.0);
}

// Tolerance for the fixed-rule integrals, relaxed from 1e-9 (the adaptive rule's) to 1e-5: the
// requirement is 1e-4 absolute, the rule's error budget (see MatchesAdaptiveReference) ~1e-6.
// Closed forms that bypass the integral (point mass k) keep 1e-12.
constexpr double kQuadTolerance = 1e-5;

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
    // kQuadTolerance: the fixed 8-point rule's error is ~1e-6 (was 1e-9 with the adaptive one).
    EXPECT_NEAR(ProbabilityOfMax(m, s, 0), expected, kQuadTolerance)
        << c.m1 << " " << c.s1 << " " << c.m2 << " " << c.s2;
    EXPECT_NEAR(ProbabilityOfMax(m, s, 1), 1.0 - expected, kQuadTolerance);
  }
}

TEST(ProbabilityOfMaxTest, IdenticalArmsShareEqually) {
  for (int n : {2, 3, 10, 100, 1000}) {
    const std::vector<double> m(n, 1.5), s(n, 0.7);
    for (int k : {0, n / 2, n - 1}) {
      EXPECT_NEAR(ProbabilityOfMax(m, s, k), 1.0 / n, kQuadTolerance) << "K=" << n;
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
    EXPECT_NEAR(ProbabilityOfMax(m, s, 2), 1.0 - Phi(4.0), kQuadTolerance);
  }
  {
    // Two tied point masses at 0 and N(0, 1): the continuous arm wins half the time, the
    // point masses split the other half.
    const std::vector<double> m = {0.0, 0.0, 0.0}, s = {0.0, 1.0, 0.0};
    EXPECT_NEAR(ProbabilityOfMax(m, s, 0), 0.25, 1e-12);
    EXPECT_NEAR(ProbabilityOfMax(m, s, 1), 0.5, kQuadTolerance);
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
    EXPECT_NEAR(SumOfProbabilities(m, s), 1.0, kQuadTolerance);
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

// Configurations that stress the fixed rule: near-exchangeable arms (the product of many CDFs
// steps fast), widths over 8 orders of magnitude with point masses, a few narrow arms among
// wide ones near the top, and very wide arms.
struct Scenario {
  std::vector<double> means, sds;
};

Scenario MakeScenario(int kind, int n, Rng& rng) {
  Scenario s;
  s.means.resize(n);
  s.sds.resize(n);
  for (int j = 0; j < n; ++j) {
    switch (kind) {
      case 0:  // nearly exchangeable
        s.means[j] = 0.1 * rng.Normal();
        s.sds[j] = 0.5 + rng.Uniform();
        break;
      case 1:  // widths over 8 decades, 10% point masses
        s.means[j] = rng.Normal();
        s.sds[j] = rng.Below(10) == 0 ? 0.0 : std::pow(10.0, -6.0 + 8.0 * rng.Uniform());
        break;
      case 2:  // mostly wide, some very narrow, all close to the top
        s.means[j] = 0.3 * rng.Normal();
        s.sds[j] = rng.Below(4) == 0 ? std::pow(10.0, -5.0 + 4.0 * rng.Uniform()) : 1.0;
        break;
      case 3:  // serving-like: spread means, sds within a factor 30
        s.means[j] = rng.Normal();
        s.sds[j] = 0.05 * std::pow(30.0, rng.Uniform());
        break;
      default:  // very wide arms with tiny mean differences, and a narrow one
        s.means[j] = 1e-3 * rng.Normal();
        s.sds[j] = j == 0 ? 1e-4 : 1e3 * (1.0 + rng.Uniform());
        break;
    }
  }
  return s;
}

TEST(ProbabilityOfMaxTest, MatchesAdaptiveReference) {
  // The requirement is 1e-4 absolute. The rule's own budget is below it: GL-8 panels of
  // <= 4 sds of the narrowest varying arm (<= 3 sd_k), window cuts < 1e-9, and the float
  // tails' bound (gaussian_max.h: < 2.1e-6 for K = 1000), so 1e-5 still fails on any
  // mis-resolved step (those cost >= 1e-3).
  constexpr double kTolerance = 1e-5;
  Rng rng(2024);
  double worst = 0.0;
  for (int kind = 0; kind < 5; ++kind) {
    for (int n : {2, 3, 5, 10, 30, 100, 300, 1000}) {
      const int trials = n <= 30 ? 20 : (n <= 100 ? 4 : 1);
      for (int trial = 0; trial < trials; ++trial) {
        const Scenario sc = MakeScenario(kind, n, rng);
        // Every arm for small K; for large K a sample, biased to the likely winners.
        std::vector<int> ks;
        if (n <= 30) {
          for (int k = 0; k < n; ++k) ks.push_back(k);
        } else {
          std::vector<int> order(n);
          std::iota(order.begin(), order.end(), 0);
          std::sort(order.begin(), order.end(), [&](int a, int b) {
            return sc.means[a] + 2.0 * sc.sds[a] > sc.means[b] + 2.0 * sc.sds[b];
          });
          for (int i = 0; i < 6; ++i) ks.push_back(order[i]);
          for (int i = 0; i < 4; ++i) ks.push_back(static_cast<int>(rng.Below(n)));
        }
        for (int k : ks) {
          const double expected = ReferenceProbabilityOfMax(sc.means, sc.sds, k);
          const double actual = ProbabilityOfMax(sc.means, sc.sds, k);
          worst = std::max(worst, std::abs(actual - expected));
          ASSERT_NEAR(actual, expected, kTolerance)
              << "kind " << kind << " K=" << n << " trial " << trial << " k=" << k
              << " mean " << sc.means[k] << " sd " << sc.sds[k];
        }
      }
    }
  }
  std::printf("max |fixed - adaptive| = %.3g\n", worst);
}

TEST(ProbabilityOfMaxTest, RelativeErrorIsSmallForManyArms) {
  // With many arms each P_k is small, so an absolute bound says little about the IPS weight
  // 1 / P_k. The shrunk window, the interpolated log F and the float tails keep the relative
  // error near 1e-7 (gaussian_max.h); 1e-6 relative on top of twice the reference's own 1e-9
  // leaves a margin of ~10 and fails if the interpolant is accepted when it should not be
  // (its test admits 1e-6 in log F, the F it then yields is checked here node by node through
  // the integral). Every family at K = 20 and 100 (the serving sizes) and 1000.
  Rng rng(4242);
  double worst = 0.0;
  for (int kind = 0; kind < 5; ++kind) {
    for (int n : {20, 100, 1000}) {
      const int trials = n <= 100 ? 2 : 1;
      for (int trial = 0; trial < trials; ++trial) {
        const Scenario sc = MakeScenario(kind, n, rng);
        const int stride = n <= 100 ? 1 : 97;
        for (int k = 0; k < n; k += stride) {
          const double expected = ReferenceProbabilityOfMax(sc.means, sc.sds, k);
          const double actual = ProbabilityOfMax(sc.means, sc.sds, k);
          const double excess = std::abs(actual - expected) - 2.0 * kTolerance;
          if (expected > 0.0) worst = std::max(worst, excess / expected);
          ASSERT_LE(excess, 1e-6 * expected)
              << "kind " << kind << " K=" << n << " trial " << trial << " k=" << k << " p "
              << expected << " actual " << actual;
        }
      }
    }
  }
  std::printf("max relative excess over the reference's tolerance = %.3g\n", worst);
}

TEST(ProbabilityOfMaxTest, NarrowArmAtTheTopOfAWideOne) {
  // A narrow arm whose CDF steps in the middle of arm k's bulk, and many equal wide arms: the
  // two-arm closed form against N(c, tiny) is Phi((m_k - c) / sd_k) for the wide arm, here
  // combined with a third, far-below arm that changes nothing.
  for (double c : {-2.0, -0.37, 0.0, 0.81, 2.5}) {
    for (double tiny : {1e-9, 1e-5, 1e-2}) {
      const std::vector<double> m = {0.0, c, -100.0}, s = {1.0, tiny, 1.0};
      const double expected = Phi(-c / std::hypot(1.0, tiny));
      EXPECT_NEAR(ProbabilityOfMax(m, s, 0), expected, 1e-7) << c << " " << tiny;
      EXPECT_NEAR(ProbabilityOfMax(m, s, 1), 1.0 - expected, 1e-7) << c << " " << tiny;
    }
  }
}

// ---- ProbabilitiesOfMax (all K at once) ----

// All K at once against the per-arm function. Both rules carry absolute error < ~1.4e-6
// against the adaptive reference (see MatchesAdaptiveReference), so they agree within 2 x that
// plus the renormalisation (< 1e-6 relative); 1e-5 keeps a margin while any mis-resolved step
// (>= 1e-3) still fails.
constexpr double kAllVsPerArmTolerance = 1e-5;

void ExpectMatchesPerArm(const std::vector<double>& m, const std::vector<double>& s,
                         const std::string& label, double* worst) {
  const int n = static_cast<int>(m.size());
  std::vector<double> all(n, -1.0);
  ProbabilitiesOfMax(m, s, all);
  double sum = 0.0;
  for (int k = 0; k < n; ++k) {
    const double expected = ProbabilityOfMax(m, s, k);
    *worst = std::max(*worst, std::abs(all[k] - expected));
    ASSERT_NEAR(all[k], expected, kAllVsPerArmTolerance)
        << label << " k=" << k << " mean " << m[k] << " sd " << s[k];
    ASSERT_GE(all[k], 0.0);
    sum += all[k];
  }
  // Renormalised (or the per-arm fallback, whose sums the tests above hold to 1e-6).
  EXPECT_NEAR(sum, 1.0, 1e-6) << label;
}

TEST(ProbabilitiesOfMaxTest, MatchesPerArmOnRandomFamilies) {
  Rng rng(77);
  double worst = 0.0;
  for (int kind = 0; kind < 5; ++kind) {
    for (int n : {2, 3, 5, 10, 34, 100, 300, 1000}) {
      const int trials = n <= 34 ? 10 : (n <= 100 ? 3 : 1);
      for (int trial = 0; trial < trials; ++trial) {
        const Scenario sc = MakeScenario(kind, n, rng);
        ExpectMatchesPerArm(sc.means, sc.sds,
                            "kind " + std::to_string(kind) + " K=" + std::to_string(n) +
                                " trial " + std::to_string(trial),
                            &worst);
        if (HasFatalFailure()) return;
      }
    }
  }
  std::printf("max |all-at-once - per-arm| = %.3g\n", worst);
}

TEST(ProbabilitiesOfMaxTest, MatchesAdaptiveReference) {
  // The same families and sampling of k as ProbabilityOfMaxTest.MatchesAdaptiveReference and
  // the same 1e-5 (the shared grid's panels are never wider than the per-arm rule's).
  constexpr double kTolerance = 1e-5;
  Rng rng(99);
  double worst = 0.0;
  for (int kind = 0; kind < 5; ++kind) {
    for (int n : {2, 5, 34, 100, 1000}) {
      const int trials = n <= 34 ? 5 : 1;
      for (int trial = 0; trial < trials; ++trial) {
        const Scenario sc = MakeScenario(kind, n, rng);
        std::vector<double> all(n);
        ProbabilitiesOfMax(sc.means, sc.sds, all);
        std::vector<int> ks;
        if (n <= 34) {
          for (int k = 0; k < n; ++k) ks.push_back(k);
        } else {
          std::vector<int> order(n);
          std::iota(order.begin(), order.end(), 0);
          std::sort(order.begin(), order.end(), [&](int a, int b) {
            return sc.means[a] + 2.0 * sc.sds[a] > sc.means[b] + 2.0 * sc.sds[b];
          });
          for (int i = 0; i < 6; ++i) ks.push_back(order[i]);
          for (int i = 0; i < 4; ++i) ks.push_back(static_cast<int>(rng.Below(n)));
        }
        for (int k : ks) {
          const double expected = ReferenceProbabilityOfMax(sc.means, sc.sds, k);
          worst = std::max(worst, std::abs(all[k] - expected));
          ASSERT_NEAR(all[k], expected, kTolerance)
              << "kind " << kind << " K=" << n << " trial " << trial << " k=" << k;
        }
      }
    }
  }
  std::printf("max |all-at-once - adaptive| = %.3g\n", worst);
}

TEST(ProbabilitiesOfMaxTest, SumsToOneAcrossScalesWithPointMasses) {
  // The family of SumsToOneAcrossScales: sds over 8 decades, 10% exact point masses.
  Rng rng(7);
  double worst = 0.0;
  for (int trial = 0; trial < 50; ++trial) {
    const int n = 2 + static_cast<int>(rng.Below(30));
    std::vector<double> m(n), s(n);
    for (int j = 0; j < n; ++j) {
      m[j] = rng.Normal();
      s[j] = rng.Below(10) == 0 ? 0.0 : std::pow(10.0, -6.0 + 8.0 * rng.Uniform());
    }
    ExpectMatchesPerArm(m, s, "trial " + std::to_string(trial), &worst);
    if (HasFatalFailure()) return;
  }
}

TEST(ProbabilitiesOfMaxTest, ClosedFormsAndEdgeCases) {
  std::vector<double> out(1);
  ProbabilitiesOfMax(std::vector<double>{0.3}, std::vector<double>{2.0}, out);
  EXPECT_EQ(out[0], 1.0);
  {
    // Two arms: P(X1 > X2) = Phi((m1 - m2) / sqrt(s1^2 + s2^2)).
    const std::vector<double> m = {0.2, 0.0}, s = {0.1, 3.0};
    out.resize(2);
    ProbabilitiesOfMax(m, s, out);
    const double expected = Phi(0.2 / std::hypot(0.1, 3.0));
    EXPECT_NEAR(out[0], expected, kQuadTolerance);
    EXPECT_NEAR(out[1], 1.0 - expected, kQuadTolerance);
  }
  {
    // Identical arms share equally (K = 1000: each 1e-3, the bound is absolute).
    for (int n : {2, 34, 1000}) {
      const std::vector<double> m(n, 1.5), s(n, 0.7);
      out.resize(n);
      ProbabilitiesOfMax(m, s, out);
      for (int k : {0, n / 2, n - 1}) EXPECT_NEAR(out[k], 1.0 / n, kQuadTolerance) << n;
    }
  }
  {
    // Point masses: the larger one wins whenever the continuous arm falls below it.
    const std::vector<double> m = {1.0, 2.0, 0.0}, s = {0.0, 0.0, 0.5};
    out.resize(3);
    ProbabilitiesOfMax(m, s, out);
    EXPECT_EQ(out[0], 0.0);
    EXPECT_NEAR(out[1], Phi(4.0), 1e-12);
    EXPECT_NEAR(out[2], 1.0 - Phi(4.0), kQuadTolerance);
  }
  {
    // Only point masses: a deterministic argmax with equal tie shares.
    const std::vector<double> m = {3.0, 1.0, 3.0, 3.0}, s = {0.0, 0.0, 0.0, 0.0};
    out.resize(4);
    ProbabilitiesOfMax(m, s, out);
    EXPECT_NEAR(out[0], 1.0 / 3.0, 1e-15);
    EXPECT_EQ(out[1], 0.0);
    EXPECT_NEAR(out[2], 1.0 / 3.0, 1e-15);
  }
  {
    // A narrow arm stepping inside a wide one's bulk (the two-arm closed form, a third arm far
    // below changing nothing).
    for (double c : {-2.0, -0.37, 0.81}) {
      for (double tiny : {1e-9, 1e-5, 1e-2}) {
        const std::vector<double> m = {0.0, c, -100.0}, s = {1.0, tiny, 1.0};
        out.resize(3);
        ProbabilitiesOfMax(m, s, out);
        const double expected = Phi(-c / std::hypot(1.0, tiny));
        EXPECT_NEAR(out[0], expected, 1e-6) << c << " " << tiny;
        EXPECT_NEAR(out[1], 1.0 - expected, 1e-6) << c << " " << tiny;
        EXPECT_LT(out[2], 1e-12);
      }
    }
  }
}

}  // namespace
}  // namespace bandit
