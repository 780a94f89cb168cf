// Load shedding against the real server: with a tiny limit (--max_reward_streams=1) a call past
// it is refused with RESOURCE_EXHAUSTED naming the limit, nothing it carried is applied, and
// calls are admitted again once the load goes away; a bad limit in the config refuses to start,
// naming the field. The unary classes (max_inflight_choose, ...) are pinned through the same
// adapter in tests/server/admission_test.cc, where the test can hold the slots itself.
//
// Deterministic: the test holds a stream open (its slot stays taken until the server reports the
// call done), waits for the learner with Drain, never on a clock.
#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <stdlib.h>

#include <filesystem>
#include <fstream>
#include <memory>
#include <string>

#include "tests/integration/server_harness.h"
#include "tests/testutil/status_matchers.h"

namespace integration {
namespace {

namespace v1 = ::bandit::v1;
using ::testing::AllOf;
using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;

constexpr int kDecisions = 6;

std::string EventId(int i) { return "ov-" + std::to_string(i); }

v1::RewardRequest RewardFor(int i) {
  v1::RewardRequest req;
  req.set_model("ov");
  req.set_event_id(EventId(i));
  req.set_reward(1.0);
  return req;
}

class OverloadTest : public ::testing::Test {
 protected:
  void SetUp() override {
    absl::StatusOr<std::unique_ptr<ServerHarness>> started =
        ServerHarness::Start({.extra_flags = {"--max_reward_streams=1"}});
    ASSERT_THAT(started, IsOk());
    server_ = *std::move(started);
    v1::CreateModelRequest create;
    create.mutable_spec()->set_name("ov");
    create.mutable_spec()->set_context_dim(1);
    create.mutable_spec()->mutable_reward_window()->set_seconds(600);
    v1::Model model;
    ASSERT_THAT(ToAbsl(server_->stub().CreateModel(MakeContext().get(), create, &model)), IsOk());
    for (int i = 0; i < kDecisions; ++i) {
      v1::ChooseRequest req;
      req.set_model("ov");
      req.set_event_id(EventId(i));
      req.mutable_context()->add_dense(1.0);
      req.add_candidates()->set_arm_id("a");
      v1::ChooseResponse resp;
      ASSERT_THAT(ToAbsl(server_->stub().Choose(MakeContext().get(), req, &resp)), IsOk());
    }
  }

  // Waits (Drain between probes) until the learner has applied `n` rewards of model ov.
  absl::Status AwaitRewardsApplied(int n) {
    return WaitForRegret(*server_, "ov", "rewards applied",
                         [n](const v1::GetRegretResponse& r) { return r.rewards_received() == n; })
        .status();
  }

  std::unique_ptr<ServerHarness> server_;
};

TEST_F(OverloadTest,
       AStreamPastMaxRewardStreamsIsResourceExhaustedNamingItAndAdmittedOnceOneCloses) {
  // Stream A takes the only slot: once its reward is applied it is certainly admitted and open.
  grpc::ClientContext a_ctx;
  v1::RewardStreamSummary a_summary;
  auto a = server_->stub().RewardStream(&a_ctx, &a_summary);
  ASSERT_TRUE(a->Write(RewardFor(0)));
  ASSERT_THAT(AwaitRewardsApplied(1), IsOk());

  // Stream B is refused at once; the reward it carried is not applied.
  {
    grpc::ClientContext b_ctx;
    v1::RewardStreamSummary b_summary;
    auto b = server_->stub().RewardStream(&b_ctx, &b_summary);
    b->Write(RewardFor(1));  // may fail: the server may have answered already
    b->WritesDone();
    EXPECT_THAT(ToAbsl(b->Finish()), StatusIs(absl::StatusCode::kResourceExhausted,
                                              AllOf(HasSubstr("max_reward_streams (1)"),
                                                    HasSubstr("retry with backoff"))));
  }
  // Unary calls have their own bound and are served meanwhile.
  v1::RewardResponse unary;
  ASSERT_THAT(ToAbsl(server_->stub().Reward(MakeContext().get(), RewardFor(2), &unary)), IsOk());
  ASSERT_THAT(AwaitRewardsApplied(2), IsOk());

  // A closes: the load is gone. The slot is free once the server has finished A's call (just
  // after A's client has its answer), so a new stream is admitted within a few attempts; each
  // failed attempt is a refusal naming the limit, and the wait between them is on the server.
  ASSERT_TRUE(a->WritesDone());
  ASSERT_THAT(ToAbsl(a->Finish()), IsOk());
  EXPECT_EQ(a_summary.accepted(), 1);
  absl::StatusOr<v1::RewardStreamSummary> c = WaitFor<v1::RewardStreamSummary>(
      "a stream is admitted again",
      [&]() -> absl::StatusOr<v1::RewardStreamSummary> {
        grpc::ClientContext c_ctx;
        v1::RewardStreamSummary summary;
        auto stream = server_->stub().RewardStream(&c_ctx, &summary);
        stream->Write(RewardFor(1));
        stream->WritesDone();
        absl::Status s = ToAbsl(stream->Finish());
        if (absl::IsResourceExhausted(s) &&
            s.message().find("max_reward_streams") != std::string::npos) {
          return v1::RewardStreamSummary();  // not yet: accepted 0
        }
        if (!s.ok()) return s;
        return summary;
      },
      [](const v1::RewardStreamSummary& s) { return s.accepted() == 1; },
      [](const v1::RewardStreamSummary& s) { return s.DebugString(); },
      [&] { server_->AwaitLearnerProgress(std::chrono::milliseconds(50)); },
      PollPolicy{.max_polls = 200});
  ASSERT_THAT(c, IsOk());
  ASSERT_THAT(AwaitRewardsApplied(3), IsOk());

  // Every refused call did nothing: reward 1 was applied once, by the admitted stream.
  absl::StatusOr<v1::GetRegretResponse> regret = GetRegret(*server_, "ov");
  ASSERT_THAT(regret, IsOk());
  EXPECT_EQ(regret->duplicate_rewards(), 0);
  EXPECT_EQ(regret->rewards_received(), 3);
}

TEST(OverloadConfigTest, ANonPositiveLimitInTheConfigRefusesToStartNamingTheField) {
  char tmpl[] = "/tmp/overload-config-XXXXXX";
  ASSERT_NE(mkdtemp(tmpl), nullptr);
  const std::string path = std::string(tmpl) + "/server.textproto";
  std::ofstream(path) << "max_inflight_choose: -3\n";
  absl::StatusOr<std::unique_ptr<ServerHarness>> started =
      ServerHarness::Start({.extra_flags = {"--config=" + path}});
  EXPECT_THAT(started, StatusIs(absl::StatusCode::kUnavailable,
                                HasSubstr("config.max_inflight_choose must be >= 1")));
  std::filesystem::remove_all(tmpl);
}

}  // namespace
}  // namespace integration
