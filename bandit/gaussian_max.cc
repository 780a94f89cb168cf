#include "bandit/gaussian_max.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <limits>
#include <vector>

#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#define BANDIT_GAUSSIAN_MAX_AVX2 1
#endif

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
// Above the upper limit the product of the CDFs is taken as 1, at an error below this.
constexpr double kTopTolerance = 1e-9;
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
constexpr double kBulkWidth = 3.0;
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

#ifdef BANDIT_GAUSSIAN_MAX_AVX2
// The CDF factors of MultiplyCdfs, 8 at a time: the tail Phi(-|u|) in single precision (8
// lanes; the double-precision NormalCdf takes 4), the rest in double. NormalCdf's erfc form
// and Cephes' expf polynomial; x = |u| / sqrt2. Relative error < 4e-7 + 3e-7 u^2 / 2 (measured
// against std::erfc every 1e-5 over u in [0, 12.7]; the u^2 term is the float rounding of u
// and of x^2 in the exponent): gaussian_max.h derives what this costs the integral. Phi itself
// is formed in double (1 - tail for u > 0), so the rounding near 1 is double's.
inline __m256 FloatNormalTail(__m256 x) {
  const __m256 t = _mm256_div_ps(_mm256_set1_ps(2.0f), _mm256_add_ps(_mm256_set1_ps(2.0f), x));
  // NormalCdf's P(t) re-expanded about t = 5/8 (exactly, from its double coefficients):
  // |coefficient| * |t - 5/8|^i sums to <= 1.05 over t in [1/4, 1] (17.9 for the powers of t),
  // so the float rounding of Horner's scheme stays near one ulp of P.
  const __m256 s = _mm256_sub_ps(t, _mm256_set1_ps(0.625f));
  __m256 p = _mm256_set1_ps(-0.15300614389974088f);
  p = _mm256_fmadd_ps(p, s, _mm256_set1_ps(0.081242748808305315f));
  p = _mm256_fmadd_ps(p, s, _mm256_set1_ps(0.18889897885134002f));
  p = _mm256_fmadd_ps(p, s, _mm256_set1_ps(-0.18853008802517832f));
  p = _mm256_fmadd_ps(p, s, _mm256_set1_ps(-0.11685547358314209f));
  p = _mm256_fmadd_ps(p, s, _mm256_set1_ps(0.27360504547554054f));
  p = _mm256_fmadd_ps(p, s, _mm256_set1_ps(0.02487314903437431f));
  p = _mm256_fmadd_ps(p, s, _mm256_set1_ps(-0.40815055740895945f));
  p = _mm256_fmadd_ps(p, s, _mm256_set1_ps(0.039615654510769864f));
  p = _mm256_fmadd_ps(p, s, _mm256_set1_ps(1.3741671311533465f));
  p = _mm256_fmadd_ps(p, s, _mm256_set1_ps(-0.50143672933348349f));
  const __m256 arg = _mm256_fnmadd_ps(x, x, p);  // >= -81 - 1.3: 2^n stays a normal float
  // exp(arg) = 2^n e^r, |r| <= ln2 / 2, Cephes expf's polynomial (relative error ~1e-7).
  const __m256 n = _mm256_round_ps(_mm256_mul_ps(arg, _mm256_set1_ps(1.44269504088896341f)),
                                   _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m256 r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693359375f), arg);
  r = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.12194440e-4f), r);
  __m256 e = _mm256_set1_ps(1.9875691500e-4f);
  e = _mm256_fmadd_ps(e, r, _mm256_set1_ps(1.3981999507e-3f));
  e = _mm256_fmadd_ps(e, r, _mm256_set1_ps(8.3334519073e-3f));
  e = _mm256_fmadd_ps(e, r, _mm256_set1_ps(4.1665795894e-2f));
  e = _mm256_fmadd_ps(e, r, _mm256_set1_ps(1.6666665459e-1f));
  e = _mm256_fmadd_ps(e, r, _mm256_set1_ps(5.0000001201e-1f));
  e = _mm256_fmadd_ps(e, _mm256_mul_ps(r, r), _mm256_add_ps(r, _mm256_set1_ps(1.0f)));
  const __m256i scale = _mm256_slli_epi32(_mm256_cvtps_epi32(n), 23);
  e = _mm256_castsi256_ps(_mm256_add_epi32(_mm256_castps_si256(e), scale));
  return _mm256_mul_ps(_mm256_mul_ps(_mm256_set1_ps(0.5f), t), e);
}

