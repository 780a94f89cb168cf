#include "bandit/incomplete_gamma.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace bandit {
namespace {

constexpr double kEps = 1e-16;
constexpr double kTiny = 1e-300;   // keeps the Lentz recurrences off zero
constexpr int kMaxTerms = 100000;  // series/fraction need ~sqrt(a) terms; a <= 1e6 is ~1e3

// log of x^a e^-x / Gamma(a), the common prefactor.
double LogPrefactor(double a, double x) { return a * std::log(x) - x - std::lgamma(a); }

// P by the series sum_k x^k / (a (a+1) ... (a+k)); converges fast for x < a + 1.
double SeriesP(double a, double x) {
  double ap = a;
  double term = 1.0 / a;
  double sum = term;
  for (int k = 0; k < kMaxTerms; ++k) {
    ap += 1.0;
    term *= x / ap;
    sum += term;
    if (std::abs(term) < std::abs(sum) * kEps) break;
  }
  return sum * std::exp(LogPrefactor(a, x));
}

// Q by the continued fraction 1/(x+1-a- 1(1-a)/(x+3-a- 2(2-a)/(x+5-a- ...))), modified Lentz;
// converges fast for x >= a + 1.
double ContinuedFractionQ(double a, double x) {
  double b = x + 1.0 - a;
  double c = 1.0 / kTiny;
  double d = 1.0 / b;
  double h = d;
  for (int i = 1; i < kMaxTerms; ++i) {
    const double an = -i * (i - a);
    b += 2.0;
    d = an * d + b;
    if (std::abs(d) < kTiny) d = kTiny;
    c = b + an / c;
    if (std::abs(c) < kTiny) c = kTiny;
    d = 1.0 / d;
    const double del = d * c;
    h *= del;
    if (std::abs(del - 1.0) < kEps) break;
  }
  return std::exp(LogPrefactor(a, x)) * h;
}

// Normal quantile, Abramowitz & Stegun 26.2.22 (|error| < 3e-3): only a starting point.
double RoughNormalQuantile(double p) {
  const double pp = p < 0.5 ? p : 1.0 - p;
  const double t = std::sqrt(-2.0 * std::log(pp));
  const double upper = t - (2.30753 + 0.27061 * t) / (1.0 + t * (0.99229 + 0.04481 * t));
  return p < 0.5 ? -upper : upper;
}

// Starting point of Numerical Recipes' invgammp: Wilson-Hilferty for a > 1, the small-x / large-x
// asymptotes otherwise.
double InitialGuess(double a, double p) {
  if (a > 1.0) {
    const double z = RoughNormalQuantile(p);
    const double c = 1.0 - 1.0 / (9.0 * a) + z / (3.0 * std::sqrt(a));
    return std::max(1e-3, a * c * c * c);
  }
  const double t = 1.0 - a * (0.253 + a * 0.12);
  if (p < t) return std::pow(p / t, 1.0 / a);
  return 1.0 - std::log(1.0 - (p - t) / (1.0 - t));
}

}  // namespace

double RegularizedGammaP(double a, double x) {
  if (x <= 0.0) return 0.0;
  if (x < a + 1.0) return SeriesP(a, x);
  return 1.0 - ContinuedFractionQ(a, x);
}

double RegularizedGammaQ(double a, double x) {
  if (x <= 0.0) return 1.0;
  if (x < a + 1.0) return 1.0 - SeriesP(a, x);
  return ContinuedFractionQ(a, x);
}

double InverseRegularizedGammaP(double a, double p) {
  if (p <= 0.0) return 0.0;
  if (p >= 1.0) return std::numeric_limits<double>::infinity();
  // g is increasing in x with g(root) = 0 and g' = the Gamma(a) density. In the upper half it
  // is written through Q so that 1 - p is not rounded away.
  const bool upper = p > 0.5;
  const auto g = [&](double x) {
    return upper ? (1.0 - p) - RegularizedGammaQ(a, x) : RegularizedGammaP(a, x) - p;
  };
  const double lgamma_a = std::lgamma(a);
  double lo = 0.0;                                      // g(lo) < 0
  double hi = std::numeric_limits<double>::infinity();  // g(hi) >= 0
  double x = InitialGuess(a, p);
  for (int iter = 0; iter < 400; ++iter) {
    const double gx = g(x);
    if (gx == 0.0) return x;
    if (gx < 0.0) {
      lo = x;
    } else {
      hi = x;
    }
    const double density = std::exp((a - 1.0) * std::log(x) - x - lgamma_a);
    double next = x - gx / density;
    if (!(density > 0.0) || !std::isfinite(next) || !(next > lo && next < hi)) {
      // Newton left the bracket: bisect it (geometrically when it spans decades, since a
      // quantile of a small shape can be many decades below 1), or grow it while unbounded.
      if (!std::isfinite(hi)) {
        next = 2.0 * x;
      } else if (lo == 0.0) {
        next = hi / 8.0;
      } else if (hi > 4.0 * lo) {
        next = std::sqrt(lo * hi);
      } else {
        next = 0.5 * (lo + hi);
      }
    }
    if (std::abs(next - x) <= 1e-15 * next || (std::isfinite(hi) && hi - lo <= 1e-15 * hi)) {
      return next;
    }
    x = next;
  }
  return x;
}

}  // namespace bandit
