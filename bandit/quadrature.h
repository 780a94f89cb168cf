// Adaptive 1-D quadrature shared by the propensity integrals (gaussian_max.cc, beta_ts.cc).
// Internal to bandit/: not part of the public API.
//
// Gauss-Kronrod 7/15 on each panel (QUADPACK's qk15 constants): the 15-point Kronrod estimate is
// accepted when it agrees with the embedded 7-point Gauss estimate to within the panel's share
// of the tolerance; otherwise the panel is bisected. A fixed-size explicit stack and an
// evaluation budget keep it allocation-free and bounded in time; the integrand is a template
// parameter (no std::function, so no allocation and the call inlines).
//
// Threading: pure functions.
#ifndef BANDIT_QUADRATURE_H_
#define BANDIT_QUADRATURE_H_

#include <algorithm>
#include <cmath>
#include <span>

namespace bandit::internal {

// Abscissae of the 15-point Kronrod rule on [-1, 1] (positive half, descending; the odd
// entries 1, 3, 5 and the centre 7 are the 7-point Gauss nodes).
inline constexpr double kKronrodNodes[8] = {
    0.991455371120812639206854697526329, 0.949107912342758524526189684047851,
    0.864864423359769072789712788640926, 0.741531185599394439863864773280788,
    0.586087235467691130294144845693013, 0.405845151377397166906606412076961,
    0.207784955007898467600689403773245, 0.000000000000000000000000000000000};
inline constexpr double kKronrodWeights[8] = {
    0.022935322010529224963732008058970, 0.063092092629978553290700663189204,
    0.104790010322250183839876322541518, 0.140653259715525918745189590510238,
    0.169004726639267902826583426598550, 0.190350578064785409913256402421014,
    0.204432940075298892414161999234649, 0.209482141084727828012999174891714};
// Weights of the 7-point Gauss rule for nodes 1, 3, 5 and the centre.
inline constexpr double kGaussWeights[4] = {
    0.129484966168869693270611432679082, 0.279705391489276667901467771423780,
    0.381830050505118944950369775488975, 0.417959183673469387755102040816327};

struct PanelEstimate {
  double kronrod;
  double gauss;
  // QUADPACK's error estimate: resasc * min(1, (200 |K - G| / resasc)^1.5), resasc the
  // K15 estimate of the integral of |f - mean f|. |K - G| alone is the error of the 7-point
  // rule, orders of magnitude above that of the 15-point one for smooth integrands.
  double error;
};

template <typename F>
PanelEstimate GaussKronrod15(F& f, double a, double b) {
  const double c = 0.5 * (a + b);
  const double h = 0.5 * (b - a);
  double values[15];
  values[7] = f(c);
  double k = values[7] * kKronrodWeights[7];
  double g = values[7] * kGaussWeights[3];
  for (int j = 0; j < 7; ++j) {
    const double dx = h * kKronrodNodes[j];
    values[j] = f(c - dx);
    values[14 - j] = f(c + dx);
    const double s = values[j] + values[14 - j];
    k += kKronrodWeights[j] * s;
    if (j % 2 == 1) g += kGaussWeights[j / 2] * s;
  }
  const double mean = 0.5 * k;
  double resasc = kKronrodWeights[7] * std::abs(values[7] - mean);
  for (int j = 0; j < 7; ++j) {
    resasc += kKronrodWeights[j] * (std::abs(values[j] - mean) + std::abs(values[14 - j] - mean));
  }
  resasc *= h;
  double error = std::abs((k - g) * h);
  if (resasc > 0.0 && error > 0.0) {
    error = resasc * std::min(1.0, std::pow(200.0 * error / resasc, 1.5));
  }
  return {k * h, g * h, error};
}

// Integral of f over [breaks.front(), breaks.back()]: each panel between consecutive
// breakpoints (sorted ascending) is split into `subpanels` (1..64) equal parts and
// refined adaptively until the error estimate is <= abs_tol * max(width / total, 1 / 256) (the
// floor keeps tiny panels from chasing rounding noise; the total error stays O(abs_tol)). A part is
// accepted as is when the stack is full, it is 2^-40 of its panel, or the budget of `max_parts`
// evaluations is spent, so the cost is at most 15 * max_parts evaluations of f.
template <typename F>
double IntegrateAdaptive(F&& f, std::span<const double> breaks, int subpanels, double abs_tol,
                         int max_parts = 2000) {
  if (breaks.size() < 2 || !(breaks.back() > breaks.front())) return 0.0;
  struct Interval {
    double lo, hi;
    int depth;
  };
  constexpr int kStack = 128;
  Interval stack[kStack];
  const double total = breaks.back() - breaks.front();
  const double min_tol = abs_tol / 256.0;
  double sum = 0.0;
  int evaluated = 0;
  for (size_t p = 0; p + 1 < breaks.size(); ++p) {
    const double a = breaks[p];
    const double b = breaks[p + 1];
    if (!(b > a)) continue;
    int top = 0;
    const double w = (b - a) / subpanels;
    // Pushed in reverse so parts are summed left to right (deterministic order).
    for (int i = subpanels - 1; i >= 0; --i) {
      stack[top++] = {a + i * w, i == subpanels - 1 ? b : a + (i + 1) * w, 0};
    }
    while (top > 0) {
      const Interval iv = stack[--top];
      const PanelEstimate e = GaussKronrod15(f, iv.lo, iv.hi);
      ++evaluated;
      const double tol = std::max(abs_tol * (iv.hi - iv.lo) / total, min_tol);
      if (e.error <= tol || iv.depth >= 40 || top + 2 > kStack || evaluated >= max_parts) {
        sum += e.kronrod;
        continue;
      }
      const double mid = 0.5 * (iv.lo + iv.hi);
      stack[top++] = {mid, iv.hi, iv.depth + 1};
      stack[top++] = {iv.lo, mid, iv.depth + 1};
    }
  }
  return sum;
}

// The same over one interval [a, b].
template <typename F>
double IntegrateAdaptive(F&& f, double a, double b, int subpanels, double abs_tol,
                         int max_parts = 2000) {
  const double breaks[2] = {a, b};
  return IntegrateAdaptive(f, std::span<const double>(breaks, 2), subpanels, abs_tol, max_parts);
}

}  // namespace bandit::internal

#endif  // BANDIT_QUADRATURE_H_