// product[i..i+7] *= Phi(slope * nodes[i..i+7] + offset), lanes at or past `count` unchanged.
inline void MultiplyEightCdfs(const double* nodes, int i, int count, __m256d slope,
                              __m256d offset, double* product) {
  const __m256d u0 = _mm256_fmadd_pd(slope, _mm256_loadu_pd(nodes + i), offset);
  const __m256d u1 = _mm256_fmadd_pd(slope, _mm256_loadu_pd(nodes + i + 4), offset);
  const __m256 u = _mm256_set_m128(_mm256_cvtpd_ps(u1), _mm256_cvtpd_ps(u0));
  // |u| / sqrt2, clamped at 9 (Phi(-12.7) = 3e-37, still a normal float).
  const __m256 x = _mm256_min_ps(
      _mm256_mul_ps(_mm256_andnot_ps(_mm256_set1_ps(-0.0f), u), _mm256_set1_ps(0.70710678f)),
      _mm256_set1_ps(9.0f));
  const __m256 tail = FloatNormalTail(x);
  const __m256d one = _mm256_set1_pd(1.0);
  const __m256d t0 = _mm256_cvtps_pd(_mm256_castps256_ps128(tail));
  const __m256d t1 = _mm256_cvtps_pd(_mm256_extractf128_ps(tail, 1));
  // Phi = tail where u < 0 (sign bit set), 1 - tail elsewhere; 1 in the lanes past count.
  __m256d c0 = _mm256_blendv_pd(_mm256_sub_pd(one, t0), t0, u0);
  __m256d c1 = _mm256_blendv_pd(_mm256_sub_pd(one, t1), t1, u1);
  if (i + 8 > count) {
    const __m256d index = _mm256_add_pd(_mm256_set1_pd(static_cast<double>(i - count)),
                                        _mm256_setr_pd(0.0, 1.0, 2.0, 3.0));
    c0 = _mm256_blendv_pd(c0, one, _mm256_cmp_pd(index, _mm256_setzero_pd(), _CMP_GE_OQ));
    c1 = _mm256_blendv_pd(c1, one,
                          _mm256_cmp_pd(_mm256_add_pd(index, _mm256_set1_pd(4.0)),
                                        _mm256_setzero_pd(), _CMP_GE_OQ));
  }
  const __m256d floor = _mm256_set1_pd(kProductFloor);
  _mm256_storeu_pd(product + i,
                   _mm256_max_pd(_mm256_mul_pd(_mm256_loadu_pd(product + i), c0), floor));
  _mm256_storeu_pd(product + i + 4,
                   _mm256_max_pd(_mm256_mul_pd(_mm256_loadu_pd(product + i + 4), c1), floor));
}
#endif  // BANDIT_GAUSSIAN_MAX_AVX2

// product[i] *= prod_j Phi_j(nodes[i]) over the active arms, nodes ascending. Arm-major: each
// arm touches the prefix of nodes below its end. With AVX2 the arrays are read and written in
// whole blocks of 8 (kCdfBlock): both must hold node_count rounded up to 8, the nodes finite.
constexpr int kCdfBlock = 8;
constexpr int RoundUpToBlock(int n) { return (n + kCdfBlock - 1) / kCdfBlock * kCdfBlock; }

