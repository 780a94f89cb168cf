// The offline demo pieces of banditctl simulate: the multiclass (bake-off) protocol and the SVG
// line chart.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>

#include "bandit/random.h"
#include "replay/simulate_multiclass.h"
#include "replay/svg_plot.h"
#include "tests/testutil/status_matchers.h"

namespace bandit::replay {
namespace {

std::string TempPath(const std::string& name) {
  return (std::filesystem::temp_directory_path() / (name + "_" + std::to_string(getpid()) + ".csv"))
      .string();
}

// Three well-separated Gaussian blobs in 2-D (centres 4 apart, sd 0.5): a linear per-class
// reward model separates them almost perfectly.
std::string WriteBlobs(int n) {
  const std::string path = TempPath("blobs");
  std::ofstream out(path);
  out << "label,x,y\n";
  Rng rng(5);
  const double cx[3] = {0, 4, 0}, cy[3] = {0, 0, 4};
  for (int i = 0; i < n; ++i) {
    const int label = static_cast<int>(rng.Below(3));
    out << label << "," << cx[label] + 0.5 * rng.Normal() << "," << cy[label] + 0.5 * rng.Normal()
        << "\n";
  }
  return path;
}

TEST(MulticlassTest, ReadsLabelsFeaturesAndClassCount) {
  const std::string path = TempPath("small");
  {
    std::ofstream out(path);
    out << "label,a,b\n2,1.5,3\n0,-1,2e1\n";
  }
  auto data = ReadMulticlassCsv(path);
  std::filesystem::remove(path);
  ASSERT_THAT(data.status(), testutil::IsOk());
  EXPECT_EQ(data->classes, 3);
  EXPECT_EQ(data->labels, (std::vector<int>{2, 0}));
  ASSERT_EQ(data->features.rows(), 2);
  ASSERT_EQ(data->features.cols(), 2);
  EXPECT_EQ(data->features(1, 1), 20.0);
}

TEST(MulticlassTest, RejectsARowWithTheWrongColumnCountNamingTheLine) {
  const std::string path = TempPath("bad");
  {
    std::ofstream out(path);
    out << "label,a,b\n1,2,3\n1,2\n";
  }
  auto data = ReadMulticlassCsv(path);
  std::filesystem::remove(path);
  EXPECT_THAT(data.status(),
              testutil::StatusIs(absl::StatusCode::kInvalidArgument, testing::HasSubstr(":3:")));
}

TEST(MulticlassTest, StandardizeGivesZeroMeanUnitSd) {
  MulticlassData data;
  data.features.resize(2, 4);
  data.features << 1, 2, 3, 4, 5, 5, 5, 5;
  data.labels = {0, 0, 0, 0};
  MulticlassOptions o;
  o.standardize = true;
  PreprocessMulticlass(o, &data);
  EXPECT_NEAR(data.features.row(0).mean(), 0.0, 1e-12);
  EXPECT_NEAR(data.features.row(0).squaredNorm() / 4, 1.0, 1e-12);  // population sd 1
  EXPECT_EQ(data.features.row(1).squaredNorm(), 0.0);               // constant column -> 0
}

TEST(MulticlassTest, LinUcbLearnsSeparableBlobsAndBeatsUniformGuessing) {
  const std::string path = WriteBlobs(600);
  auto data = ReadMulticlassCsv(path);
  std::filesystem::remove(path);
  ASSERT_THAT(data.status(), testutil::IsOk());
  MulticlassOptions o;
  o.standardize = true;
  o.alpha = 0.1;
  PreprocessMulticlass(o, &*data);
  auto linucb = MulticlassPolicyConfig("linucb", o);
  ASSERT_THAT(linucb.status(), testutil::IsOk());
  const MulticlassResult r = RunMulticlassPass(*data, *linucb, "linucb", o);
  // Uniform guessing scores 1/3 (binomial sd over 600 rows ~0.02). A learner that needs a few
  // dozen rows per class to separate blobs 8 sd apart is wrong on few rows after that, so its
  // progressive accuracy over 600 rows is far above 0.8.
  EXPECT_GT(r.final_accuracy, 0.8);
  // Context-free UCB1 cannot use the features: it can only find the most frequent class,
  // which is about 1/3 here.
  auto ucb1 = MulticlassPolicyConfig("ucb1", o);
  ASSERT_THAT(ucb1.status(), testutil::IsOk());
  EXPECT_LT(RunMulticlassPass(*data, *ucb1, "ucb1", o).final_accuracy, 0.5);
  // Same seed, same pass: deterministic.
  EXPECT_EQ(RunMulticlassPass(*data, *linucb, "linucb", o).final_accuracy, r.final_accuracy);
}

TEST(MulticlassTest, GreedyIsLinUcbWithAlphaZero) {
  MulticlassOptions o;
  o.alpha = 3;
  auto greedy = MulticlassPolicyConfig("greedy", o);
  ASSERT_THAT(greedy.status(), testutil::IsOk());
  EXPECT_EQ(greedy->kind, PolicyKind::kLinUcb);
  EXPECT_EQ(greedy->alpha, 0.0);
  EXPECT_FALSE(MulticlassPolicyConfig("nonesuch", o).ok());
}

TEST(SvgPlotTest, NiceTicksCoverTheRangeWithRoundSteps) {
  const std::vector<double> t = NiceTicks(0, 3675.5, 6);
  ASSERT_GE(t.size(), 2u);
  EXPECT_EQ(t.front(), 0.0);
  EXPECT_GE(t.back(), 3675.5);
  EXPECT_EQ(t[1] - t[0], 1000.0);  // raw step 612.6 -> the next of 1, 2, 5 x 10^k
}

TEST(SvgPlotTest, OnePolylineAndLegendEntryPerSeries) {
  std::vector<PlotSeries> s(2);
  s[0] = {"a<b", {0, 1, 2}, {0, 1, 4}};
  s[1] = {"c", {0, 1, 2}, {0, 2, 3}};
  const std::string svg = LineChartSvg(s, PlotOptions{"t", "x", "y"});
  EXPECT_THAT(svg, testing::StartsWith("<svg "));
  EXPECT_THAT(svg, testing::EndsWith("</svg>\n"));
  size_t polylines = 0;
  for (size_t p = svg.find("<polyline"); p != std::string::npos; p = svg.find("<polyline", p + 1))
    ++polylines;
  EXPECT_EQ(polylines, 2u);
  EXPECT_THAT(svg, testing::HasSubstr(">a&lt;b</text>"));  // escaped legend label
}

}  // namespace
}  // namespace bandit::replay
