// What the replicated log's applier relies on for model import and task groups
// (server/replicated/replica.h, "ImportModel in chunks", "Task groups on the log"), on a real
// RocksDB with a manual clock (tests/testutil/core_harness.h), without NATS:
//   - the buffered chunk rows (Store::ScanReplicaImportChunks) round-trip and are deleted with
//     the import in the import's own WriteBatch, together with the applier's cursor;
//   - a state refusal of ApplyImportModel / ApplyCreateGroup writes nothing (not even `also`);
//   - Rewards::JudgeReward while staging finds a task's row of a group decision, and refuses a
//     group decision's reward that names no task, as the embedded Reward does.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Core>
#include <vector>

#include "bandit/posterior.h"
#include "server/task_groups.h"
#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace {

namespace v1 = ::bandit::v1;
using server::RewardVerdictKind;
using testutil::CoreHarness;
using testutil::IsOk;

class AdminApplyTest : public testing::Test {
 protected:
  void SetUp() override {
    // The learner's replicated mode; no replica is attached, so the RPC paths stay embedded.
    h_.config().mutable_replicated_log()->add_nats_urls("nats://127.0.0.1:1");
    server::ApplyConfigDefaults(&h_.config());
    ASSERT_THAT(h_.Open(), IsOk());
  }
  server::CoreContext& c() { return h_->context(); }
  std::vector<storage::ReplicaImportChunk> Chunks() {
    std::vector<storage::ReplicaImportChunk> out;
    EXPECT_THAT(c().store->ScanReplicaImportChunks([&](const storage::ReplicaImportChunk& ch) {
      out.push_back(ch);
      return true;
    }),
                IsOk());
    return out;
  }

  CoreHarness h_;
};

v1::ImportModelRequest ImportOf(const v1::ModelSpec& spec, bool create) {
  v1::ImportModelRequest req;
  req.set_create(create);
  req.mutable_snapshot()->set_format_version(1);
  *req.mutable_snapshot()->mutable_spec() = spec;
  bandit::Posterior p(spec.context_dim() + 1, bandit::PosteriorOptions{});
  Eigen::VectorXd x(spec.context_dim() + 1);
  x.setOnes();
  p.Update(x, 0.75);
  v1::ArmSnapshot* arm = req.mutable_snapshot()->add_arms();
  arm->set_arm_id("a");
  arm->set_posterior(p.Encode());
  return req;
}

TEST_F(AdminApplyTest, ImportChunkRowsRoundTripAndLeaveWithTheImportInItsBatch) {
  const std::string a = "0123456789abcdef0123456789abcdef", b = "fedcba9876543210fedcba9876543210";
  storage::Batch batch = c().store->NewBatch();
  batch.PutReplicaImportChunk({a, 0, 3, 10, std::string("x\0y", 3)});
  batch.PutReplicaImportChunk({b, 0, 2, 11, "other"});
  batch.PutReplicaImportChunk({a, 1, 3, 12, ""});
  batch.SetReplicaCursor(12, 5);
  ASSERT_THAT(c().store->Commit(batch), IsOk());
  std::vector<storage::ReplicaImportChunk> rows = Chunks();
  ASSERT_EQ(rows.size(), 3u);  // by import id, then index
  EXPECT_EQ(rows[0].import_id, a);
  EXPECT_EQ(rows[0].index, 0u);
  EXPECT_EQ(rows[0].count, 3u);
  EXPECT_EQ(rows[0].sequence, 10u);
  EXPECT_EQ(rows[0].data, std::string("x\0y", 3));
  EXPECT_EQ(rows[1].import_id, a);
  EXPECT_EQ(rows[1].index, 1u);
  EXPECT_EQ(rows[1].data, "");
  EXPECT_EQ(rows[2].import_id, b);

  // The import applies with the cursor and the deletion of its rows in its own batch.
  bool hooked = false;
  absl::StatusOr<v1::ImportModelResponse> resp = h_->admin().ApplyImportModel(
      ImportOf(testutil::BasicSpec("m", 2, 60), /*create=*/true), [&](storage::Batch& b2) {
        b2.SetReplicaCursor(13, 6);
        b2.DeleteReplicaImport(a, 2);
        hooked = true;
      });
  ASSERT_THAT(resp, IsOk());
  EXPECT_TRUE(hooked);
  EXPECT_EQ(resp->arms_imported(), 1);
  rows = Chunks();
  ASSERT_EQ(rows.size(), 1u);
  EXPECT_EQ(rows[0].import_id, b);
  absl::StatusOr<storage::Store::ReplicaCursor> cursor = c().store->GetReplicaCursor();
  ASSERT_THAT(cursor, IsOk());
  EXPECT_EQ(cursor->stream_sequence, 13u);

  // Refusals that need state write nothing, `also` included (the applier then commits the
  // cursor itself).
  hooked = false;
  absl::StatusOr<v1::ImportModelResponse> missing = h_->admin().ApplyImportModel(
      ImportOf(testutil::BasicSpec("nowhere", 2, 60), /*create=*/false),
      [&](storage::Batch&) { hooked = true; });
  EXPECT_TRUE(absl::IsNotFound(missing.status())) << missing.status();
  // (No arms, so the request is valid on its own; the stored model's ridge_lambda is 1.)
  v1::ImportModelRequest other = ImportOf(testutil::BasicSpec("m", 2, 60), true);
  other.mutable_snapshot()->mutable_spec()->set_ridge_lambda(2.0);
  other.mutable_snapshot()->clear_arms();
  absl::StatusOr<v1::ImportModelResponse> immutable =
      h_->admin().ApplyImportModel(other, [&](storage::Batch&) { hooked = true; });
  EXPECT_TRUE(absl::IsInvalidArgument(immutable.status())) << immutable.status();
  v1::CreateGroupRequest g;
  g.mutable_group()->set_name("g");
  g.mutable_group()->add_tasks("nowhere");
  EXPECT_TRUE(absl::IsNotFound(
      h_->groups().ApplyCreateGroup(g, [&](storage::Batch&) { hooked = true; }).status()));
  EXPECT_FALSE(hooked);
}