void MultiplyCdfs(std::span<const ActiveArm> arms, const double* nodes, int node_count,
                  double* product) {
  for (const ActiveArm& a : arms) {
    // Most arms are still varying at the top node; the others end at a prefix.
    const int count =
        a.end > nodes[node_count - 1]
            ? node_count
            : static_cast<int>(std::lower_bound(nodes, nodes + node_count, a.end) - nodes);
#ifdef BANDIT_GAUSSIAN_MAX_AVX2
    const __m256d slope = _mm256_set1_pd(a.slope), offset = _mm256_set1_pd(a.offset);
    for (int i = 0; i < count; i += kCdfBlock) {
      MultiplyEightCdfs(nodes, i, count, slope, offset, product);
    }
#else
    const double offset = a.offset;
    const double slope = a.slope;
    for (int i = 0; i < count; ++i) {
      product[i] =
          MaxNonNegative(product[i] * NormalCdf(std::fma(slope, nodes[i], offset)), kProductFloor);
    }
#endif
  }
}

// Chebyshev interpolation of log F, F(z) = prod_j Phi_j(z) over the active arms, on [a, b]:
// log F is a sum of log Phi_j, each analytic with its nearest singularities (the zeros of
// Phi, at u = 1.92 +- 2.82i) 2.82 sd_j from the real axis, so its Chebyshev coefficients fall
// geometrically at a rate set by (b - a) / sd_min, however steeply F itself (the exponential
// of a sum of many such terms) steps. m points cost m evaluations per arm, against the
// quadrature's 8 per panel whose width shrinks like sd_min / sqrt(2 ln n).
constexpr int kMinChebyshev = 12;
constexpr int kMaxChebyshev = 32;
// Accept the interpolant when the last four coefficients sum to at most this: log F is then
// accurate to about this absolute, F (and the integral) to about this relative.
constexpr double kLogTolerance = 1e-6;
// Above this (b - a) / sd_min the interpolant would need more than kMaxChebyshev points.
constexpr double kMaxChebyshevSpan = 9.5;

// For every m = 4i <= kMaxChebyshev: the points cos(pi (m - 1 - j + 1/2) / m), ascending in j,
// and the matrix taking log F at them to the Chebyshev coefficients,
// c_k = 2/m sum_j log F_j T_k(x_j) (c_0 halved: the series is sum_k c_k T_k).
struct ChebyshevTables {
  double points[kMaxChebyshev / 4 + 1][kMaxChebyshev];
  double to_coefficients[kMaxChebyshev / 4 + 1][kMaxChebyshev][kMaxChebyshev];  // [j][k]
};
const ChebyshevTables& GetChebyshevTables() {
  // Built on first use (thread-safe static initialisation), 74 KiB.
  static const ChebyshevTables* const tables = [] {
    auto* t = new ChebyshevTables{};
    constexpr double kPi = 3.14159265358979323846;
    for (int m = 4; m <= kMaxChebyshev; m += 4) {
      for (int j = 0; j < m; ++j) {
        const double theta = kPi * (m - 1 - j + 0.5) / m;
        t->points[m / 4][j] = std::cos(theta);
        for (int k = 0; k < m; ++k) {
          t->to_coefficients[m / 4][j][k] = (k == 0 ? 1.0 : 2.0) / m * std::cos(k * theta);
        }
      }
    }
    return t;
  }();
  return *tables;
}

