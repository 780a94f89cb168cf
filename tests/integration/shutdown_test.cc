// Graceful SIGTERM against the real server (server/main.cc): health goes NOT_SERVING (seen on
// a grpc.health.v1.Health/Watch stream opened before the signal), new calls are refused with
// UNAVAILABLE, an open RewardStream keeps being served until the client closes it (or, past
// shutdown_grace_ms, is cancelled), the process exits 0, and after a restart on the same data
// directory every acknowledged decision and reward is applied.
//
// Nothing here waits on a clock: the Watch stream reports the health change, the learner's
// progress is awaited with Drain (WaitForRegret), and the exit with waitpid.
#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/impl/rpc_method.h>
#include <grpcpp/support/sync_stream.h>
#include <gtest/gtest.h>
#include <signal.h>

#include <memory>
#include <string>
#include <vector>

#include "tests/integration/server_harness.h"
#include "tests/testutil/status_matchers.h"

namespace integration {
namespace {

namespace v1 = ::bandit::v1;
using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;

// An OK StatusOr<ServingStatus> holding `expected`.
MATCHER_P(IsStatus, expected,
          "is OK and holds serving status " + testing::PrintToString(static_cast<int>(expected))) {
  if (!arg.ok()) {
    *result_listener << "status is " << arg.status().ToString();
    return false;
  }
  *result_listener << "serving status " << static_cast<int>(*arg);
  return *arg == expected;
}

constexpr int kDecisions = 40;

v1::ModelSpec Spec() {
  v1::ModelSpec spec;
  spec.set_name("sd");
  spec.set_policy(v1::LINUCB);
  spec.set_context_dim(2);
  spec.mutable_reward_window()->set_seconds(600);  // nothing expires during the test
  spec.set_seed(7);
  return spec;
}

std::string EventId(int i) { return "sd-" + std::to_string(i); }

absl::Status CreateModel(ServerHarness& server) {
  v1::CreateModelRequest req;
  *req.mutable_spec() = Spec();
  v1::Model resp;
  return ToAbsl(server.stub().CreateModel(MakeContext().get(), req, &resp));
}

absl::Status Choose(ServerHarness& server, const std::string& event_id) {
  v1::ChooseRequest req;
  req.set_model("sd");
  req.set_event_id(event_id);
  req.mutable_context()->add_dense(0.5);
  req.mutable_context()->add_dense(-1.0);
  for (const char* arm : {"a", "b", "c"}) req.add_candidates()->set_arm_id(arm);
  v1::ChooseResponse resp;
  return ToAbsl(server.stub().Choose(MakeContext().get(), req, &resp));
}

v1::RewardRequest RewardFor(int i) {
  v1::RewardRequest req;
  req.set_model("sd");
  req.set_event_id(EventId(i));
  req.set_reward(i % 2 == 0 ? 1.0 : 0.0);
  return req;
}

// Decisions 0..kDecisions-1, rewards for 0..9 by unary Reward; then a RewardStream is opened
// and rewards 10..19 sent on it, and the test waits until the learner applied all 20.
struct Opened {
  std::unique_ptr<grpc::ClientContext> stream_context;
  v1::RewardStreamSummary summary;
  std::unique_ptr<grpc::ClientWriter<v1::RewardRequest>> stream;
};

void DecideRewardAndOpenStream(ServerHarness& server, Opened* o) {
  ASSERT_THAT(CreateModel(server), IsOk());
  for (int i = 0; i < kDecisions; ++i) ASSERT_THAT(Choose(server, EventId(i)), IsOk()) << i;
  for (int i = 0; i < 10; ++i) {
    v1::RewardResponse resp;
    ASSERT_THAT(ToAbsl(server.stub().Reward(MakeContext().get(), RewardFor(i), &resp)), IsOk());
  }
  o->stream_context = MakeContext(60000);
  o->stream = server.stub().RewardStream(o->stream_context.get(), &o->summary);
  for (int i = 10; i < 20; ++i) ASSERT_TRUE(o->stream->Write(RewardFor(i))) << i;
  ASSERT_THAT(
      WaitForRegret(server, "sd", "20 rewards applied",
                    [](const v1::GetRegretResponse& r) { return r.rewards_received() == 20; }),
      IsOk());
}

TEST(ShutdownTest, SigtermGoesNotServingRefusesNewCallsDrainsTheOpenStreamAndExitsZero) {
  absl::StatusOr<std::unique_ptr<ServerHarness>> started = ServerHarness::Start({});
  ASSERT_THAT(started, IsOk());
  ServerHarness& server = **started;
  Opened o;
  DecideRewardAndOpenStream(server, &o);
  if (HasFatalFailure()) return;

  HealthWatch watch(server.channel());
  ASSERT_THAT(watch.Next(), IsStatus(ServingStatus::kServing));
  ASSERT_EQ(kill(server.pid(), SIGTERM), 0);
  // The server stays up while the stream is open (grace 10 s by default): health says
  // NOT_SERVING and new calls are refused, retriably.
  EXPECT_THAT(watch.Next(), IsStatus(ServingStatus::kNotServing));
  EXPECT_THAT(Choose(server, "sd-after-sigterm"),
              StatusIs(absl::StatusCode::kUnavailable, HasSubstr("shutting down")));
  absl::StatusOr<ServingStatus> health = CheckHealth(server.channel());
  EXPECT_THAT(health, IsStatus(ServingStatus::kNotServing));

  // The admitted stream is still served: ten more rewards, then the client closes it and gets
  // its summary.
  for (int i = 20; i < 30; ++i) ASSERT_TRUE(o.stream->Write(RewardFor(i))) << i;
  ASSERT_TRUE(o.stream->WritesDone());
  ASSERT_THAT(ToAbsl(o.stream->Finish()), IsOk());
  EXPECT_EQ(o.summary.accepted(), 20);

  // Stop sends SIGTERM again (the first one is being handled) and waits for exit status 0.
  ASSERT_THAT(server.Stop(), IsOk()) << server.LogTail();
  EXPECT_THAT(server.LogTail(), HasSubstr("calls drained"));

  ASSERT_THAT(server.Restart(), IsOk());
  absl::StatusOr<v1::GetRegretResponse> after =
      WaitForRegret(server, "sd", "every acknowledged event applied after the restart",
                    [](const v1::GetRegretResponse& r) { return r.rewards_received() == 30; });
  ASSERT_THAT(after, IsOk());
  EXPECT_EQ(after->decisions(), kDecisions);
  EXPECT_EQ(after->pending(), kDecisions - 30);
  EXPECT_EQ(after->duplicate_rewards(), 0);
  // The refused Choose left nothing behind: its event id is free.
  EXPECT_THAT(Choose(server, "sd-after-sigterm"), IsOk());
}

TEST(ShutdownTest, AStreamStillOpenWhenTheGraceTimeIsOverIsCancelledAndTheExitIsStillZero) {
  absl::StatusOr<std::unique_ptr<ServerHarness>> started =
      ServerHarness::Start({.extra_flags = {"--shutdown_grace_ms=200"}});
  ASSERT_THAT(started, IsOk());
  ServerHarness& server = **started;
  Opened o;
  DecideRewardAndOpenStream(server, &o);
  if (HasFatalFailure()) return;

  // The client never closes its stream; the server exits anyway once the grace time is over.
  ASSERT_THAT(server.Stop(), IsOk()) << server.LogTail();
  EXPECT_THAT(server.LogTail(), HasSubstr("grace time over"));
  EXPECT_FALSE(o.stream->Finish().ok());

  ASSERT_THAT(server.Restart(), IsOk());
  absl::StatusOr<v1::GetRegretResponse> after =
      WaitForRegret(server, "sd", "the 20 acknowledged rewards applied after the restart",
                    [](const v1::GetRegretResponse& r) { return r.rewards_received() >= 20; });
  ASSERT_THAT(after, IsOk());
  EXPECT_EQ(after->rewards_received(), 20);
  EXPECT_EQ(after->decisions(), kDecisions);
}

}  // namespace
}  // namespace integration
