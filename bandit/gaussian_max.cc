#include "bandit/gaussian_max.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

namespace bandit {
namespace {

constexpr double kInvSqrt2 = 0.70710678118654752440;
constexpr double kLogSqrt2Pi = 0.91893853320467274178;
constexpr double kInvSqrt2Pi = 0.39894228040143267794;
// Integration half-width in units of sd_k: the normal mass beyond 8.5 sd is 1e-17.
constexpr double kHalfWidth = 8.5;
// Above m_j + 8.3 sd_j arm j's CDF is 1 - 5e-17, i.e. 1 to double precision.
constexpr double kNegligibleZ = 8.3;
// Where prod_j Phi_j < e^-30 the integrand is < 4e-14 (< 1e-12 over the window): cut off.
constexpr double kNegligibleLog = -30.0;
// The running products are floored here so that they never become subnormal (slow on x86);
// the integral changes by < 1e-199.
constexpr double kProductFloor = 1e-200;

// log Phi(z), accurate in both tails; used only on the O(K) point-mass path.
double LogNormalCdf(double z) {
  if (z < -38.0) {
    // Mills ratio: Phi(z) ~ phi(z) / -z * (1 - 1/z^2 + 3/z^4).
    const double z2 = z * z;
    return -0.5 * z2 - kLogSqrt2Pi - std::log(-z) + std::log1p(-1.0 / z2 + 3.0 / (z2 * z2));
  }
  if (z < 0.0) return std::log(0.5 * std::erfc(-z * kInvSqrt2));
  return std::log1p(-0.5 * std::erfc(z * kInvSqrt2));
}

// exp(y) for y in [-708, 0], branch-free so that loops calling it vectorise: y = n ln2 + r with
// |r| <= ln2 / 2, degree-9 Taylor polynomial for e^r (truncation < 1e-11 relative), 2^n put
// into the exponent field directly. std::fma: the build is ISO C++, where GCC does not contract.
inline double ExpNonPositive(double y) {
  constexpr double kLog2e = 1.4426950408889634074;
  constexpr double kLn2Hi = 6.93147180369123816490e-01;
  constexpr double kLn2Lo = 1.90821492927058770002e-10;
  constexpr double kShift = 0x1.8p52;  // adding it rounds to an integer in the low mantissa bits
  const double shifted = std::fma(y, kLog2e, kShift);
  const double n = shifted - kShift;
  const double r = std::fma(-n, kLn2Lo, std::fma(-n, kLn2Hi, y));
  double p = 1.0 / 362880.0;
  p = std::fma(p, r, 1.0 / 40320.0);
  p = std::fma(p, r, 1.0 / 5040.0);
  p = std::fma(p, r, 1.0 / 720.0);
  p = std::fma(p, r, 1.0 / 120.0);
  p = std::fma(p, r, 1.0 / 24.0);
  p = std::fma(p, r, 1.0 / 6.0);
  p = std::fma(p, r, 0.5);
  p = std::fma(p, r, 1.0);
  p = std::fma(p, r, 1.0);
  const uint64_t n_bits = std::bit_cast<uint64_t>(shifted) - std::bit_cast<uint64_t>(kShift);
  return std::bit_cast<double>(std::bit_cast<uint64_t>(p) + (n_bits << 52));
}

// Selections done on the bit patterns: with the default -ftrapping-math GCC does not
// if-convert floating-point comparisons (they may trap on NaN), and the loops calling these
// would not vectorise. For non-negative doubles the bit patterns order like the values.
inline double MinNonNegative(double a, double b) {
  const int64_t ia = std::bit_cast<int64_t>(a), ib = std::bit_cast<int64_t>(b);
  return std::bit_cast<double>(ia < ib ? ia : ib);
}
inline double MaxNonNegative(double a, double b) {
  const int64_t ia = std::bit_cast<int64_t>(a), ib = std::bit_cast<int64_t>(b);
  return std::bit_cast<double>(ia > ib ? ia : ib);
}
// negative_if if u's sign bit is set, else otherwise; both operands are used unconditionally
// (masks) so that the compiler cannot sink either into a branch.
inline double SelectBySign(double u, double negative_if, double otherwise) {
  const int64_t mask = std::bit_cast<int64_t>(u) >> 63;  // all ones iff u's sign bit is set
  return std::bit_cast<double>((std::bit_cast<int64_t>(negative_if) & mask) |
                               (std::bit_cast<int64_t>(otherwise) & ~mask));
}

// Phi(u), branch-free, relative error < 1e-8 wherever Phi(u) > 1e-45 (values below that are
// returned as ~1e-45, harmless in a product that is then negligible). erfc(x) =
// t exp(-x^2 + P(t)) with t = 2 / (2 + x): the form of Numerical Recipes' erfcc (1.2e-7 with
// degree 9) with a degree-10 Chebyshev fit of P on x in [0, 10] (fitted with mpmath; max
// relative error 9.6e-9, checked in double precision). Phi(u) = erfc(-u / sqrt2) / 2.
inline double NormalCdf(double u) {
  const double x = MinNonNegative(std::abs(u) * kInvSqrt2, 10.0);
  const double t = 2.0 / (2.0 + x);
  double p = -0.15300614389974088;
  p = std::fma(p, t, 1.0375311481816858);
  p = std::fma(p, t, -2.95765260643301);
  p = std::fma(p, t, 4.492053044897636);
  p = std::fma(p, t, -3.7949106144003806);
  p = std::fma(p, t, 1.8217874330978103);
  p = std::fma(p, t, -0.7776201032784924);
  p = std::fma(p, t, 0.24408712443190578);
  p = std::fma(p, t, 0.35131843818047864);
  p = std::fma(p, t, 1.0019976466015355);
  p = std::fma(p, t, -1.2655853674043773);
  const double tail = 0.5 * t * ExpNonPositive(std::fma(-x, x, p));  // Phi(-|u|)
  return SelectBySign(u, tail, 1.0 - tail);
}

// 8-point Gauss-Legendre rule on [-1, 1]; exact for polynomials of degree <= 15.
constexpr double kGaussNodes[8] = {
    -0.96028985649753623168, -0.79666647741362673959, -0.52553240991632898582,
    -0.18343464249564980494, 0.18343464249564980494,  0.52553240991632898582,
    0.79666647741362673959,  0.96028985649753623168};
constexpr double kGaussWeights[8] = {
    0.10122853629037625915, 0.22238103445337447054, 0.31370664587788728734,
    0.36268378337836198297, 0.36268378337836198297, 0.31370664587788728734,
    0.22238103445337447054, 0.10122853629037625915};
constexpr int kNodesPerPanel = 8;

// Panel width in z (units of sd_k) where only arm k's density and arms at least as wide
// vary: GL-8 integrates phi over a width-4 panel to 1e-7 of its mass.
constexpr double kBulkWidth = 4.0;
// A panel may span this many sds of the narrowest arm varying on it (GL-8 error per panel
// < 3e-8 sd_j, see the test), divided by sqrt(1 + 2 ln n) for n such arms: the product of n
// CDFs of one width steps faster, like the CDF of their maximum (sd ~ sd_j / sqrt(2 ln n)).
constexpr double kSdsPerPanel = 4.0;
constexpr int kMaxPanels = 64;
constexpr int kMaxNodes = kMaxPanels * kNodesPerPanel;
// Width classes of the other arms: sd_j / sd_k in [2^e, 2^(e+1)), e in [kMinExp, kMaxExp]
// (clamped). Arms narrower than 2^-40 sd_k are treated as 2^-40 wide: their CDF steps within
// 17 * 2^-40 of the lower limit, where the integrand is bounded by phi, so the error is < 1e-11.
constexpr int kMinExp = -40;
constexpr int kMaxExp = 3;
constexpr int kClasses = kMaxExp - kMinExp + 1;

// Arm j's CDF at s = m_k + sd_k z is Phi(offset + slope * z); it is 1 for z >= end.
struct ActiveArm {
  double offset;
  double slope;
  double end;
  double sd_ratio;  // sd_j / sd_k
};

// product[i] *= prod_j Phi_j(nodes[i]) over the active arms, nodes ascending. Arm-major: each
// arm touches the prefix of nodes below its end, in a loop GCC vectorises.
void MultiplyCdfs(std::span<const ActiveArm> arms, const double* nodes, int node_count,
                  double* product) {
  for (const ActiveArm& a : arms) {
    // Most arms are still varying at the top node; the others end at a prefix.
    const int count =
        a.end > nodes[node_count - 1]
            ? node_count
            : static_cast<int>(std::lower_bound(nodes, nodes + node_count, a.end) - nodes);
    const double offset = a.offset;
    const double slope = a.slope;
    for (int i = 0; i < count; ++i) {
      product[i] =
          MaxNonNegative(product[i] * NormalCdf(std::fma(slope, nodes[i], offset)), kProductFloor);
    }
  }
}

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
  // Lower limit: the largest of m_k - 8.5 sd_k, the largest point mass and each other arm's
  // m_j - 8.5 sd_j (below it that arm's CDF, and so the integrand, is < 1e-17).
  double s_lo = std::max(mk - kHalfWidth * sk, point_max);
  for (int j = 0; j < n; ++j) {
    if (j != k && sds[j] > 0.0) s_lo = std::max(s_lo, means[j] - kHalfWidth * sds[j]);
  }
  double z_lo = (s_lo - mk) / sk;
  const double z_hi = kHalfWidth;
  if (z_lo >= z_hi) return 0.0;

