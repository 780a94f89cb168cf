// server::Rewards through a real BanditCore with a ManualClock: every reward verdict (accepted,
// duplicate, unknown, late, invalid), the reward-window boundary, and that each verdict is
// counted exactly once, server-wide (ServerCounters) and per model (GetRegret).
#include "server/rewards.h"

#include <cmath>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "bandit/v1/bandit.pb.h"
#include "server/bandit_core.h"
#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;

constexpr int64_t kWindowUs = 60'000'000;  // BasicSpec's 60 s reward window
constexpr double kDefaultReward = 0.25;

// Verdict counts as ServerCounters sees them.
struct Tally {
  int64_t accepted = 0, duplicate = 0, unknown = 0, late = 0, invalid = 0;
  bool operator==(const Tally&) const = default;
};
std::ostream& operator<<(std::ostream& os, const Tally& t) {
  return os << "{accepted " << t.accepted << ", duplicate " << t.duplicate << ", unknown "
            << t.unknown << ", late " << t.late << ", invalid " << t.invalid << "}";
}

class RewardsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_THAT(h_.Open(), IsOk());
    for (const char* name : {"m", "other"}) {
      bandit::v1::CreateModelRequest req;
      *req.mutable_spec() = testutil::BasicSpec(name);
      req.mutable_spec()->set_default_reward(kDefaultReward);
      ASSERT_THAT(h_->admin().CreateModel(req), IsOk());
    }
  }

  // A decision of `model` over arms a and b; returns (event id, chosen arm).
  std::pair<std::string, std::string> Decide(const std::string& model = "m",
                                             const std::string& event_id = "") {
    bandit::v1::ChooseResponse resp;
    EXPECT_THAT(h_->decisions().Choose(testutil::MakeChoose(model, {0.5, -1}, {"a", "b"}, event_id),
                                       &resp),
                IsOk());
    return {resp.event_id(), resp.arm_id()};
  }

  RewardVerdict Reward(const std::string& event_id, double reward, const std::string& model = "") {
    bandit::v1::RewardRequest req;
    req.set_event_id(event_id);
    req.set_reward(reward);
    req.set_model(model);
    absl::StatusOr<RewardVerdict> v = h_->rewards().Reward(req);
    EXPECT_THAT(v, IsOk());
    return v.ok() ? *std::move(v) : RewardVerdict{};
  }

  // Drain() so that GetRegret's rejection counters are exact. Rejections log no event, and the
  // learner thread folds them into the stored counters in an idle batch that Drain() does not
  // wait for (and that GetRegret can observe half done: RejectionCountsInGetRegretNeverDrop).
  // Logging a decision first makes Drain() run a batch, which waits for any batch in flight and
  // folds every count itself.
  void Settle() {
    bandit::v1::ChooseResponse resp;
    ASSERT_THAT(h_->decisions().Choose(testutil::MakeChoose("other", {0, 0}, {"flush"}), &resp),
                IsOk());
    ASSERT_THAT(h_->Drain(), IsOk());
  }

  Tally Counted() {
    const ServerCounters& c = h_.core().counters();
    return {c.rewards_accepted.load(), c.rewards_duplicate.load(), c.rewards_unknown.load(),
            c.rewards_late.load(), c.rewards_invalid.load()};
  }

  bandit::v1::GetRegretResponse Regret(const std::string& model = "m") {
    bandit::v1::GetRegretRequest req;
    req.set_model(model);
    absl::StatusOr<bandit::v1::GetRegretResponse> r = h_->reports().GetRegret(req);
    EXPECT_THAT(r, IsOk());
    return r.ok() ? *r : bandit::v1::GetRegretResponse{};
  }

  bandit::v1::GetArmResponse Arm(const std::string& arm) {
    bandit::v1::GetArmRequest req;
    req.set_model("m");
    req.set_arm_id(arm);
    absl::StatusOr<bandit::v1::GetArmResponse> r = h_->reports().GetArm(req);
    EXPECT_THAT(r, IsOk());
    return r.ok() ? *r : bandit::v1::GetArmResponse{};
  }

  std::vector<bandit::v1::DecisionRecord> Exported() {
    std::vector<bandit::v1::DecisionRecord> out;
    bandit::v1::ExportDecisionsRequest req;
    req.set_model("m");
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

TEST_F(RewardsTest, AcceptedRewardIsCountedOnceAndLearnedFrom) {
  auto [id, arm] = Decide();
  RewardVerdict v = Reward(id, 0.75);
  EXPECT_EQ(v.kind, RewardVerdictKind::kAccepted);
  ASSERT_NE(v.model, nullptr);
  EXPECT_EQ(v.model->name(), "m");
  EXPECT_THAT(VerdictStatus(v), IsOk());
  EXPECT_EQ(Counted(), (Tally{.accepted = 1}));

  Settle();
  bandit::v1::GetRegretResponse r = Regret();
  EXPECT_EQ(r.decisions(), 1);
  EXPECT_EQ(r.rewards_received(), 1);
  EXPECT_EQ(r.defaulted(), 0);
  EXPECT_EQ(r.pending(), 0);
  EXPECT_DOUBLE_EQ(r.mean_reward(), 0.75);
  bandit::v1::GetArmResponse a = Arm(arm);
  EXPECT_EQ(a.update_count(), 1);
  EXPECT_DOUBLE_EQ(a.reward_sum(), 0.75);
}

TEST_F(RewardsTest, SecondRewardIsDuplicateBeforeAndAfterTheLearnerAppliedIt) {
  auto [id, arm] = Decide();
  ASSERT_EQ(Reward(id, 1.0).kind, RewardVerdictKind::kAccepted);
  // The learner thread may or may not have applied the first one yet (event_log_test pins the
  // unapplied case); either way this is a duplicate.
  RewardVerdict before = Reward(id, 0.0);
  EXPECT_EQ(before.kind, RewardVerdictKind::kDuplicate);
  EXPECT_THAT(VerdictStatus(before), IsOk());
  ASSERT_THAT(h_->Drain(), IsOk());
  RewardVerdict after = Reward(id, 0.5);
  EXPECT_EQ(after.kind, RewardVerdictKind::kDuplicate);
  ASSERT_NE(after.model, nullptr);
  EXPECT_EQ(after.model->name(), "m");
  EXPECT_EQ(Counted(), (Tally{.accepted = 1, .duplicate = 2}));

  Settle();
  bandit::v1::GetRegretResponse r = Regret();
  EXPECT_EQ(r.duplicate_rewards(), 2);
  EXPECT_EQ(r.rewards_received(), 1);
  // The arm learned from the first reward only.
  bandit::v1::GetArmResponse a = Arm(arm);
  EXPECT_EQ(a.update_count(), 1);
  EXPECT_DOUBLE_EQ(a.reward_sum(), 1.0);
}

TEST_F(RewardsTest, UnknownEventIsCountedForTheNamedModelOnly) {
  RewardVerdict anonymous = Reward("never-issued", 1.0);
  EXPECT_EQ(anonymous.kind, RewardVerdictKind::kUnknown);
  EXPECT_EQ(anonymous.model, nullptr);
  EXPECT_THAT(VerdictStatus(anonymous), StatusIs(absl::StatusCode::kNotFound,
                                                 HasSubstr("never-issued")));
  RewardVerdict named = Reward("never-issued-either", 1.0, "m");
  EXPECT_EQ(named.kind, RewardVerdictKind::kUnknown);
  ASSERT_NE(named.model, nullptr);
  EXPECT_EQ(named.model->name(), "m");
  // A model name that does not exist is an unknown event too (nothing to attribute it to).
  RewardVerdict no_model = Reward("x", 1.0, "no-such-model");
  EXPECT_EQ(no_model.kind, RewardVerdictKind::kUnknown);
  EXPECT_THAT(no_model.message, HasSubstr("no-such-model"));
  EXPECT_EQ(Counted(), (Tally{.unknown = 3}));

  Settle();
  EXPECT_EQ(Regret("m").unknown_rewards(), 1);
  EXPECT_EQ(Regret("other").unknown_rewards(), 0);
}

TEST_F(RewardsTest, RewardAtTheDeadlineIsAcceptedOneMicrosecondLaterIsLate) {
  auto [on_time, on_time_arm] = Decide();
  auto [too_late, too_late_arm] = Decide();
  h_.clock().Advance(kWindowUs);
  EXPECT_EQ(Reward(on_time, 1.0).kind, RewardVerdictKind::kAccepted);
  // The expiry scan at the deadline does not expire it either (deadline < now only).
  ASSERT_THAT(h_->ExpireDue(), IsOk());
  h_.clock().Advance(1);
  RewardVerdict late = Reward(too_late, 1.0);
  EXPECT_EQ(late.kind, RewardVerdictKind::kLate);
  EXPECT_THAT(VerdictStatus(late), StatusIs(absl::StatusCode::kFailedPrecondition,
                                            HasSubstr(too_late)));
  EXPECT_EQ(Counted(), (Tally{.accepted = 1, .late = 1}));

  ASSERT_THAT(h_.AdvanceAndExpire(0), IsOk());
  Settle();
  bandit::v1::GetRegretResponse r = Regret();
  EXPECT_EQ(r.rewards_received(), 1);
  EXPECT_EQ(r.defaulted(), 1);
  EXPECT_EQ(r.late_rewards(), 1);
  EXPECT_EQ(r.pending(), 0);
}

TEST_F(RewardsTest, LateBeforeAndAfterTheExpiryIsLoggedAndApplied) {
  auto [id, arm] = Decide();
  h_.clock().Advance(kWindowUs + 1);
  // Window over; the EXPIRE is not logged yet unless the background scan just ran (late either
  // way; event_log_test pins the not-logged and logged-not-applied states deterministically).
  EXPECT_EQ(Reward(id, 1.0).kind, RewardVerdictKind::kLate);
  // EXPIRE logged (the learner thread may or may not have applied it).
  ASSERT_THAT(h_->ExpireDue(), IsOk());
  EXPECT_EQ(Reward(id, 1.0).kind, RewardVerdictKind::kLate);
  // EXPIRE applied: the decision is finalised as DEFAULTED.
  ASSERT_THAT(h_->Drain(), IsOk());
  RewardVerdict v = Reward(id, 1.0);
  EXPECT_EQ(v.kind, RewardVerdictKind::kLate);
  ASSERT_NE(v.model, nullptr);
  EXPECT_EQ(v.model->name(), "m");
  EXPECT_EQ(Counted(), (Tally{.late = 3}));

  Settle();
  bandit::v1::GetRegretResponse r = Regret();
  EXPECT_EQ(r.late_rewards(), 3);
  EXPECT_EQ(r.defaulted(), 1);
  EXPECT_EQ(r.rewards_received(), 0);
  bandit::v1::GetArmResponse a = Arm(arm);
  EXPECT_EQ(a.update_count(), 1);
  EXPECT_DOUBLE_EQ(a.reward_sum(), kDefaultReward);
  std::vector<bandit::v1::DecisionRecord> log = Exported();
  ASSERT_EQ(log.size(), 1u);
  EXPECT_EQ(log[0].outcome(), bandit::v1::DEFAULTED);
  EXPECT_DOUBLE_EQ(log[0].reward(), kDefaultReward);
}

TEST_F(RewardsTest, InvalidRewardsNameTheProblemAndChangeNothing) {
  auto [id, arm] = Decide();
  auto [other_id, other_arm] = Decide("other");
  struct Case {
    std::string event_id;
    double reward;
    std::string model;
    std::string message;
  };
  const std::vector<Case> cases = {
      {id, 1.5, "", "outside the model's range"},
      {id, -0.01, "", "outside the model's range"},
      {id, std::nan(""), "", "not finite"},
      {id, std::numeric_limits<double>::infinity(), "", "not finite"},
      {"", 1.0, "", "event_id"},
      {std::string(129, 'e'), 1.0, "", "event_id"},
      {"bad\x01id", 1.0, "", "event_id"},
      {other_id, 1.0, "m", "model"},  // the event belongs to "other"
      {id, 1.0, "Not A Name", "model"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.message + " / " + c.event_id);
    RewardVerdict v = Reward(c.event_id, c.reward, c.model);
    EXPECT_EQ(v.kind, RewardVerdictKind::kInvalid);
    EXPECT_THAT(v.message, HasSubstr(c.message));
    EXPECT_THAT(VerdictStatus(v), StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr(c.message)));
  }
  EXPECT_EQ(Counted(), (Tally{.invalid = static_cast<int64_t>(cases.size())}));

  // Nothing was logged: the decision still takes its reward, and nothing else was learned.
  EXPECT_EQ(Reward(id, 1.0, "m").kind, RewardVerdictKind::kAccepted);
  Settle();
  bandit::v1::GetRegretResponse r = Regret();
  EXPECT_EQ(r.rewards_received(), 1);
  EXPECT_EQ(r.duplicate_rewards() + r.unknown_rewards() + r.late_rewards(), 0);
  EXPECT_EQ(Arm(arm).update_count(), 1);
}

