// A reward after the window: REJECT_LATE answers FAILED_PRECONDITION and the decision keeps the
// default reward; LEARN_LATE accepts it while the decision is in the decision log, learns it as a
// correction of the default, and the log shows the final reward with outcome LATE_REWARDED.
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "server/bandit_core.h"
#include "server/rewards.h"
#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testutil::IsOk;

class LateRewardsTest : public ::testing::Test {
 protected:
  void SetUp() override { ASSERT_THAT(h_.Open(), IsOk()); }

  void Create(const std::string& name, bandit::v1::LateRewards late) {
    bandit::v1::CreateModelRequest create;
    *create.mutable_spec() = testutil::BasicSpec(name, 1, /*reward_window_s=*/10);
    create.mutable_spec()->set_late_rewards(late);
    ASSERT_THAT(h_->admin().CreateModel(create).status(), IsOk());
  }
  std::string Choose(const std::string& model) {
    bandit::v1::ChooseResponse resp;
    EXPECT_THAT(h_->decisions().Choose(testutil::MakeChoose(model, {1.0}, {"a"}), &resp), IsOk());
    return resp.event_id();
  }
  RewardVerdictKind Reward(const std::string& id, double r) {
    bandit::v1::RewardRequest req;
    req.set_event_id(id);
    req.set_reward(r);
    absl::StatusOr<RewardVerdict> v = h_->rewards().Reward(req);
    EXPECT_THAT(v.status(), IsOk());
    return v.ok() ? v->kind : RewardVerdictKind::kInvalid;
  }
  double ArmRewardSum(const std::string& model) {
    bandit::v1::GetArmRequest req;
    req.set_model(model);
    req.set_arm_id("a");
    absl::StatusOr<bandit::v1::GetArmResponse> r = h_->reports().GetArm(req);
    EXPECT_THAT(r.status(), IsOk());
    return r.ok() ? r->reward_sum() : -1;
  }
  std::vector<bandit::v1::DecisionRecord> Log(const std::string& model) {
    std::vector<bandit::v1::DecisionRecord> out;
    bandit::v1::ExportDecisionsRequest req;
    req.set_model(model);
    EXPECT_THAT(h_->reports().ExportDecisions(req,
                                              [&](const bandit::v1::DecisionRecord& r) {
                                                out.push_back(r);
                                                return true;
                                              }),
                IsOk());
    return out;
  }

  testutil::CoreHarness h_;
};

TEST_F(LateRewardsTest, RejectLateKeepsTheDefault) {
  Create("reject", bandit::v1::REJECT_LATE);
  const std::string id = Choose("reject");
  ASSERT_THAT(h_.AdvanceAndExpire(11'000'000), IsOk());
  EXPECT_EQ(Reward(id, 1.0), RewardVerdictKind::kLate);
  ASSERT_THAT(h_->Drain(), IsOk());
  EXPECT_EQ(ArmRewardSum("reject"), 0.0);
  const auto log = Log("reject");
  ASSERT_EQ(log.size(), 1u);
  EXPECT_EQ(log[0].outcome(), bandit::v1::DEFAULTED);
}

TEST_F(LateRewardsTest, LearnLateCorrectsTheDefaultAndTheLogShowsIt) {
  Create("learn", bandit::v1::LEARN_LATE);
  const std::string late = Choose("learn");
  const std::string on_time = Choose("learn");
  EXPECT_EQ(Reward(on_time, 0.5), RewardVerdictKind::kAccepted);
  ASSERT_THAT(h_.AdvanceAndExpire(11'000'000), IsOk());
  EXPECT_EQ(ArmRewardSum("learn"), 0.5);

  EXPECT_EQ(Reward(late, 1.0), RewardVerdictKind::kAccepted);
  EXPECT_EQ(Reward(late, 0.25), RewardVerdictKind::kDuplicate) << "before it is applied";
  ASSERT_THAT(h_->Drain(), IsOk());
  EXPECT_EQ(Reward(late, 0.25), RewardVerdictKind::kDuplicate) << "after it is applied";
  EXPECT_DOUBLE_EQ(ArmRewardSum("learn"), 1.5);

  bandit::v1::GetRegretRequest rr;
  rr.set_model("learn");
  absl::StatusOr<bandit::v1::GetRegretResponse> regret = h_->reports().GetRegret(rr);
  ASSERT_THAT(regret.status(), IsOk());
  EXPECT_EQ(regret->late_learned(), 1);
  EXPECT_EQ(regret->defaulted(), 1);
  EXPECT_EQ(regret->rewards_received(), 1);
  EXPECT_DOUBLE_EQ(regret->mean_reward(), 0.75);

  for (const auto& r : Log("learn")) {
    if (r.event_id() == late) {
      EXPECT_EQ(r.outcome(), bandit::v1::LATE_REWARDED);
      EXPECT_EQ(r.reward(), 1.0);
    } else {
      EXPECT_EQ(r.outcome(), bandit::v1::REWARDED);
    }
  }
}

}  // namespace
}  // namespace server
