// The regularized incomplete gamma functions and the gamma quantile, for the Fay-Feuer interval
// of off_policy.h (and anything else needing chi-square or exact Poisson limits).
//
//   P(a, x) = (1 / Gamma(a)) int_0^x t^(a-1) e^-t dt,   Q(a, x) = 1 - P(a, x).
//
// P is the CDF of a Gamma(shape a, scale 1) variable; with scale s, CDF(x) = P(a, x / s), so
// the p-quantile is s * InverseRegularizedGammaP(a, p). Chi-square with k degrees of freedom is
// Gamma(k / 2, 2); the exact (Garwood) Poisson limits for x observed events are
// [P^-1(a = x, alpha / 2), P^-1(a = x + 1, 1 - alpha / 2)].
//
// Evaluation as in Numerical Recipes (3rd ed., 6.2): the power series for x < a + 1 and the
// modified Lentz continued fraction for Q otherwise. Relative accuracy ~5e-14 for a up to ~100,
// degrading as ~1e-16 a ln a beyond (rounding of the prefactor's exponent; ~2e-10 at a = 1e5).
// The off-policy gamma shapes are at most ~the number of clicks.
// Pure functions, thread-safe.
#ifndef BANDIT_INCOMPLETE_GAMMA_H_
#define BANDIT_INCOMPLETE_GAMMA_H_

namespace bandit {

// REQUIRES: a > 0, x >= 0, both finite. P(a, 0) = 0.
double RegularizedGammaP(double a, double x);
// 1 - P(a, x), computed directly (no cancellation in the upper tail).
double RegularizedGammaQ(double a, double x);

// The x >= 0 with P(a, x) = p. REQUIRES: a > 0 finite, p in [0, 1]. Returns 0 for p = 0 and
// +infinity for p = 1. Safeguarded Newton on a bracket that shrinks every step (bisection when a
// Newton step leaves the bracket), solving on Q when p > 1/2 so upper quantiles keep full
// relative accuracy; converges to ~1e-13 relative in a few iterations from the Wilson-Hilferty
// start, at most ~100 bisections in the worst case.
double InverseRegularizedGammaP(double a, double p);

}  // namespace bandit

#endif  // BANDIT_INCOMPLETE_GAMMA_H_