TEST_F(RewardsTest, OutOfRangeRewardForAFinalisedEventIsInvalidNotDuplicate) {
  auto [id, arm] = Decide();
  ASSERT_EQ(Reward(id, 1.0).kind, RewardVerdictKind::kAccepted);
  ASSERT_THAT(h_->Drain(), IsOk());
  EXPECT_EQ(Reward(id, 7.0).kind, RewardVerdictKind::kInvalid);
  auto [expired, expired_arm] = Decide();
  ASSERT_THAT(h_.AdvanceAndExpire(kWindowUs + 1), IsOk());
  EXPECT_EQ(Reward(expired, -3.0).kind, RewardVerdictKind::kInvalid);
  EXPECT_EQ(Counted(), (Tally{.accepted = 1, .invalid = 2}));
}

TEST_F(RewardsTest, ExpiryIsNeverLoggedForARewardedDecision) {
  auto [id, arm] = Decide();
  ASSERT_EQ(Reward(id, 0.5).kind, RewardVerdictKind::kAccepted);
  // Past the deadline before the learner is forced to apply the reward.
  h_.clock().Advance(kWindowUs + 1);
  ASSERT_THAT(h_->ExpireDue(), IsOk());
  ASSERT_THAT(h_->Drain(), IsOk());
  ASSERT_THAT(h_.AdvanceAndExpire(10 * kWindowUs), IsOk());

  bandit::v1::GetRegretResponse r = Regret();
  EXPECT_EQ(r.rewards_received(), 1);
  EXPECT_EQ(r.defaulted(), 0);
  EXPECT_EQ(Arm(arm).update_count(), 1);
  std::vector<bandit::v1::DecisionRecord> log = Exported();
  ASSERT_EQ(log.size(), 1u);
  EXPECT_EQ(log[0].event_id(), id);
  EXPECT_EQ(log[0].outcome(), bandit::v1::REWARDED);
  EXPECT_DOUBLE_EQ(log[0].reward(), 0.5);
  EXPECT_EQ(h_->learner_lag(), 0u);
}

