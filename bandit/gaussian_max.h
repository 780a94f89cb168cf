// Probability that one of several independent Gaussians is the largest:
//
//   P_k = integral phi_k(s) F(s) ds,   F = prod_{j != k} Phi_j,
//
// the propensity of linear Thompson sampling when each arm's sampled score is an independent
// 1-D Gaussian N(mean_j, sd_j^2). A zero sd is a point mass (ties between point masses share
// the probability equally; closed form).
//
// ProbabilityOfMax (one k; what Choose logs). In z = (s - m_k) / sd_k, over m_k +- 8.5 sd_k
// and above every other arm's m_j - 8.5 sd_j; arms whose CDF is 1 there drop out. 8 probes of F
// shrink the window: from below to where log F <= -30 (log F is concave, so the chord of two
// probes bounds it from above), from above to where (1 - F(z)) Phi(-z) <= 1e-9, which bounds the
// change from taking F = 1 beyond (that tail is then the closed form Phi(-z)). On the window F
// comes from a Chebyshev interpolant of log F at m ~ 3.2 (window / narrowest sd) + 6 points
// (log F is smooth on the scale of the arms' sds, however steeply F steps), accepted when the
// last four coefficients sum to <= 1e-6; otherwise each quadrature node is evaluated. The
// integral is a composite 8-point Gauss-Legendre rule, panels <= 4 sds of the narrowest arm
// varying there / sqrt(1 + 2 ln n) for n such arms, <= 3 sd_k.
//
// Accuracy of ProbabilityOfMax, absolute, against the exact integral:
//  - window cuts: < 1e-9 (+ e^-30 below);
//  - quadrature: max 4.6e-7 found against the adaptive reference over the test's families
//    (K up to 1000, sds over 8 decades, point masses); small-K families with equal sds are the
//    worst (3-sd panels);
//  - CDF factors: with AVX2 the normal tails are computed in single precision, relative error
//    eps(u) < 4e-7 + 3e-7 u^2/2 (|u| <= 8.5 at every node; measured). Because
//    ln(1/Phi(u)) >= u^2/2 + ln 2 for u <= 0, and for u > 0 the error of 1 - tail is
//    eps(u) tail, the relative error of F is <= L (9e-7 + 6e-7 ln n) + 2.2e-7 with L = ln(1/F),
//    and F L <= 1/e bounds the integral's error by 3.3e-7 + 2.2e-7 ln n + 2.2e-7 P_k:
//    < 2.1e-6 for n = 1000 (without AVX2: a double-precision erfc, < 1e-8 relative);
//  - interpolation (when accepted): the coefficient test is an a-posteriori estimate (of the
//    truncation and of the float samples' rounding noise, which spreads over every
//    coefficient), ~1e-6 relative in F, i.e. <= ~1e-6 P_k.
// So the contract is absolute error < 1e-5 (the requirement is 1e-4); found against the
// reference: max 4.6e-7 absolute, and relative (beyond the reference's own 2e-9) < 1.2e-7
// for K = 20..1000 on the test's families.
// Cost O(K * points): 8 probes + ~24 interpolation points per arm, 30-60 when the
// interpolant is refused; ~70 ns per arm at K = 100 (7 us).
//
// ProbabilitiesOfMax (all K at once, for replay and Probabilities): see below; it keeps the
// double-precision CDF.
//
// Threading: pure functions; allocation-free once a thread has seen its largest K
// (thread-local buffers; the Chebyshev tables are built once, on first use).
#ifndef BANDIT_GAUSSIAN_MAX_H_
#define BANDIT_GAUSSIAN_MAX_H_

#include <span>

namespace bandit {

// REQUIRES: means.size() == sds.size() >= 1, 0 <= k < size, sds >= 0, all finite.
double ProbabilityOfMax(std::span<const double> means, std::span<const double> sds, int k);

// All K probabilities at once: out[k] = ProbabilityOfMax(means, sds, k) within 1e-5 (max
// 1.4e-8 found against the adaptive reference on the families of the test, where the per-arm
// rule's is 4.6e-7), in O(K * nodes) instead of O(K^2 * nodes). One composite Gauss-Legendre
// grid covers the union of the arms' windows, its panels as narrow as the narrowest arm (width
// class) still varying there; F(s) = prod_j Phi_j(s) is formed once per node and
// P_k = sum_nodes w phi_k F / Phi_k (Phi_k >= Phi(-8.5) at every node, so the division is
// safe). Point masses use the closed form. The result is renormalised when its sum is within
// 1e-6 of 1; otherwise (a grid that could not resolve the configuration) it falls back to
// ProbabilityOfMax per arm. Threading: as ProbabilityOfMax (thread-local buffers).
// REQUIRES: means.size() == sds.size() == out.size() >= 1, sds >= 0, all finite.
void ProbabilitiesOfMax(std::span<const double> means, std::span<const double> sds,
                        std::span<double> out);

}  // namespace bandit

#endif  // BANDIT_GAUSSIAN_MAX_H_
