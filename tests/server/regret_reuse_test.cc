// When the regret estimate is re-scored (server/reports.h RegretReuse, server/metrics.h): a
// /metrics scrape reports the last estimate with its age and never re-scores it itself (except
// a model's first), while GetRegret over RPC re-scores once the estimate is stale (1 s and 1% of
// the decisions by default). Counters are always current. Manual clock: ages are exact.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "bandit/v1/bandit.pb.h"
#include "server/metrics.h"
#include "server/reports.h"
#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testutil::IsOk;

class RegretReuseTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_THAT(h_.Open(), IsOk());
    bandit::v1::CreateModelRequest req;
    *req.mutable_spec() = testutil::BasicSpec("m", 2, 600);
    ASSERT_THAT(h_->admin().CreateModel(req), IsOk());
  }
  void Decide(int n) {
    for (int i = 0; i < n; ++i) {
      bandit::v1::ChooseResponse resp;
      ASSERT_THAT(h_->decisions().Choose(
                      testutil::MakeChoose("m", {0.1 * (next_ % 10), 1.0}, {"a", "b", "c"},
                                           "d" + std::to_string(next_)),
                      &resp),
                  IsOk());
      ++next_;
      bandit::v1::RewardRequest r;
      r.set_event_id(resp.event_id());
      r.set_reward(resp.arm_id() == "a" ? 1.0 : 0.0);
      ASSERT_THAT(h_->rewards().Reward(r), IsOk());
    }
    ASSERT_THAT(h_->Drain(), IsOk());
  }
  // The value of `series` (e.g. bandit_regret_estimate_age_seconds{model="m"}) in a scrape.
  static double Series(const std::string& text, const std::string& series) {
    const size_t at = text.find("\n" + series + " ");
    EXPECT_NE(at, std::string::npos) << series << " not in\n" << text;
    if (at == std::string::npos) return -1;
    return std::stod(text.substr(at + series.size() + 2));
  }

  testutil::CoreHarness h_;
  int next_ = 0;
};

TEST_F(RegretReuseTest, AScrapeReportsTheLastEstimateWithItsAgeAndNeverReScoresIt) {
  Decide(40);
  MetricsExporter exporter(&h_.core());
  // The model's first estimate: made by the scrape (there is none to report).
  std::string text = exporter.Render();
  EXPECT_EQ(Series(text, "bandit_regret_estimate_age_seconds{model=\"m\"}"), 0.0);
  const double first = Series(text, "bandit_regret_cumulative{model=\"m\"}");

  // 40 more decisions and 5 s later: the scrape's counters move, its estimate does not.
  Decide(40);
  h_.clock().Advance(5 * 1000000);
  text = exporter.Render();
  EXPECT_EQ(Series(text, "bandit_regret_estimate_age_seconds{model=\"m\"}"), 5.0);
  EXPECT_EQ(Series(text, "bandit_regret_cumulative{model=\"m\"}"), first);
  EXPECT_EQ(Series(text, "bandit_model_decisions_total{model=\"m\"}"), 80);

  // GetRegret over RPC re-scores the stale estimate (twice the decisions: a larger total) ...
  bandit::v1::GetRegretRequest req;
  req.set_model("m");
  int64_t age_us = -1;
  absl::StatusOr<bandit::v1::GetRegretResponse> rpc = h_->reports().GetRegret(req, {}, &age_us);
  ASSERT_THAT(rpc, IsOk());
  EXPECT_EQ(age_us, 0);
  EXPECT_NE(rpc->cumulative_regret(), first);
  // ... within 1 s and 1% of the decisions it reuses it ...
  h_.clock().Advance(500000);
  ASSERT_THAT(h_->reports().GetRegret(req, {}, &age_us), IsOk());
  EXPECT_EQ(age_us, 500000);
  // ... and the next scrape reports that one.
  text = exporter.Render();
  EXPECT_EQ(Series(text, "bandit_regret_estimate_age_seconds{model=\"m\"}"), 0.5);
  // The text exposition prints 16 significant digits (prometheus-cpp's serializer), which does
  // not always round-trip a double: equal to that precision. (A re-scored estimate differs in
  // its first digits: a different reservoir total.)
  EXPECT_NEAR(Series(text, "bandit_regret_cumulative{model=\"m\"}"), rpc->cumulative_regret(),
              1e-15 * std::abs(rpc->cumulative_regret()));
  exporter.Stop();
}

}  // namespace
}  // namespace server