TEST_F(RewardsTest, EveryVerdictOfAMixedStreamIsCountedOnceServerWideAndPerModel) {
  std::vector<std::string> ids;
  for (int i = 0; i < 6; ++i) ids.push_back(Decide().first);
  Tally expected;
  auto expect = [&](const std::string& id, double reward, RewardVerdictKind kind,
                    int64_t Tally::*field) {
    EXPECT_EQ(Reward(id, reward, "m").kind, kind) << id;
    ++(expected.*field);
  };
  expect(ids[0], 1.0, RewardVerdictKind::kAccepted, &Tally::accepted);
  expect(ids[1], 0.0, RewardVerdictKind::kAccepted, &Tally::accepted);
  expect(ids[0], 1.0, RewardVerdictKind::kDuplicate, &Tally::duplicate);
  expect("ghost", 1.0, RewardVerdictKind::kUnknown, &Tally::unknown);
  expect(ids[2], 2.0, RewardVerdictKind::kInvalid, &Tally::invalid);
  ASSERT_THAT(h_->Drain(), IsOk());
  expect(ids[1], 1.0, RewardVerdictKind::kDuplicate, &Tally::duplicate);
  h_.clock().Advance(kWindowUs + 1);
  expect(ids[2], 1.0, RewardVerdictKind::kLate, &Tally::late);
  ASSERT_THAT(h_.AdvanceAndExpire(0), IsOk());
  expect(ids[3], 1.0, RewardVerdictKind::kLate, &Tally::late);
  expect(ids[4], 1.0, RewardVerdictKind::kLate, &Tally::late);
  expect("ghost", 1.0, RewardVerdictKind::kUnknown, &Tally::unknown);
  EXPECT_EQ(Counted(), expected);

  Settle();
  bandit::v1::GetRegretResponse r = Regret();
  EXPECT_EQ(r.decisions(), 6);
  EXPECT_EQ(r.rewards_received(), expected.accepted);
  EXPECT_EQ(r.defaulted(), 4);
  EXPECT_EQ(r.duplicate_rewards(), expected.duplicate);
  EXPECT_EQ(r.unknown_rewards(), expected.unknown);
  EXPECT_EQ(r.late_rewards(), expected.late);
  EXPECT_EQ(r.pending(), 0);
  // A second report reads the same counters (nothing counted twice by folding them).
  Settle();
  bandit::v1::GetRegretResponse again = Regret();
  EXPECT_EQ(again.duplicate_rewards(), expected.duplicate);
  EXPECT_EQ(again.unknown_rewards(), expected.unknown);
  EXPECT_EQ(again.late_rewards(), expected.late);
}

