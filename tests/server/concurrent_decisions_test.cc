// Decisions are written outside the event log's lock (so concurrent callers share RocksDB's
// group commit) and may commit out of sequence order; the learner must still apply each exactly
// once, and a client event id used by two callers at once must be accepted exactly once.
#include <atomic>
#include <string>
#include <thread>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "absl/strings/str_cat.h"
#include "server/bandit_core.h"
#include "server/event_log.h"
#include "server/rewards.h"
#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testutil::IsOk;

TEST(ConcurrentDecisionsTest, EveryDecisionIsLearnedOnceAndAReusedIdIsAcceptedOnce) {
  testutil::CoreHarness h;
  ASSERT_THAT(h.Open(), IsOk());
  bandit::v1::CreateModelRequest create;
  *create.mutable_spec() = testutil::BasicSpec("c", 1);
  ASSERT_THAT(h->admin().CreateModel(create).status(), IsOk());

  constexpr int kThreads = 4, kPerThread = 300;
  std::atomic<int> ok{0}, reused_ok{0}, reused_exists{0}, other_errors{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < kPerThread; ++i) {
        bandit::v1::ChooseResponse resp;
        // Every thread also tries the same shared id once per round.
        const absl::Status shared = h->decisions().Choose(
            testutil::MakeChoose("c", {0.5}, {"a", "b"}, absl::StrCat("shared-", i)), &resp);
        if (shared.ok()) {
          reused_ok.fetch_add(1);
        } else if (absl::IsAlreadyExists(shared)) {
          reused_exists.fetch_add(1);
        } else {
          other_errors.fetch_add(1);
        }
        const absl::Status own = h->decisions().Choose(
            testutil::MakeChoose("c", {0.5}, {"a", "b"}, absl::StrCat("t", t, "-", i)), &resp);
        (own.ok() ? ok : other_errors).fetch_add(1);
      }
    });
  }
  for (std::thread& t : threads) t.join();
  EXPECT_EQ(other_errors.load(), 0);
  EXPECT_EQ(ok.load(), kThreads * kPerThread);
  EXPECT_EQ(reused_ok.load(), kPerThread) << "each shared id is accepted exactly once";
  EXPECT_EQ(reused_exists.load(), (kThreads - 1) * kPerThread);

  ASSERT_THAT(h->Drain(), IsOk());
  EXPECT_EQ(h->learner_lag(), 0u);
  int64_t learned = 0;
  for (const char* arm : {"a", "b"}) {
    bandit::v1::GetArmRequest req;
    req.set_model("c");
    req.set_arm_id(arm);
    absl::StatusOr<bandit::v1::GetArmResponse> r = h->reports().GetArm(req);
    ASSERT_THAT(r.status(), IsOk());
    learned += r->update_count();
  }
  EXPECT_EQ(learned, kThreads * kPerThread + kPerThread) << "every decision learned once";
  bandit::v1::GetRegretRequest rr;
  rr.set_model("c");
  absl::StatusOr<bandit::v1::GetRegretResponse> regret = h->reports().GetRegret(rr);
  ASSERT_THAT(regret.status(), IsOk());
  EXPECT_EQ(regret->decisions(), kThreads * kPerThread + kPerThread);
  EXPECT_EQ(regret->pending(), kThreads * kPerThread + kPerThread);
}

// Rewards are written outside the lock too: of several callers rewarding the same decision at
// once exactly one is accepted and the others are duplicates (a duplicate waits for the
// accepted write's outcome), every accepted reward is applied once, and the sum the arms learned
// equals the sum of the accepted rewards.
TEST(ConcurrentDecisionsTest, ConcurrentRewardsOfOneDecisionAcceptOneAndLearnItOnce) {
  testutil::CoreHarness h;
  ASSERT_THAT(h.Open(), IsOk());
  bandit::v1::CreateModelRequest create;
  *create.mutable_spec() = testutil::BasicSpec("c", 1);
  ASSERT_THAT(h->admin().CreateModel(create).status(), IsOk());
  constexpr int kDecisions = 400, kThreads = 4;
  std::vector<std::string> ids;
  for (int i = 0; i < kDecisions; ++i) {
    bandit::v1::ChooseResponse resp;
    ASSERT_THAT(h->decisions().Choose(testutil::MakeChoose("c", {0.5}, {"a", "b"}), &resp), IsOk());
    ids.push_back(resp.event_id());
  }
  std::atomic<int> accepted{0}, duplicate{0}, other{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t) {
    threads.emplace_back([&, t] {
      for (int i = 0; i < kDecisions; ++i) {
        bandit::v1::RewardRequest req;
        req.set_event_id(ids[(i + t) % kDecisions]);  // each id rewarded by every thread
        req.set_reward(1.0);
        absl::StatusOr<RewardVerdict> v = h->rewards().Reward(req);
        if (!v.ok()) {
          other.fetch_add(1);
        } else if (v->kind == RewardVerdictKind::kAccepted) {
          accepted.fetch_add(1);
        } else if (v->kind == RewardVerdictKind::kDuplicate) {
          duplicate.fetch_add(1);
        } else {
          other.fetch_add(1);
        }
      }
    });
  }
  for (std::thread& t : threads) t.join();
  EXPECT_EQ(other.load(), 0);
  EXPECT_EQ(accepted.load(), kDecisions) << "each decision's reward accepted exactly once";
  EXPECT_EQ(duplicate.load(), (kThreads - 1) * kDecisions);
  ASSERT_THAT(h->Drain(), IsOk());
  bandit::v1::GetRegretRequest rr;
  rr.set_model("c");
  absl::StatusOr<bandit::v1::GetRegretResponse> regret = h->reports().GetRegret(rr);
  ASSERT_THAT(regret.status(), IsOk());
  EXPECT_EQ(regret->rewards_received(), kDecisions);
  EXPECT_EQ(regret->pending(), 0);
}

}  // namespace
}  // namespace server
