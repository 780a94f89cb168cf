// server::EventLog alone on a real Store, with no learner consuming it, so the "logged but not
// applied yet" states are reached deterministically: verdicts against in-flight rewards and
// expiries, the reward-window boundary, the order of the checks, the lag limit, client event id
// reuse, and Recover rebuilding the in-flight sets.
#include "server/event_log.h"

#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <string>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "bandit/regret.h"
#include "bandit/v1/bandit.pb.h"
#include "server/model_registry.h"
#include "spec/model_spec.h"
#include "storage/store.h"
#include "tests/testutil/fault_env.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testing::AllOf;
using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;

constexpr uint64_t kModelId = 7;
constexpr int64_t kDecisionUs = 1'000'000'000;
constexpr int64_t kWindowUs = 5'000'000;
constexpr int64_t kDeadlineUs = kDecisionUs + kWindowUs;

std::shared_ptr<const ModelState> MakeState(uint64_t id, const std::string& name) {
  bandit::v1::Model model;
  model.mutable_spec()->set_name(name);
  model.mutable_spec()->set_context_dim(2);
  spec::ApplySpecDefaults(model.mutable_spec());
  model.set_version(1);
  return MakeModelState(id, model, bandit::RegretOptions{}, nullptr);
}

class EventLogTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/event_log_test-XXXXXX";
    ASSERT_NE(mkdtemp(tmpl), nullptr);
    root_ = tmpl;
    absl::StatusOr<std::unique_ptr<storage::Store>> s =
        storage::Store::Open(storage::StoreOptions{.path = root_ + "/db"});
    ASSERT_THAT(s, IsOk());
    store_ = *std::move(s);
    model_ = MakeState(kModelId, "m");
    models_.Put(model_);
    NewLog();
  }
  void TearDown() override {
    log_.reset();
    store_.reset();
    std::error_code ec;
    std::filesystem::remove_all(root_, ec);
  }

  // A fresh EventLog over the same store, recovered (as after a restart).
  void NewLog(int64_t max_lag = 1000) {
    log_ = std::make_unique<EventLog>(store_.get(), max_lag);
    ASSERT_THAT(log_->Recover(), IsOk());
  }

  static storage::PendingDecision Pending(const std::string& event_id, uint64_t model_id = kModelId) {
    storage::PendingDecision p;
    p.set_model_id(model_id);
    p.set_model("m");
    p.set_event_id(event_id);
    p.set_decision_time_us(kDecisionUs);
    p.set_deadline_us(kDeadlineUs);
    p.add_context(0.5);
    p.add_context(-1.0);
    p.add_candidate_arms("a");
    p.set_chosen_index(0);
    p.set_propensity(1.0);
    p.set_model_version(1);
    return p;
  }

  RewardVerdict Reward(const std::string& id, double reward, int64_t now_us = kDecisionUs,
                       const ModelState* expected = nullptr) {
    absl::StatusOr<RewardVerdict> v = log_->AppendReward(id, reward, now_us, models_, expected);
    EXPECT_THAT(v, IsOk());
    return v.ok() ? *std::move(v) : RewardVerdict{};
  }

  // Whether an EXPIRE was logged.
  bool Expire(const std::string& id, int64_t now_us) {
    absl::StatusOr<bool> logged = log_->AppendExpire(id, kModelId, now_us);
    EXPECT_THAT(logged, IsOk());
    return logged.value_or(false);
  }

  std::string root_;
  std::unique_ptr<storage::Store> store_;
  ModelRegistry models_;
  std::shared_ptr<const ModelState> model_;
  std::unique_ptr<EventLog> log_;
};

TEST_F(EventLogTest, AcceptedRewardIsLoggedOnceAndBlocksItsExpiry) {
  ASSERT_THAT(log_->AppendDecision(Pending("e1"), /*client_id=*/true), IsOk());
  EXPECT_EQ(log_->end_seq(), 1u);
  RewardVerdict v = Reward("e1", 1.0);
  EXPECT_EQ(v.kind, RewardVerdictKind::kAccepted);
  EXPECT_EQ(v.model, model_);
  EXPECT_EQ(log_->end_seq(), 2u);
  // Not applied yet: still a duplicate, and nothing more is logged.
  EXPECT_EQ(Reward("e1", 0.0).kind, RewardVerdictKind::kDuplicate);
  EXPECT_EQ(log_->end_seq(), 2u);
  // The window ends: no EXPIRE for a decision with a logged reward.
  EXPECT_FALSE(Expire("e1", kDeadlineUs + 1));
  EXPECT_EQ(log_->end_seq(), 2u);
  // Still a duplicate after the deadline (not late).
  EXPECT_EQ(Reward("e1", 1.0, kDeadlineUs + 1).kind, RewardVerdictKind::kDuplicate);
}

