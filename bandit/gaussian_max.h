// Probability that one of several independent Gaussians is the largest:
//
//   P_k = integral phi_k(s) prod_{j != k} Phi_j(s) ds
//
// the propensity of linear Thompson sampling when each arm's sampled score is an independent
// 1-D Gaussian N(mean_j, sd_j^2). Computed by a fixed (non-adaptive) composite 8-point
// Gauss-Legendre rule over mean_k +- 8.5 sd_k, raised from below to where the product of the
// CDFs reaches e^-30; panels are a few sds of the narrowest arm still varying (narrower for
// many arms of one width, whose product steps faster), coarse beyond 5 sd_k. Arms whose CDF is
// 1 over the window are skipped; the CDFs use a vectorised erfc with relative error < 1e-8.
// Absolute error < 1e-5 (max 1.4e-6 found against the adaptive reference over random
// configurations up to K = 1000, widths over 8 decades, point masses; the requirement is 1e-4).
// Cost O(K * nodes), nodes <= 512 and ~60-80 typically: ~0.3 us per arm.
// A zero sd is a point mass (ties between point masses share the probability equally).
//
// Threading: pure function; allocation-free once a thread has seen its largest K (a
// thread-local buffer of the active arms).
#ifndef BANDIT_GAUSSIAN_MAX_H_
#define BANDIT_GAUSSIAN_MAX_H_

#include <span>

namespace bandit {

// REQUIRES: means.size() == sds.size() >= 1, 0 <= k < size, sds >= 0, all finite.
double ProbabilityOfMax(std::span<const double> means, std::span<const double> sds, int k);

// All K probabilities at once: out[k] = ProbabilityOfMax(means, sds, k) within 1e-5 (max
// 1.4e-8 found against the adaptive reference on the families of the test, where the per-arm
// rule's is 1.4e-6), in O(K * nodes) instead of O(K^2 * nodes). One composite Gauss-Legendre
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