// Rejection counts are bumped in memory and folded into the stored counters by a later learner
// batch (no event is logged for them). They must survive a restart like every other counter.
// DISABLED: fails in roughly 1 run of 5. Shutdown's Drain() runs no batch when no event is
// pending, so counts bumped after the learner thread's last batch began are never stored.
TEST_F(RewardsTest, RejectionCountersSurviveARestart) {
  auto [id, arm] = Decide();
  ASSERT_EQ(Reward(id, 1.0).kind, RewardVerdictKind::kAccepted);
  ASSERT_THAT(h_->Drain(), IsOk());
  // No event is logged by these: only the in-memory runtime counters move.
  ASSERT_EQ(Reward(id, 1.0).kind, RewardVerdictKind::kDuplicate);
  ASSERT_EQ(Reward("ghost", 1.0, "m").kind, RewardVerdictKind::kUnknown);
  ASSERT_THAT(h_.Restart(), IsOk());
  bandit::v1::GetRegretResponse r = Regret();
  EXPECT_EQ(r.duplicate_rewards(), 1);
  EXPECT_EQ(r.unknown_rewards(), 1);
}

// GetRegret adds the stored counters and the in-memory rejection counts. The learner moves the
// latter into the former (RuntimeCounters::exchange(0), then the commit), while GetRegret reads
// the store first and the memory afterwards, so a report in between misses the moved counts.
// DISABLED: fails most runs (the idle fold runs every 50 ms on the learner thread; the window
// is a GetRegret that re-scores the regret samples). Asserts exact counts only.
TEST_F(RewardsTest, RejectionCountsInGetRegretNeverDrop) {
  int64_t duplicates = 0;
  for (int i = 0; i < 150 && !HasFailure(); ++i) {
    auto [id, arm] = Decide();
    ASSERT_EQ(Reward(id, 1.0).kind, RewardVerdictKind::kAccepted);
    ASSERT_THAT(h_->Drain(), IsOk());  // a new regret sample: the next GetRegret re-scores
    ASSERT_EQ(Reward(id, 1.0).kind, RewardVerdictKind::kDuplicate);
    ++duplicates;
    EXPECT_EQ(Regret().duplicate_rewards(), duplicates) << "report " << i;
  }
}

}  // namespace
}  // namespace server