  // Arms whose CDF is 1 over the whole window drop out. The buffer is thread-local so that a
  // warmed-up call does not allocate.
  thread_local std::vector<ActiveArm> active;
  active.clear();
  const double inv_sk = 1.0 / sk;
  for (int j = 0; j < n; ++j) {
    if (j == k || sds[j] <= 0.0) continue;
    const double end = (means[j] + kNegligibleZ * sds[j] - mk) * inv_sk;
    if (end <= z_lo) continue;
    const double inv_sj = 1.0 / sds[j];
    active.push_back({(mk - means[j]) * inv_sj, sk * inv_sj, end, sds[j] * inv_sk});
  }
  if (active.empty()) {
    // Only the normal tail above z_lo remains; the 8.5 sd upper cut is irrelevant here.
    return 0.5 * std::erfc(z_lo * kInvSqrt2);
  }

  // Raise the lower limit to the last of 16 probe points where the product of the CDFs is
  // below e^-30 (it increases with z): for many arms most of the window lies below it.
  {
    constexpr int kProbes = 16;
    alignas(64) double probes[kProbes];
    alignas(64) double product[kProbes];
    for (int i = 0; i < kProbes; ++i) {
      probes[i] = z_lo + (z_hi - z_lo) * (i + 1) / kProbes;
      product[i] = 1.0;
    }
    MultiplyCdfs(active, probes, kProbes, product);
    const double negligible = std::exp(kNegligibleLog);
    if (product[kProbes - 1] < negligible) return 0.0;
    for (int i = kProbes - 2; i >= 0; --i) {
      if (product[i] < negligible) {
        z_lo = probes[i];
        break;
      }
    }
  }

