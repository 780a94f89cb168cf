// The regret estimator's state across a restart with an unapplied log tail (what a SIGKILL
// between a reward's log write and the learner's batch leaves): BanditCore::Create drains the
// tail, and the samples those events finalise must be stored finalised, so the restarted
// server's estimate (point, interval, recent rate) equals that of a server that applied the
// same events while running. Reference: the same decisions and rewards on a second core that
// never crashed. (Found on replicas, tests/integration/replicated_test.cc: the killed one's
// cumulative_regret_lo differed while posteriors and counters were identical.)
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <memory>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "bandit/v1/bandit.pb.h"
#include "storage/store.h"
#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testutil::IsOk;

constexpr int kDecisions = 80;

// Decisions d0..d{n-1} on a fresh model "m"; returns the chosen arm of each. Each decision is
// learned (imputed reward) before the next is made, so the choices are a function of the seed
// and the event ids only, not of how far the learner thread got meanwhile (it is the same on
// both cores only that way: 2 runs in 12 chose differently without it).
std::vector<std::string> Decide(testutil::CoreHarness& h) {
  bandit::v1::CreateModelRequest create;
  *create.mutable_spec() = testutil::BasicSpec("m", 2, 600);
  EXPECT_THAT(h->admin().CreateModel(create), IsOk());
  std::vector<std::string> chosen;
  for (int i = 0; i < kDecisions; ++i) {
    bandit::v1::ChooseResponse resp;
    EXPECT_THAT(h->decisions().Choose(testutil::MakeChoose("m", {0.1 * (i % 10), 1.0},
                                                           {"a", "b", "c"}, absl::StrCat("d", i)),
                                      &resp),
                IsOk());
    chosen.push_back(resp.arm_id());
    EXPECT_THAT(h->Drain(), IsOk());
  }
  return chosen;
}

// Every other decision is rewarded; "a" pays, the others do not (residuals the interval's bias
// term sees, so a sample left pending changes the interval).
double RewardOf(const std::string& arm) { return arm == "a" ? 1.0 : 0.0; }

bandit::v1::GetRegretResponse Regret(testutil::CoreHarness& h) {
  bandit::v1::GetRegretRequest req;
  req.set_model("m");
  absl::StatusOr<bandit::v1::GetRegretResponse> r = h->reports().GetRegret(req);
  EXPECT_THAT(r, IsOk());
  return r.value_or(bandit::v1::GetRegretResponse());
}

TEST(RegretRestoreTest, SamplesFinalisedByTheTailAppliedAtStartAreStoredFinalised) {
  testutil::CoreHarness running, crashed;
  ASSERT_THAT(running.Open(), IsOk());
  ASSERT_THAT(crashed.Open(), IsOk());
  const std::vector<std::string> chosen = Decide(running);
  ASSERT_EQ(Decide(crashed), chosen);  // decisions are reproducible from (seed, event id)

  // The reference learns the rewards while running, then restarts cleanly.
  for (int i = 0; i < kDecisions; i += 2) {
    bandit::v1::RewardRequest req;
    req.set_event_id(absl::StrCat("d", i));
    req.set_reward(RewardOf(chosen[i]));
    ASSERT_THAT(running->rewards().Reward(req), IsOk());
  }
  ASSERT_THAT(running->Drain(), IsOk());
  ASSERT_THAT(running.Restart(), IsOk());

  // The other has the same rewards in its log but not applied: what a crash right after
  // the rewards' log writes leaves (written behind the server's back while it is down).
  const uint64_t model_id = crashed->models().front()->id();
  crashed.Close();
  {
    storage::StoreOptions so;
    so.path = crashed.config().data_dir();
    absl::StatusOr<std::unique_ptr<storage::Store>> store = storage::Store::Open(so);
    ASSERT_THAT(store, IsOk());
    absl::StatusOr<uint64_t> end = (*store)->EndOfEvents();
    ASSERT_THAT(end, IsOk());
    absl::StatusOr<uint64_t> cursor = (*store)->GetLearnerCursor();
    ASSERT_THAT(cursor, IsOk());
    uint64_t seq = std::max(*end, *cursor);
    storage::Batch batch = (*store)->NewBatch();
    for (int i = 0; i < kDecisions; i += 2) {
      storage::LogEvent e;
      e.set_type(bandit::storage::v1::REWARD);
      e.set_event_id(absl::StrCat("d", i));
      e.set_model_id(model_id);
      e.set_reward(RewardOf(chosen[i]));
      e.set_time_us(crashed.clock().Now());
      batch.PutEvent(seq++, e);
    }
    ASSERT_THAT((*store)->Commit(batch), IsOk());
  }
  ASSERT_THAT(crashed.Open(), IsOk());  // applies the tail before serving
  // Compared from what each stored: a clean restart of both. (Right after the start the arm
  // cache holds the tail's incrementally updated A^-1, which differs from the refactorised one
  // in the last bits: the estimate then agrees to ~1e-12 only. Replicas store canonical arms,
  // LearnerBatch::ForReplicatedLog.)
  ASSERT_THAT(crashed.Restart(), IsOk());

  const bandit::v1::GetRegretResponse want = Regret(running), got = Regret(crashed);
  EXPECT_EQ(got.rewards_received(), kDecisions / 2);
  EXPECT_EQ(got.rewards_received(), want.rewards_received());
  EXPECT_EQ(got.cumulative_regret(), want.cumulative_regret());
  EXPECT_EQ(got.cumulative_regret_lo(), want.cumulative_regret_lo());
  EXPECT_EQ(got.cumulative_regret_hi(), want.cumulative_regret_hi());
  EXPECT_EQ(got.recent_regret_rate(), want.recent_regret_rate());
  EXPECT_EQ(got.recent_regret_rate_lo(), want.recent_regret_rate_lo());
  EXPECT_EQ(got.recent_regret_rate_hi(), want.recent_regret_rate_hi());
}

}  // namespace
}  // namespace server
