// What the replicated log's applier relies on in the core (server/replicated/replica.h), on a
// real RocksDB with a manual clock (tests/testutil/core_harness.h), without NATS:
// EventLog::BeginStaging / EndStaging (events into the caller's WriteBatch, undone when its
// commit fails), and the learner's replicated mode (finalised at the event's log time, not at
// the clock when its batch runs).
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace {

using server::RewardVerdictKind;
using testutil::CoreHarness;
using testutil::IsOk;

class StagingTest : public testing::Test {
 protected:
  void SetUp() override {
    // The learner's replicated mode; no replica is attached, so the RPC paths stay embedded.
    h_.config().mutable_replicated_log()->add_nats_urls("nats://127.0.0.1:1");
    server::ApplyConfigDefaults(&h_.config());
    ASSERT_THAT(h_.Open(), IsOk());
    bandit::v1::CreateModelRequest req;
    *req.mutable_spec() = testutil::BasicSpec("m", 2, 60);
    ASSERT_THAT(h_->admin().CreateModel(req).status(), IsOk());
  }
  std::string Choose(const std::string& id) {
    bandit::v1::ChooseResponse resp;
    EXPECT_THAT(h_->decisions().Choose(testutil::MakeChoose("m", {0.5, 1}, {"a", "b"}, id), &resp),
                IsOk());
    return resp.event_id();
  }
  server::CoreContext& c() { return h_->context(); }

  CoreHarness h_;
};

TEST_F(StagingTest, AFailedCommitUndoesTheStagedRewardAndItsSequenceIsAHole) {
  const std::string id = Choose("d1");
  ASSERT_THAT(h_->Drain(), IsOk());
  storage::Batch batch = c().store->NewBatch();
  c().log->BeginStaging(&batch);
  absl::StatusOr<server::RewardVerdict> v =
      c().log->AppendReward(id, 1.0, h_.clock().Now(), c().models, nullptr);
  ASSERT_THAT(v.status(), IsOk());
  EXPECT_EQ(v->kind, RewardVerdictKind::kAccepted);
  EXPECT_LT(c().log->visible_seq(), c().log->end_seq());  // staged: not visible to the learner
  c().log->EndStaging(/*committed=*/false);                // the batch is dropped uncommitted
  EXPECT_EQ(c().log->visible_seq(), c().log->end_seq());
  // The reward never existed: the same reward is accepted again, not a duplicate.
  absl::StatusOr<server::RewardVerdict> again =
      c().log->AppendReward(id, 1.0, h_.clock().Now(), c().models, nullptr);
  ASSERT_THAT(again.status(), IsOk());
  EXPECT_EQ(again->kind, RewardVerdictKind::kAccepted);
  ASSERT_THAT(h_->Drain(), IsOk());
  absl::StatusOr<bandit::v1::GetRegretResponse> r = h_->reports().GetRegret(
      [] { bandit::v1::GetRegretRequest q; q.set_model("m"); return q; }());
  ASSERT_THAT(r.status(), IsOk());
  EXPECT_EQ(r->rewards_received(), 1);
}

TEST_F(StagingTest, CommittedStagedEventsAreLearnedAndFinalisedAtTheirLogTime) {
  const std::string id = Choose("d2");
  ASSERT_THAT(h_->Drain(), IsOk());
  const int64_t log_time = h_.clock().Now() + 1'000'000;  // the log clock at the record
  storage::Batch batch = c().store->NewBatch();
  c().log->BeginStaging(&batch);
  absl::StatusOr<server::RewardVerdict> v =
      c().log->AppendReward(id, 1.0, log_time, c().models, nullptr);
  ASSERT_THAT(v.status(), IsOk());
  ASSERT_EQ(v->kind, RewardVerdictKind::kAccepted);
  batch.SetReplicaCursor(7, log_time);
  const absl::Status committed = c().store->Commit(batch);
  c().log->EndStaging(committed.ok());
  ASSERT_THAT(committed, IsOk());
  // The learner runs much later by this replica's clock; the outcome keeps the log time.
  h_.clock().Advance(30'000'000);
  ASSERT_THAT(h_->Drain(), IsOk());
  absl::StatusOr<std::optional<storage::OutcomeRecord>> o = c().store->GetOutcome(id);
  ASSERT_THAT(o.status(), IsOk());
  ASSERT_TRUE(o->has_value());
  EXPECT_EQ((*o)->finalize_time_us(), log_time);
  absl::StatusOr<storage::Store::ReplicaCursor> cursor = c().store->GetReplicaCursor();
  ASSERT_THAT(cursor.status(), IsOk());
  EXPECT_EQ(cursor->stream_sequence, 7u);
  EXPECT_EQ(cursor->log_clock_us, log_time);
  // And a second reward is judged against the committed state: duplicate.
  absl::StatusOr<server::RewardVerdict> dup =
      c().log->AppendReward(id, 0.0, log_time, c().models, nullptr);
  ASSERT_THAT(dup.status(), IsOk());
  EXPECT_EQ(dup->kind, RewardVerdictKind::kDuplicate);
}

}  // namespace
