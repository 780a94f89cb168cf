// Beta-Bernoulli Thompson sampling (context-free): rewards are treated as Bernoulli
// successes (clamped to [0, 1] through s = clamp(reward_sum, 0, n)), uniform Beta(1, 1) prior.
#include <math.h>  // lgamma_r: std::lgamma writes the global signgam (a data race)

#include <algorithm>
#include <cmath>
#include <memory>
#include <vector>

#include "bandit/policies_internal.h"
#include "bandit/quadrature.h"

namespace bandit {
namespace internal {
namespace {

double LogBeta(double a, double b) {
  int sign = 0;
  return ::lgamma_r(a, &sign) + ::lgamma_r(b, &sign) - ::lgamma_r(a + b, &sign);
}

// Continued fraction of I_x(a, b) (Numerical Recipes 6.4, modified Lentz); converges fast for
// x < (a + 1) / (a + b + 2), in O(sqrt(max(a, b))) iterations.
double BetaContinuedFraction(double a, double b, double x) {
  constexpr int kMaxIterations = 10000;
  constexpr double kEps = 1e-15;
  constexpr double kTiny = 1e-300;
  const double qab = a + b;
  const double qap = a + 1.0;
  const double qam = a - 1.0;
  double c = 1.0;
  double d = 1.0 - qab * x / qap;
  if (std::abs(d) < kTiny) d = kTiny;
  d = 1.0 / d;
  double h = d;
  for (int m = 1; m <= kMaxIterations; ++m) {
    const double m2 = 2.0 * m;
    double aa = m * (b - m) * x / ((qam + m2) * (a + m2));
    d = 1.0 + aa * d;
    if (std::abs(d) < kTiny) d = kTiny;
    c = 1.0 + aa / c;
    if (std::abs(c) < kTiny) c = kTiny;
    d = 1.0 / d;
    h *= d * c;
    aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2));
    d = 1.0 + aa * d;
    if (std::abs(d) < kTiny) d = kTiny;
    c = 1.0 + aa / c;
    if (std::abs(c) < kTiny) c = kTiny;
    d = 1.0 / d;
    const double del = d * c;
    h *= del;
    if (std::abs(del - 1.0) < kEps) break;
  }
  return h;
}

// log I_x(a, b) given log B(a, b); log space so that a tiny CDF does not underflow.
double LogIncompleteBeta(double a, double b, double log_beta, double x) {
  if (x <= 0.0) return -HUGE_VAL;
  if (x >= 1.0) return 0.0;
  const double log_front = a * std::log(x) + b * std::log1p(-x) - log_beta;
  if (x < (a + 1.0) / (a + b + 2.0)) {
    return log_front + std::log(BetaContinuedFraction(a, b, x) / a);
  }
  return std::log1p(-std::exp(log_front) * BetaContinuedFraction(b, a, 1.0 - x) / b);
}

struct BetaArm {
  double a, b, log_beta;
};

}  // namespace

double RegularizedIncompleteBeta(double a, double b, double x) {
  return std::exp(LogIncompleteBeta(a, b, LogBeta(a, b), x));
}

double ProbabilityOfMaxBeta(std::span<const double> a, std::span<const double> b, int k) {
  const int n = static_cast<int>(a.size());
  if (n == 1) return 1.0;
  const double ak = a[k];
  const double bk = b[k];
  const double log_beta_k = LogBeta(ak, bk);
  // Arm k's sample lies within 15 sd of its mean except with probability < 1e-7 (Beta tails
  // with a, b >= 1 are no heavier than exponential).
  const double mean = ak / (ak + bk);
  const double sd = std::sqrt(ak * bk / ((ak + bk) * (ak + bk) * (ak + bk + 1.0)));
  const double lo = std::max(0.0, mean - 15.0 * sd);
  const double hi = std::min(1.0, mean + 15.0 * sd);

  // Arms whose CDF is 1 to double precision over [lo, hi] drop out (CDFs are monotone).
  thread_local std::vector<BetaArm> active;
  active.clear();
  for (int j = 0; j < n; ++j) {
    if (j == k) continue;
    const double log_beta = LogBeta(a[j], b[j]);
    if (LogIncompleteBeta(a[j], b[j], log_beta, lo) > -1e-16) continue;
    active.push_back({a[j], b[j], log_beta});
  }
  auto integrand = [&](double x) {
    double log_f = (ak - 1.0) * std::log(x) + (bk - 1.0) * std::log1p(-x) - log_beta_k;
    for (const BetaArm& arm : active) {
      log_f += LogIncompleteBeta(arm.a, arm.b, arm.log_beta, x);
      if (log_f < -745.0) return 0.0;  // exp underflows; the remaining factors are <= 1
    }
    return std::exp(log_f);
  };
  // The Beta integrand is smooth on the scale of [lo, hi]: 4 panels, refined where needed.
  const double p = IntegrateAdaptive(integrand, lo, hi, 4, 1e-8);
  return std::clamp(p, 0.0, 1.0);
}

}  // namespace internal

void BetaTsPolicy::BetaParams(const Posterior& p, double* a, double* b) const {
  const double n = std::max(p.weight_sum(), 0.0);
  const double s = std::clamp(p.reward_sum(), 0.0, n);
  const double n0 = config_.optimistic_count;
  const double v0 = std::clamp(config_.optimistic_value, 0.0, 1.0);
  *a = 1.0 + s + n0 * v0;
  *b = 1.0 + (n - s) + n0 * (1.0 - v0);
}

void BetaTsPolicy::ScoreAndPick(const Candidates& candidates, Rng& rng, Decision* out) const {
  const int n = candidates.size();
  out->ranking.resize(n);
  for (int k = 0; k < n; ++k) {
    double a, b;
    BetaParams(*candidates.posteriors[k], &a, &b);
    const double mean = a / (a + b);
    const double sd = std::sqrt(a * b / ((a + b) * (a + b) * (a + b + 1.0)));
    out->ranking[k] = ArmScore{k, mean, sd, rng.Beta(a, b)};
  }
  out->chosen = internal::ArgmaxUniformTies(out->ranking, rng);
}

double BetaTsPolicy::BaseProbability(const Candidates& candidates, std::span<const ArmScore> scored,
                                     int k) const {
  thread_local std::vector<double> as;
  thread_local std::vector<double> bs;
  as.resize(scored.size());
  bs.resize(scored.size());
  for (size_t j = 0; j < scored.size(); ++j) BetaParams(*candidates.posteriors[j], &as[j], &bs[j]);
  return internal::ProbabilityOfMaxBeta(as, bs, k);
}

std::unique_ptr<Policy> MakeBetaTs(const PolicyConfig& config) {
  return std::make_unique<BetaTsPolicy>(config);
}

}  // namespace bandit
