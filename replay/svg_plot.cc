#include "replay/svg_plot.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace bandit::replay {
namespace {

// Okabe-Ito palette (distinguishable with the common colour-vision deficiencies), then extras.
constexpr const char* kColors[] = {"#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00",
                                   "#56B4E9", "#000000", "#F0E442", "#999999", "#882255"};

std::string Escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    switch (c) {
      case '&':
        out += "&amp;";
        break;
      case '<':
        out += "&lt;";
        break;
      case '>':
        out += "&gt;";
        break;
      case '"':
        out += "&quot;";
        break;
      default:
        out += c;
    }
  }
  return out;
}

// Tick label: integers without decimals, large values with k / M suffixes.
std::string TickLabel(double v, double step) {
  const double a = std::abs(v);
  if (a >= 1e6 && step >= 1e5) return absl::StrFormat("%gM", v / 1e6);
  if (a >= 1e4 && step >= 1e3) return absl::StrFormat("%gk", v / 1e3);
  if (step >= 1) return absl::StrFormat("%.0f", v);
  const int decimals = static_cast<int>(std::ceil(-std::log10(step)));
  return absl::StrFormat("%.*f", decimals, v);
}

}  // namespace

std::vector<double> NiceTicks(double lo, double hi, int target) {
  const double raw = (hi - lo) / std::max(target, 1);
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  double step = mag;
  for (double m : {1.0, 2.0, 5.0, 10.0}) {
    step = m * mag;
    if (step >= raw) break;
  }
  std::vector<double> ticks;
  const double first = std::floor(lo / step) * step;
  for (int i = 0;; ++i) {
    const double t = first + i * step;
    ticks.push_back(std::abs(t) < step * 1e-9 ? 0.0 : t);
    if (t >= hi - step * 1e-9) break;
  }
  return ticks;
}

std::string LineChartSvg(const std::vector<PlotSeries>& series, const PlotOptions& o) {
  const double left = 80, right = 190, top = 48, bottom = 62;
  const double pw = o.width - left - right, ph = o.height - top - bottom;
  double x_max = 1, y_min = 0, y_max = 0;
  for (const PlotSeries& s : series) {
    for (double v : s.x) x_max = std::max(x_max, v);
    for (double v : s.y) {
      y_max = std::max(y_max, v);
      y_min = std::min(y_min, v);
    }
  }
  if (y_max <= y_min) y_max = y_min + 1;
  const std::vector<double> xt = NiceTicks(0, x_max, 8);
  const std::vector<double> yt = NiceTicks(y_min, y_max, 6);
  const double x_hi = xt.back(), y_lo = yt.front(), y_hi = yt.back();
  auto px = [&](double x) { return left + pw * x / x_hi; };
  auto py = [&](double y) { return top + ph * (1 - (y - y_lo) / (y_hi - y_lo)); };

  std::string svg = absl::StrFormat(
      "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"%d\" height=\"%d\" viewBox=\"0 0 %d %d\" "
      "font-family=\"Helvetica, Arial, sans-serif\" font-size=\"12\">\n"
      "<rect width=\"100%%\" height=\"100%%\" fill=\"white\"/>\n",
      o.width, o.height, o.width, o.height);
  absl::StrAppendFormat(&svg,
                        "<text x=\"%.1f\" y=\"26\" text-anchor=\"middle\" font-size=\"15\" "
                        "font-weight=\"bold\">%s</text>\n",
                        left + pw / 2, Escape(o.title));
  // Grid and ticks.
  const double step_x = xt.size() > 1 ? xt[1] - xt[0] : 1;
  const double step_y = yt.size() > 1 ? yt[1] - yt[0] : 1;
  for (double t : xt) {
    absl::StrAppendFormat(
        &svg,
        "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"#e5e5e5\"/>\n"
        "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"black\"/>\n"
        "<text x=\"%.1f\" y=\"%.1f\" text-anchor=\"middle\">%s</text>\n",
        px(t), top, px(t), top + ph, px(t), top + ph, px(t), top + ph + 5, px(t), top + ph + 19,
        TickLabel(t, step_x));
  }
  for (double t : yt) {
    absl::StrAppendFormat(
        &svg,
        "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"#e5e5e5\"/>\n"
        "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"black\"/>\n"
        "<text x=\"%.1f\" y=\"%.1f\" text-anchor=\"end\">%s</text>\n",
        left, py(t), left + pw, py(t), left - 5, py(t), left, py(t), left - 8, py(t) + 4,
        TickLabel(t, step_y));
  }
  // Axes.
  absl::StrAppendFormat(&svg,
                        "<rect x=\"%.1f\" y=\"%.1f\" width=\"%.1f\" height=\"%.1f\" fill=\"none\" "
                        "stroke=\"black\"/>\n",
                        left, top, pw, ph);
  absl::StrAppendFormat(&svg, "<text x=\"%.1f\" y=\"%.1f\" text-anchor=\"middle\">%s</text>\n",
                        left + pw / 2, top + ph + 44, Escape(o.x_label));
  absl::StrAppendFormat(&svg,
                        "<text x=\"%.1f\" y=\"%.1f\" text-anchor=\"middle\" "
                        "transform=\"rotate(-90 %.1f %.1f)\">%s</text>\n",
                        left - 56, top + ph / 2, left - 56, top + ph / 2, Escape(o.y_label));
  // Series, clipped to the plot area.
  absl::StrAppendFormat(&svg,
                        "<clipPath id=\"plot\"><rect x=\"%.1f\" y=\"%.1f\" width=\"%.1f\" "
                        "height=\"%.1f\"/></clipPath>\n",
                        left, top, pw, ph);
  constexpr int kNumColors = sizeof(kColors) / sizeof(kColors[0]);
  for (size_t i = 0; i < series.size(); ++i) {
    const PlotSeries& s = series[i];
    const size_t n = std::min(s.x.size(), s.y.size());
    if (n == 0) continue;
    std::string points;
    for (size_t j = 0; j < n; ++j) {
      absl::StrAppendFormat(&points, "%s%.1f,%.1f", j ? " " : "", px(s.x[j]), py(s.y[j]));
    }
    absl::StrAppendFormat(&svg,
                          "<polyline clip-path=\"url(#plot)\" fill=\"none\" stroke=\"%s\" "
                          "stroke-width=\"2\" stroke-linejoin=\"round\" points=\"%s\"/>\n",
                          kColors[i % kNumColors], points);
  }
  // Legend.
  const double lx = left + pw + 18;
  for (size_t i = 0; i < series.size(); ++i) {
    const double ly = top + 10 + 20.0 * i;
    absl::StrAppendFormat(&svg,
                          "<line x1=\"%.1f\" y1=\"%.1f\" x2=\"%.1f\" y2=\"%.1f\" stroke=\"%s\" "
                          "stroke-width=\"3\"/>\n<text x=\"%.1f\" y=\"%.1f\">%s</text>\n",
                          lx, ly, lx + 24, ly, kColors[i % kNumColors], lx + 30, ly + 4,
                          Escape(series[i].name));
  }
  svg += "</svg>\n";
  return svg;
}

}  // namespace bandit::replay