// product[i] = F(nodes[i]) from the interpolant of log F on [a, b] (nodes within it, ascending)
// with m = 3.2 span + 6 points rounded up to a multiple of 4 (whole vectors), span =
// (b - a) / sd_min. Returns false, leaving product unspecified, when the span is too long or m
// would not save a panel's worth of evaluations over the node_count direct ones, when F
// underflows the floor at a point (log F is then not what was computed) or when the
// coefficients have not decayed to kLogTolerance.
bool InterpolateProduct(std::span<const ActiveArm> arms, double a, double b, double sd_min,
                        const double* nodes, int node_count, double* product) {
  const double span = (b - a) / sd_min;
  if (!(span <= kMaxChebyshevSpan)) return false;
  const int m = std::clamp(4 * static_cast<int>(std::ceil((3.2 * span + 6.0) / 4.0)),
                           kMinChebyshev, kMaxChebyshev);
  if (m > node_count - kNodesPerPanel) return false;
  const ChebyshevTables& tables = GetChebyshevTables();
  const double* x = tables.points[m / 4];
  const double mid = 0.5 * (a + b), half = 0.5 * (b - a);
  alignas(64) double z[kMaxChebyshev];
  alignas(64) double log_f[kMaxChebyshev];
  for (int j = 0; j < m; ++j) {
    z[j] = mid + half * x[j];
    log_f[j] = 1.0;
  }
  for (int j = m; j < RoundUpToBlock(m); ++j) {  // MultiplyCdfs reads whole blocks
    z[j] = b;
    log_f[j] = 1.0;
  }
  MultiplyCdfs(arms, z, m, log_f);
  for (int j = 0; j < m; ++j) {
    if (log_f[j] < 1e-190) return false;
    log_f[j] = std::log(log_f[j]);
  }
  // Point-major so that the inner loop runs over coefficients (vectorised, no reduction).
  alignas(64) double c[kMaxChebyshev] = {};
  for (int j = 0; j < m; ++j) {
    const double* row = tables.to_coefficients[m / 4][j];
    const double f = log_f[j];
    for (int k = 0; k < m; ++k) c[k] += row[k] * f;
  }
  const double tail =
      std::abs(c[m - 1]) + std::abs(c[m - 2]) + std::abs(c[m - 3]) + std::abs(c[m - 4]);
  if (!(tail <= kLogTolerance)) return false;
  // Clenshaw at every node at once (coefficient-major: the inner loop runs over nodes).
  alignas(64) double y[kMaxNodes], b1[kMaxNodes], b2[kMaxNodes];
  const double inv_half = 1.0 / half;
  for (int i = 0; i < node_count; ++i) {
    y[i] = 2.0 * (nodes[i] - mid) * inv_half;  // 2y: the recurrence's factor
    b1[i] = 0.0;
    b2[i] = 0.0;
  }
  for (int k = m - 1; k >= 1; --k) {
    const double ck = c[k];
    for (int i = 0; i < node_count; ++i) {
      const double b0 = std::fma(y[i], b1[i], ck - b2[i]);
      b2[i] = b1[i];
      b1[i] = b0;
    }
  }
  // log F <= 0; the interpolant's excursions above 0 are within the tolerance.
  for (int i = 0; i < node_count; ++i) {
    const double value = std::fma(0.5 * y[i], b1[i], c[0] - b2[i]);
    product[i] = ExpNonPositive(std::clamp(value, -700.0, 0.0));
  }
  return true;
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

  // 8 probes of F(z) = prod_{j != k} Phi_j(m_k + sd_k z) over the window shrink it from both
  // ends. log F is concave (a sum of log-concave Phi of affine arguments), so a chord of log F
  // lies below it between its points and above it outside them; F is nondecreasing.
  double z_top = z_hi;  // F is taken as 1 above z_top
  {
    constexpr int kProbes = 8;  // one block of MultiplyCdfs
    alignas(64) double probes[kProbes];
    alignas(64) double product[kProbes];
    for (int i = 0; i < kProbes; ++i) {
      probes[i] = z_lo + (z_hi - z_lo) * (i + 1) / kProbes;
      product[i] = 1.0;
    }
    MultiplyCdfs(active, probes, kProbes, product);
    const double negligible = std::exp(kNegligibleLog);
    if (product[kProbes - 1] < negligible) return 0.0;
    // Lower limit: below the first probe i with F >= e^-30, the chord of log F through probes
    // i and i + 1, extended, bounds log F from above; cut where that bound is -30 (or at probe
    // i - 1, where F itself is below e^-30). The integrand below is < phi_k e^-30.
    int first = 0;
    while (product[first] < negligible) ++first;
    if (first > 0) z_lo = probes[first - 1];
    if (first + 1 < kProbes) {
      const double log_f = std::log(product[first]);
      const double slope =
          (std::log(product[first + 1]) - log_f) / (probes[first + 1] - probes[first]);
      if (slope > 0.0) z_lo = std::max(z_lo, probes[first] - (log_f - kNegligibleLog) / slope);
    }
    // Upper limit: above z, replacing F by 1 changes the integral by
    //   int_z^inf phi (1 - F) <= (1 - F(z)) Phi(-z),
    // both factors decreasing. Find the first probe where this bound is <= kTopTolerance, then
    // bisect in the interval below it, where 1 - F(z) <= 1 - exp(chord of log F) (the chord
    // lies below log F there).
    auto bound = [](double one_minus_f, double z) {
      return one_minus_f * 0.5 * std::erfc(z * kInvSqrt2);
    };
    int top = first;
    while (top < kProbes - 1 && bound(1.0 - product[top], probes[top]) > kTopTolerance) ++top;
    if (top < kProbes - 1 || bound(1.0 - product[top], probes[top]) <= kTopTolerance) {
      z_top = probes[top];
      if (top > first) {
        const double z0 = probes[top - 1], z1 = probes[top];
        const double l0 = std::log(product[top - 1]), l1 = std::log(product[top]);
        double lo = z0, hi = z1;  // bound(hi) <= tolerance
        for (int step = 0; step < 6; ++step) {
          const double mid = 0.5 * (lo + hi);
          const double chord = l0 + (l1 - l0) * (mid - z0) / (z1 - z0);
          if (bound(-std::expm1(chord), mid) <= kTopTolerance) {
            hi = mid;
          } else {
            lo = mid;
          }
        }
        z_top = hi;
      }
    }
  }
  if (z_lo >= z_top) return 0.5 * std::erfc(z_top * kInvSqrt2);

  // Panel widths. Arm j varies only on [z_lo, end_j] (its CDF is ~0 below the window, which
  // starts above m_j - 8.5 sd_j) and needs panels of a few sd_j there; group arms in width
  // classes by the binary exponent of sd_j / sd_k.
  int class_count[kClasses] = {};
  double sd_min = std::numeric_limits<double>::infinity();  // of the arms varying, / sd_k
  double class_end[kClasses];
  double class_min[kClasses];  // the narrowest arm of the class (sd_j / sd_k)
  std::fill(class_end, class_end + kClasses, -std::numeric_limits<double>::infinity());
  std::fill(class_min, class_min + kClasses, std::numeric_limits<double>::infinity());
  for (const ActiveArm& a : active) {
    if (a.end <= z_lo) continue;
    // floor(log2(sd_j / sd_k)) from the exponent field (the ratio is a normal double).
    const int e = std::clamp(
        static_cast<int>((std::bit_cast<uint64_t>(a.sd_ratio) >> 52) & 0x7ff) - 1023, kMinExp,
        kMaxExp);
    ++class_count[e - kMinExp];
    class_end[e - kMinExp] = std::max(class_end[e - kMinExp], a.end);
    class_min[e - kMinExp] = std::min(class_min[e - kMinExp], a.sd_ratio);
    sd_min = std::min(sd_min, a.sd_ratio);
  }
  struct Zone {
    double end;
    double width;
  };
  Zone zones[kClasses];
  int zone_count = 0;
  for (int c = 0; c < kClasses; ++c) {
    if (class_count[c] == 0) continue;
    const double sd = std::max(class_min[c], std::ldexp(1.0, c + kMinExp));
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
    while (z < z_top && panels < kMaxPanels) {
      double width = kBulkWidth;
      double limit = z_top;
      if (z < -kFineZ) {
        limit = -kFineZ;
      } else if (z < kFineZ) {
        for (int i = 0; i < zone_count; ++i) {
          if (zones[i].end > z) width = std::min(width, zones[i].width * scale);
        }
      }
      // Do not leave a sliver below the limit, nor make a panel wider than `width`: a
      // remainder under 1.25 widths becomes one panel or two equal ones.
      const double rest = limit - z;
      z = rest <= width ? limit : (rest < 1.25 * width ? z + 0.5 * rest : z + width);
      breaks[++panels] = z;
    }
    if (z >= z_top) break;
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
      weights[node_count] = h * kGaussWeights[i] * kInvSqrt2Pi * ExpNonPositive(-0.5 * z * z);
      product[node_count] = 1.0;
      ++node_count;
    }
  }

  if (!InterpolateProduct(active, z_lo, z_top, sd_min, nodes, node_count, product)) {
    MultiplyCdfs(active, nodes, node_count, product);
  }
  double p = 0.5 * std::erfc(z_top * kInvSqrt2);  // phi's mass above z_top, where F = 1
  for (int i = 0; i < node_count; ++i) p += weights[i] * product[i];
  return std::clamp(p, 0.0, 1.0);
}


