// Decisions observed while their reward is pending, and finalised later.
#include <string>

#include <gtest/gtest.h>

#include "bandit/regret.h"

namespace bandit {
namespace {

RegretSample Sample(int64_t index, bool final_reward, double reward) {
  RegretSample s;
  s.index = index;
  s.arms = {"a", "b"};
  s.features = Eigen::MatrixXd::Ones(2, 1);
  s.chosen = 1;
  s.reward = reward;
  s.reward_final = final_reward;
  return s;
}

TEST(RegretPendingTest, FinalisedSamplesKeepTheVersion1BytesAndPendingOnesRoundTrip) {
  const std::string final_bytes = Sample(3, true, 1.0).Encode();
  EXPECT_EQ(final_bytes[0], 1);
  const std::string pending_bytes = Sample(3, false, 0.2).Encode();
  EXPECT_EQ(pending_bytes[0], 2);
  EXPECT_EQ(pending_bytes.size(), final_bytes.size() + 1);
  absl::StatusOr<RegretSample> d = RegretSample::Decode(pending_bytes);
  ASSERT_TRUE(d.ok());
  EXPECT_FALSE(d->reward_final);
  EXPECT_EQ(d->reward, 0.2);
  EXPECT_EQ(d->Encode(), pending_bytes);
  std::string bad = pending_bytes;
  bad.back() = 0;  // a pending flag other than 1 would not re-encode to itself
  EXPECT_FALSE(RegretSample::Decode(bad).ok());
  EXPECT_FALSE(RegretSample::Decode(pending_bytes.substr(0, pending_bytes.size() - 1)).ok());
}

TEST(RegretPendingTest, FinaliseUpdatesKeptCopiesAndTheRewardSum) {
  RegretOptions opts;
  opts.reservoir_size = 8;
  opts.recent_window = 4;
  RegretEstimator est(opts);
  for (int64_t i = 0; i < 6; ++i) ASSERT_TRUE(est.Observe(Sample(i, false, 0.25)).ok());
  EXPECT_DOUBLE_EQ(est.reward_sum(), 1.5);
  est.Finalise(4, 0.25, 1.0);
  EXPECT_DOUBLE_EQ(est.reward_sum(), 2.25);
  EXPECT_TRUE(est.reservoir()[4].reward_final);
  EXPECT_EQ(est.reservoir()[4].reward, 1.0);
  EXPECT_FALSE(est.reservoir()[3].reward_final);
  for (const RegretSample* s : est.Recent()) {
    EXPECT_EQ(s->reward_final, s->index == 4);
    if (s->index == 4) {
      EXPECT_EQ(s->reward, 1.0);
    }
  }
  est.Finalise(0, 0.25, 0.0);  // in the reservoir, no longer in the recent window
  EXPECT_TRUE(est.reservoir()[0].reward_final);
  est.Finalise(99, 0.0, 5.0);  // never observed: ignored
  EXPECT_DOUBLE_EQ(est.reward_sum(), 2.0);
}

}  // namespace
}  // namespace bandit
