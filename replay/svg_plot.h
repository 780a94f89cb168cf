// A minimal line-chart writer: SVG text by hand (no library), for `banditctl simulate --plot`.
//
// Threading: pure function.
#ifndef REPLAY_SVG_PLOT_H_
#define REPLAY_SVG_PLOT_H_

#include <string>
#include <vector>

namespace bandit::replay {

struct PlotSeries {
  std::string name;       // legend label
  std::vector<double> x;  // same length as y, increasing
  std::vector<double> y;
};

struct PlotOptions {
  std::string title;
  std::string x_label;
  std::string y_label;
  int width = 860;   // pixels
  int height = 520;  // pixels
};

// "Nice" axis ticks covering [lo, hi]: a step of 1, 2 or 5 times a power of ten giving about
// `target` intervals; the first tick <= lo, the last >= hi. REQUIRES: hi > lo, target >= 1.
std::vector<double> NiceTicks(double lo, double hi, int target);

// The chart as a standalone SVG document: axes from 0 (or the data minimum, if negative) to
// the nice tick above the maximum, tick labels, grid lines, one polyline per series in a
// colour-blind-safe palette, and a legend to the right. Series with no points are listed in
// the legend only. Names are XML-escaped.
std::string LineChartSvg(const std::vector<PlotSeries>& series, const PlotOptions& options);

}  // namespace bandit::replay

#endif  // REPLAY_SVG_PLOT_H_