namespace {

// The union grid of ProbabilitiesOfMax may use more panels than one arm's window needs.
constexpr int kMaxUnionPanels = 256;
// Nodes up to mean_k + kUpperZ sd_k count for arm k: the normal mass beyond is 1e-21.
constexpr double kUpperZ = 9.5;
// Renormalise when the probabilities sum to within this of 1; a larger deficit means the grid
// did not resolve the configuration, and the per-arm function is used instead.
constexpr double kSumTolerance = 1e-6;

// A continuous arm on the union grid, in s-space: Phi_j(s) = Phi((s - mean) * inv_sd), 1 to
// double precision above `end`.
struct GridArm {
  double mean;
  double inv_sd;
  double sd;
  double end;
  int index;
};

inline double ArmZ(const GridArm& a, double s) { return (s - a.mean) * a.inv_sd; }

// Fills out[k] for the continuous arms (the caller zeroed out and set the point masses).
// s_lo >= every continuous arm's mean - 8.5 sd and >= the largest point mass.
void IntegrateContinuousArms(std::span<const double> means, std::span<const double> sds,
                             double s_lo, std::span<double> out) {
  const int n = static_cast<int>(means.size());
  thread_local std::vector<GridArm> arms;
  arms.clear();
  double s_hi = -std::numeric_limits<double>::infinity();
  for (int j = 0; j < n; ++j) {
    if (sds[j] <= 0.0) continue;
    const double end = means[j] + kNegligibleZ * sds[j];
    if (end <= s_lo) continue;  // Phi_j = 1 and phi_j ~ 0 over the whole range
    arms.push_back({means[j], 1.0 / sds[j], sds[j], end, j});
    s_hi = std::max(s_hi, means[j] + kHalfWidth * sds[j]);
  }
  if (arms.empty()) return;

  // Raise s_lo to the last of 16 probes where G(s) = max_k prod_{j != k} Phi_j(s) < e^-30:
  // below it every arm's integrand is < phi_k e^-30. G = F / min_j Phi_j, computed from the
  // floored product, which can only overestimate it (safe: the limit is then raised less).
  if (arms.size() > 1) {
    constexpr int kProbes = 16;
    alignas(64) double probes[kProbes];
    alignas(64) double product[kProbes];
    alignas(64) double smallest[kProbes];
    for (int i = 0; i < kProbes; ++i) {
      probes[i] = s_lo + (s_hi - s_lo) * (i + 1) / kProbes;
      product[i] = 1.0;
      smallest[i] = 1.0;
    }
    for (const GridArm& a : arms) {
      for (int i = 0; i < kProbes; ++i) {
        const double c = NormalCdf(ArmZ(a, probes[i]));
        product[i] = MaxNonNegative(product[i] * c, kProductFloor);
        smallest[i] = MinNonNegative(smallest[i], c);
      }
    }
    const double negligible = std::exp(kNegligibleLog);
    for (int i = kProbes - 2; i >= 0; --i) {
      if (product[i] < negligible * smallest[i]) {
        s_lo = probes[i];
        break;
      }
    }
    std::erase_if(arms, [&](const GridArm& a) { return a.end <= s_lo; });
    s_hi = -std::numeric_limits<double>::infinity();
    for (const GridArm& a : arms) s_hi = std::max(s_hi, a.mean + kHalfWidth * a.sd);
  }
  if (arms.size() == 1) {
    // The others are 1 above s_lo: only the normal tail remains.
    const GridArm& a = arms[0];
    out[a.index] = 0.5 * std::erfc(ArmZ(a, s_lo) * kInvSqrt2);
    return;
  }
  if (arms.empty() || s_lo >= s_hi) return;

  // Width classes by the binary exponent of sd_j: class e needs panels of kSdsPerPanel * 2^e /
  // sqrt(1 + 2 ln count) (as in ProbabilityOfMax; this also resolves each arm's own density,
  // 4 sd) from s_lo up to the largest mean_j + 8.5 sd_j in the class. Every arm's window starts
  // at or below s_lo, so the zones all start there and close as s grows.
  auto exponent = [](double sd) {
    return static_cast<int>((std::bit_cast<uint64_t>(sd) >> 52) & 0x7ff) - 1023;
  };
  int e_min = std::numeric_limits<int>::max(), e_max = std::numeric_limits<int>::min();
  for (const GridArm& a : arms) {
    e_min = std::min(e_min, exponent(a.sd));
    e_max = std::max(e_max, exponent(a.sd));
  }
  thread_local std::vector<int> class_count;
  thread_local std::vector<double> class_end;
  class_count.assign(e_max - e_min + 1, 0);
  class_end.assign(e_max - e_min + 1, -std::numeric_limits<double>::infinity());
  for (const GridArm& a : arms) {
    const int c = exponent(a.sd) - e_min;
    ++class_count[c];
    class_end[c] = std::max(class_end[c], a.mean + kHalfWidth * a.sd);
  }
  struct Zone {
    double end;
    double width;
  };
  thread_local std::vector<Zone> zones;
  zones.clear();
  for (int c = 0; c <= e_max - e_min; ++c) {
    if (class_count[c] == 0) continue;
    const double width = kSdsPerPanel * std::ldexp(1.0, c + e_min) /
                         std::sqrt(1.0 + 2.0 * std::log(class_count[c]));
    zones.push_back({class_end[c], width});
  }

  // Panels from s_lo up, each as wide as the finest zone open at its left end allows. Over
  // kMaxUnionPanels, all widths grow until they fit; if that loses accuracy the caller's sum
  // check notices and falls back to the per-arm rule.
  thread_local std::vector<double> breaks;
  for (double scale = 1.0;; scale *= 1.5) {
    breaks.clear();
    breaks.push_back(s_lo);
    double s = s_lo;
    while (s < s_hi && static_cast<int>(breaks.size()) <= kMaxUnionPanels) {
      double width = std::numeric_limits<double>::infinity();
      for (const Zone& z : zones) {
        if (z.end > s) width = std::min(width, z.width * scale);
      }
      // Do not leave a sliver below the top.
      s = s + 1.25 * width >= s_hi ? s_hi : s + width;
      breaks.push_back(s);
    }
    if (s >= s_hi) break;
  }

  thread_local std::vector<double> nodes, weights, product, terms;
  const int panels = static_cast<int>(breaks.size()) - 1;
  const int node_count = panels * kNodesPerPanel;
  nodes.resize(node_count);
  weights.resize(node_count);
  product.assign(node_count, 1.0);
  terms.resize(node_count);
  for (int p = 0; p < panels; ++p) {
    const double c = 0.5 * (breaks[p] + breaks[p + 1]);
    const double h = 0.5 * (breaks[p + 1] - breaks[p]);
    for (int i = 0; i < kNodesPerPanel; ++i) {
      nodes[p * kNodesPerPanel + i] = c + h * kGaussNodes[i];
      weights[p * kNodesPerPanel + i] = h * kGaussWeights[i];
    }
  }
  const double* node = nodes.data();
  auto prefix = [&](double limit) {
    return limit > node[node_count - 1]
               ? node_count
               : static_cast<int>(std::lower_bound(node, node + node_count, limit) - node);
  };

  // F(s) = prod_j Phi_j(s) at every node, floored as in MultiplyCdfs. Each arm's factors are
  // kept (arm-major, the prefix of nodes below its end) for the division below.
  thread_local std::vector<double> cdfs;
  thread_local std::vector<int> cdf_start;
  cdf_start.resize(arms.size() + 1);
  cdf_start[0] = 0;
  for (size_t a = 0; a < arms.size(); ++a) {
    cdf_start[a + 1] = cdf_start[a] + prefix(arms[a].end);
  }
  cdfs.resize(cdf_start.back());
  double* f = product.data();
  for (size_t a = 0; a < arms.size(); ++a) {
    const int count = cdf_start[a + 1] - cdf_start[a];
    const double mean = arms[a].mean, inv_sd = arms[a].inv_sd;
    double* cdf = cdfs.data() + cdf_start[a];
    for (int i = 0; i < count; ++i) {
      cdf[i] = NormalCdf((node[i] - mean) * inv_sd);
      f[i] = MaxNonNegative(f[i] * cdf[i], kProductFloor);
    }
  }

  // P_k = sum w phi_k F / Phi_k. Every node has z_k >= -8.5 (s_lo >= mean_k - 8.5 sd_k), so
  // Phi_k >= 1e-17 and the floor costs < 1e-183; dividing by the stored factor cancels it
  // exactly. Above end_k the factor was left out of F (Phi_k is 1 to double precision there).
  const double* w = weights.data();
  double* t = terms.data();
  for (size_t arm = 0; arm < arms.size(); ++arm) {
    const GridArm& a = arms[arm];
    const int count = prefix(a.mean + kUpperZ * a.sd);
    const int varying = cdf_start[arm + 1] - cdf_start[arm];  // <= count: end_k is lower
    const double* cdf = cdfs.data() + cdf_start[arm];
    const double mean = a.mean, inv_sd = a.inv_sd;
    for (int i = 0; i < varying; ++i) {
      const double z = (node[i] - mean) * inv_sd;
      t[i] = w[i] * ExpNonPositive(-0.5 * z * z) * f[i] / cdf[i];
    }
    for (int i = varying; i < count; ++i) {
      const double z = (node[i] - mean) * inv_sd;
      t[i] = w[i] * ExpNonPositive(-0.5 * z * z) * f[i];
    }
    // Four partial sums: a single chain would serialise on the add latency.
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    int i = 0;
    for (; i + 4 <= count; i += 4) {
      s0 += t[i];
      s1 += t[i + 1];
      s2 += t[i + 2];
      s3 += t[i + 3];
    }
    for (; i < count; ++i) s0 += t[i];
    out[a.index] = std::clamp((s0 + s1 + s2 + s3) * kInvSqrt2Pi * inv_sd, 0.0, 1.0);
  }
}

}  // namespace