TEST_F(EventLogTest, LoggedExpiryMakesLaterRewardsLateAndIsLoggedOnce) {
  ASSERT_THAT(log_->AppendDecision(Pending("e1"), true), IsOk());
  EXPECT_TRUE(Expire("e1", kDeadlineUs + 1));
  EXPECT_FALSE(Expire("e1", kDeadlineUs + 2));
  EXPECT_EQ(log_->end_seq(), 2u);
  // Logged but not applied: late, even with a clock reading inside the window.
  RewardVerdict v = Reward("e1", 1.0, kDeadlineUs);
  EXPECT_EQ(v.kind, RewardVerdictKind::kLate);
  EXPECT_THAT(v.message, HasSubstr("e1"));
  EXPECT_EQ(log_->end_seq(), 2u);
}

TEST_F(EventLogTest, RewardAtTheDeadlineIsAcceptedOneMicrosecondAfterIsLate) {
  ASSERT_THAT(log_->AppendDecision(Pending("on-time"), true), IsOk());
  ASSERT_THAT(log_->AppendDecision(Pending("late"), true), IsOk());
  EXPECT_EQ(Reward("on-time", 1.0, kDeadlineUs).kind, RewardVerdictKind::kAccepted);
  EXPECT_EQ(Reward("late", 1.0, kDeadlineUs + 1).kind, RewardVerdictKind::kLate);
  EXPECT_EQ(log_->end_seq(), 3u);  // two decisions and one reward
}

TEST_F(EventLogTest, RangeAndModelAreCheckedBeforeDuplicateAndLate) {
  ASSERT_THAT(log_->AppendDecision(Pending("e1"), true), IsOk());
  ASSERT_EQ(Reward("e1", 1.0).kind, RewardVerdictKind::kAccepted);
  RewardVerdict out_of_range = Reward("e1", 1.5);
  EXPECT_EQ(out_of_range.kind, RewardVerdictKind::kInvalid);
  EXPECT_THAT(out_of_range.message, HasSubstr("outside the model's range [0, 1]"));
  EXPECT_EQ(Reward("e1", -1.0, kDeadlineUs + 1).kind, RewardVerdictKind::kInvalid);

  std::shared_ptr<const ModelState> other = MakeState(kModelId + 1, "other");
  models_.Put(other);
  RewardVerdict wrong_model = Reward("e1", 1.0, kDecisionUs, other.get());
  EXPECT_EQ(wrong_model.kind, RewardVerdictKind::kInvalid);
  EXPECT_THAT(wrong_model.message, HasSubstr("does not belong to model \"other\""));
  // The right expected model passes the check.
  EXPECT_EQ(Reward("e1", 1.0, kDecisionUs, model_.get()).kind, RewardVerdictKind::kDuplicate);
  EXPECT_EQ(log_->end_seq(), 2u);
}

TEST_F(EventLogTest, UnknownEventAndDeletedModelAreUnknown) {
  RewardVerdict unknown = Reward("nobody", 1.0);
  EXPECT_EQ(unknown.kind, RewardVerdictKind::kUnknown);
  EXPECT_EQ(unknown.model, nullptr);
  // A pending decision whose model is no longer registered.
  ASSERT_THAT(log_->AppendDecision(Pending("orphan", kModelId + 5), true), IsOk());
  RewardVerdict orphan = Reward("orphan", 1.0);
  EXPECT_EQ(orphan.kind, RewardVerdictKind::kUnknown);
  EXPECT_THAT(orphan.message, HasSubstr("deleted"));
  EXPECT_EQ(log_->end_seq(), 1u);
}

TEST_F(EventLogTest, ReusedClientEventIdIsAlreadyExistsAndLogsNothing) {
  ASSERT_THAT(log_->AppendDecision(Pending("e1"), true), IsOk());
  EXPECT_THAT(log_->AppendDecision(Pending("e1"), true),
              StatusIs(absl::StatusCode::kAlreadyExists, HasSubstr("event_id \"e1\"")));
  EXPECT_EQ(log_->end_seq(), 1u);
}

