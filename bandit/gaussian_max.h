// Probability that one of several independent Gaussians is the largest:
//
//   P_k = integral phi_k(s) prod_{j != k} Phi_j(s) ds
//
// the propensity of linear Thompson sampling when each arm's sampled score is an independent
// 1-D Gaussian N(mean_j, sd_j^2). Computed by composite Gauss-Legendre quadrature over
// mean_k +- 8.5 sd_k (clipped below where the product is < 1e-16), in log space, skipping the
// arms whose CDF is 1 to double precision over the whole interval. Absolute error < 1e-6 for
// K <= 10,000 (tested against Monte Carlo and closed forms). Cost O(K * 96) per probability.
// A zero sd is a point mass (ties between point masses share the probability equally).
//
// Threading: pure function, allocation-free.
#ifndef BANDIT_GAUSSIAN_MAX_H_
#define BANDIT_GAUSSIAN_MAX_H_

#include <span>

namespace bandit {

// REQUIRES: means.size() == sds.size() >= 1, 0 <= k < size, sds >= 0, all finite.
double ProbabilityOfMax(std::span<const double> means, std::span<const double> sds, int k);

}  // namespace bandit

#endif  // BANDIT_GAUSSIAN_MAX_H_
