// Forgetting reaches arms nobody chooses: readers score every arm as of the decision time, so an
// arm learned from long ago loses its confidence even though no new observation touches it (the
// stored statistics are only aged on read; the stored row is unchanged until the arm learns).
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <string>

#include "server/bandit_core.h"
#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testutil::IsOk;

constexpr int64_t kHalfLifeS = 10;

class ForgettingTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_THAT(h_.Open(), IsOk());
    bandit::v1::CreateModelRequest create;
    *create.mutable_spec() = testutil::BasicSpec("f", 1, /*reward_window_s=*/1);
    create.mutable_spec()->mutable_forgetting_half_life()->set_seconds(kHalfLifeS);
    ASSERT_THAT(h_->admin().CreateModel(create).status(), IsOk());
  }

  bandit::v1::GetArmResponse Arm(const std::string& arm) {
    bandit::v1::GetArmRequest req;
    req.set_model("f");
    req.set_arm_id(arm);
    req.mutable_context()->add_dense(1.0);
    absl::StatusOr<bandit::v1::GetArmResponse> r = h_->reports().GetArm(req);
    EXPECT_THAT(r.status(), IsOk());
    return r.ok() ? *r : bandit::v1::GetArmResponse();
  }

  testutil::CoreHarness h_;
};

TEST_F(ForgettingTest, AnArmNobodyChoosesIsScoredAsOfNow) {
  // 200 rewarded decisions on arm a, all at one time.
  for (int t = 0; t < 200; ++t) {
    bandit::v1::ChooseResponse resp;
    ASSERT_THAT(h_->decisions().Choose(testutil::MakeChoose("f", {1.0}, {"a"}), &resp), IsOk());
    bandit::v1::RewardRequest r;
    r.set_event_id(resp.event_id());
    r.set_reward(1.0);
    ASSERT_THAT(h_->rewards().Reward(r).status(), IsOk());
  }
  ASSERT_THAT(h_->Drain(), IsOk());
  const bandit::v1::GetArmResponse fresh = Arm("a");
  EXPECT_NEAR(fresh.weight_sum(), 200.0, 200.0 * 0.02);  // within the 2^{1/64} quantum

  // Three half-lives later, with no observation of arm a in between: weight 1/8, sd up.
  h_.clock().Advance(3 * kHalfLifeS * 1'000'000);
  const bandit::v1::GetArmResponse aged = Arm("a");
  EXPECT_NEAR(aged.weight_sum() / fresh.weight_sum(), 0.125, 0.125 * 0.02);
  EXPECT_GT(aged.sd(), 2.5 * fresh.sd()) << "sd ~ 1/sqrt(weight): x sqrt(8) ~ 2.8";
  EXPECT_EQ(aged.update_count(), fresh.update_count());
  // The mean is unchanged by uniform discounting up to the prior's pull.
  EXPECT_NEAR(aged.mean(), fresh.mean(), 0.05);

  // Order independence: a fresh server on the same directory reads the same aged arm.
  ASSERT_THAT(h_.Restart(), IsOk());
  const bandit::v1::GetArmResponse reopened = Arm("a");
  EXPECT_DOUBLE_EQ(reopened.weight_sum(), aged.weight_sum());
  EXPECT_DOUBLE_EQ(reopened.sd(), aged.sd());
}

}  // namespace
}  // namespace server
