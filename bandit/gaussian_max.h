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

}  // namespace bandit

#endif  // BANDIT_GAUSSIAN_MAX_H_