  // Panel widths. Arm j varies only on [z_lo, end_j] (its CDF is ~0 below the window, which
  // starts above m_j - 8.5 sd_j) and needs panels of a few sd_j there; group arms in width
  // classes by the binary exponent of sd_j / sd_k.
  int class_count[kClasses] = {};
  double class_end[kClasses];
  std::fill(class_end, class_end + kClasses, -std::numeric_limits<double>::infinity());
  for (const ActiveArm& a : active) {
    if (a.end <= z_lo) continue;
    // floor(log2(sd_j / sd_k)) from the exponent field (the ratio is a normal double).
    const int e = std::clamp(
        static_cast<int>((std::bit_cast<uint64_t>(a.sd_ratio) >> 52) & 0x7ff) - 1023, kMinExp,
        kMaxExp);
    ++class_count[e - kMinExp];
    class_end[e - kMinExp] = std::max(class_end[e - kMinExp], a.end);
  }
  struct Zone {
    double end;
    double width;
  };
  Zone zones[kClasses];
  int zone_count = 0;
  for (int c = 0; c < kClasses; ++c) {
    if (class_count[c] == 0) continue;
    const double sd = std::ldexp(1.0, c + kMinExp);
    const double width =
        std::min(kBulkWidth, kSdsPerPanel * sd / std::sqrt(1.0 + 2.0 * std::log(class_count[c])));
    zones[zone_count++] = {class_end[c], width};
  }
  // Panels from z_lo up: each as wide as the finest zone still open at its left end allows
  // (zones only close as z grows, so the bound holds over the whole panel). Outside
  // |z| < kFineZ only arm k's density matters: the integrand lies in [0, phi(z)] there, so even
  // an unresolved step costs at most the normal mass beyond 5 sd, 2.9e-7 per side. If the zones
  // need more than kMaxPanels panels, all widths grow until they fit (accuracy degrades
  // gracefully; not reached in the tests).
  constexpr double kFineZ = 5.0;
  double breaks[kMaxPanels + 1];
  int panels = 0;
  for (double scale = 1.0;; scale *= 1.5) {
    panels = 0;
    double z = z_lo;
    breaks[0] = z;
    while (z < z_hi && panels < kMaxPanels) {
      double width = kBulkWidth;
      double limit = z_hi;
      if (z < -kFineZ) {
        limit = -kFineZ;
      } else if (z < kFineZ) {
        for (int i = 0; i < zone_count; ++i) {
          if (zones[i].end > z) width = std::min(width, zones[i].width * scale);
        }
      }
      // Do not leave a sliver below the limit.
      z = z + 1.25 * width >= limit ? limit : z + width;
      breaks[++panels] = z;
    }
    if (z >= z_hi) break;
  }

  // Nodes (ascending), weights including phi(z), and the running products.
  alignas(64) double nodes[kMaxNodes];
  alignas(64) double weights[kMaxNodes];
  alignas(64) double product[kMaxNodes];
  int node_count = 0;
  for (int p = 0; p < panels; ++p) {
    const double c = 0.5 * (breaks[p] + breaks[p + 1]);
    const double h = 0.5 * (breaks[p + 1] - breaks[p]);
    for (int i = 0; i < kNodesPerPanel; ++i) {
      const double z = c + h * kGaussNodes[i];
      nodes[node_count] = z;
      weights[node_count] = h * kGaussWeights[i] * kInvSqrt2Pi * std::exp(-0.5 * z * z);
      product[node_count] = 1.0;
      ++node_count;
    }
  }

  MultiplyCdfs(active, nodes, node_count, product);
  double p = 0.0;
  for (int i = 0; i < node_count; ++i) p += weights[i] * product[i];
  return std::clamp(p, 0.0, 1.0);
}

}  // namespace bandit