void ProbabilitiesOfMax(std::span<const double> means, std::span<const double> sds,
                        std::span<double> out) {
  const int n = static_cast<int>(means.size());
  if (n == 1) {
    out[0] = 1.0;
    return;
  }
  std::fill(out.begin(), out.end(), 0.0);
  double point_max = -std::numeric_limits<double>::infinity();
  int point_ties = 0;
  // The common lower limit: the largest point mass and every continuous arm's m_j - 8.5 sd_j
  // (for each k, ProbabilityOfMax's limit is this same maximum).
  double s_lo = -std::numeric_limits<double>::infinity();
  bool any_continuous = false;
  for (int j = 0; j < n; ++j) {
    if (sds[j] > 0.0) {
      any_continuous = true;
      s_lo = std::max(s_lo, means[j] - kHalfWidth * sds[j]);
    } else if (means[j] > point_max) {
      point_max = means[j];
      point_ties = 1;
    } else if (means[j] == point_max) {
      ++point_ties;
    }
  }
  if (point_ties > 0) {
    // Closed form, as in ProbabilityOfMax: the same for every tied top point mass.
    double log_p = 0.0;
    for (int j = 0; j < n; ++j) {
      if (sds[j] > 0.0) log_p += LogNormalCdf((point_max - means[j]) / sds[j]);
    }
    const double p = std::exp(log_p) / point_ties;
    for (int j = 0; j < n; ++j) {
      if (sds[j] <= 0.0 && means[j] == point_max) out[j] = p;
    }
    s_lo = std::max(s_lo, point_max);
  }
  if (any_continuous) IntegrateContinuousArms(means, sds, s_lo, out);

  double sum = 0.0;
  for (double p : out) sum += p;
  if (std::abs(sum - 1.0) <= kSumTolerance) {
    const double inv_sum = 1.0 / sum;
    for (double& p : out) p *= inv_sum;
    return;
  }
  for (int k = 0; k < n; ++k) out[k] = ProbabilityOfMax(means, sds, k);
}

}  // namespace bandit
