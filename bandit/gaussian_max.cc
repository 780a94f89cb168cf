#include "bandit/gaussian_max.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "bandit/quadrature.h"

namespace bandit {
namespace {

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

}  // namespace

double ProbabilityOfMax(std::span<const double> means, std::span<const double> sds, int k) {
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

}  // namespace bandit