TEST_F(AdminApplyTest, StagedRewardsFindTheNamedTasksRowOfAGroupDecision) {
  for (const char* name : {"t1", "t2"}) {
    v1::CreateModelRequest req;
    *req.mutable_spec() = testutil::BasicSpec(name, 2, 60);
    ASSERT_THAT(h_->admin().CreateModel(req), IsOk());
  }
  v1::CreateGroupRequest g;
  g.mutable_group()->set_name("g");
  g.mutable_group()->add_tasks("t1");
  g.mutable_group()->add_tasks("t2");
  bool hooked = false;
  ASSERT_THAT(h_->groups().ApplyCreateGroup(g, [&](storage::Batch&) { hooked = true; }), IsOk());
  EXPECT_TRUE(hooked);
  v1::ChooseResponse resp;
  ASSERT_THAT(h_->decisions().Choose(testutil::MakeChoose("t1", {0.5, 1}, {"a", "b"}, "e1"), &resp),
              IsOk());
  ASSERT_EQ(resp.group(), "g");
  ASSERT_THAT(h_->Drain(), IsOk());
  std::shared_ptr<const server::ModelState> t2 = c().models.ByName("t2");
  ASSERT_NE(t2, nullptr);

  storage::Batch batch = c().store->NewBatch();
  c().log->BeginStaging(&batch);
  absl::StatusOr<server::RewardVerdict> unnamed = h_->rewards().JudgeReward("e1", 1.0, nullptr);
  absl::StatusOr<server::RewardVerdict> named = h_->rewards().JudgeReward("e1", 1.0, t2);
  absl::StatusOr<server::RewardVerdict> again = h_->rewards().JudgeReward("e1", 0.0, t2);
  batch.SetReplicaCursor(3, h_.clock().Now());
  const absl::Status committed = c().store->Commit(batch);
  c().log->EndStaging(committed.ok());
  ASSERT_THAT(committed, IsOk());
  ASSERT_THAT(unnamed, IsOk());
  EXPECT_EQ(unnamed->kind, RewardVerdictKind::kInvalid);
  EXPECT_THAT(unnamed->message, testing::HasSubstr("task group \"g\""));
  ASSERT_THAT(named, IsOk());
  EXPECT_EQ(named->kind, RewardVerdictKind::kAccepted);
  ASSERT_THAT(again, IsOk());
  EXPECT_EQ(again->kind, RewardVerdictKind::kDuplicate);
  ASSERT_THAT(h_->Drain(), IsOk());
  absl::StatusOr<std::optional<storage::OutcomeRecord>> o =
      c().store->GetOutcome(server::GroupRowId("e1", t2->id()));
  ASSERT_THAT(o, IsOk());
  EXPECT_TRUE(o->has_value());  // t2's row was rewarded, t1's is still pending
  absl::StatusOr<std::optional<storage::PendingDecision>> p1 =
      c().store->GetPending(server::GroupRowId("e1", c().models.ByName("t1")->id()));
  ASSERT_THAT(p1, IsOk());
  EXPECT_TRUE(p1->has_value());
}

}  // namespace