TEST_F(EventLogTest, AppendsAreResourceExhaustedWhileTheLearnerLagsAndLogNothing) {
  NewLog(/*max_lag=*/2);
  ASSERT_THAT(log_->AppendDecision(Pending("e1"), true), IsOk());
  ASSERT_THAT(log_->AppendDecision(Pending("e2"), true), IsOk());
  EXPECT_THAT(log_->AppendDecision(Pending("e3"), true),
              StatusIs(absl::StatusCode::kResourceExhausted,
                       AllOf(HasSubstr("max_learner_lag (2)"), HasSubstr("behind"))));
  EXPECT_THAT(log_->AppendReward("e1", 1.0, kDecisionUs, models_, nullptr),
              StatusIs(absl::StatusCode::kResourceExhausted, HasSubstr("behind")));
  EXPECT_EQ(log_->end_seq(), 2u);
  // The reward was not taken: once the learner caught up it is accepted.
  log_->MarkApplied(2, {});
  EXPECT_EQ(Reward("e1", 1.0).kind, RewardVerdictKind::kAccepted);
}

TEST_F(EventLogTest, RecoverRebuildsTheInFlightRewardsAndExpiries) {
  ASSERT_THAT(log_->AppendDecision(Pending("rewarded"), true), IsOk());
  ASSERT_THAT(log_->AppendDecision(Pending("expired"), true), IsOk());
  ASSERT_EQ(Reward("rewarded", 1.0).kind, RewardVerdictKind::kAccepted);
  ASSERT_TRUE(Expire("expired", kDeadlineUs + 1));
  NewLog();
  EXPECT_EQ(log_->end_seq(), 4u);
  EXPECT_EQ(log_->applied_seq(), 0u);
  EXPECT_EQ(Reward("rewarded", 1.0).kind, RewardVerdictKind::kDuplicate);
  EXPECT_FALSE(Expire("rewarded", kDeadlineUs + 1));
  EXPECT_EQ(Reward("expired", 1.0, kDecisionUs).kind, RewardVerdictKind::kLate);
  EXPECT_EQ(log_->end_seq(), 4u);
}

// Rewards are written outside the lock at a reserved sequence number: a failed write leaves a
// hole (visible to the learner, so it is read past) and undoes the reward's mark, so the
// decision can still be rewarded (or expire) and a retry is accepted, not a duplicate.
TEST_F(EventLogTest, FailedRewardWriteLeavesAHoleAndARetryIsAccepted) {
  testutil::FaultInjectionEnv faults;
  log_.reset();
  store_.reset();
  storage::StoreOptions options{.path = root_ + "/faulty"};
  options.env = faults.env();
  absl::StatusOr<std::unique_ptr<storage::Store>> s = storage::Store::Open(options);
  ASSERT_THAT(s, IsOk());
  store_ = *std::move(s);
  NewLog();
  ASSERT_THAT(log_->AppendDecision(Pending("e1"), true), IsOk());
  faults.FailWrites(testutil::WriteFault::kIOError);
  absl::StatusOr<RewardVerdict> failed = log_->AppendReward("e1", 1.0, kDecisionUs, models_, nullptr);
  EXPECT_THAT(failed.status(), StatusIs(absl::StatusCode::kUnavailable, ::testing::_));
  faults.ClearFaults();
  EXPECT_EQ(log_->end_seq(), 2u) << "the failed write's sequence number is not reused";
  EXPECT_EQ(log_->visible_seq(), 2u) << "and is not in flight: a hole";
  EXPECT_EQ(Reward("e1", 1.0).kind, RewardVerdictKind::kAccepted) << "the mark was undone";
  EXPECT_EQ(Reward("e1", 0.0).kind, RewardVerdictKind::kDuplicate);
  EXPECT_FALSE(Expire("e1", kDeadlineUs + 1));
  std::vector<uint64_t> seqs;
  ASSERT_THAT(store_->ScanEvents(0, 100,
                                 [&](uint64_t seq, const storage::LogEvent&) {
                                   seqs.push_back(seq);
                                   return true;
                                 })
                  .status(),
              IsOk());
  EXPECT_THAT(seqs, ::testing::ElementsAre(0u, 2u));
  NewLog();  // the hole survives a restart as a hole
  EXPECT_EQ(log_->end_seq(), 3u);
  EXPECT_EQ(Reward("e1", 1.0).kind, RewardVerdictKind::kDuplicate);
  log_.reset();
  store_.reset();  // before `faults`, which the store's env points into
}

}  // namespace
}  // namespace server
