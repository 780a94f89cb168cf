// Admission (server/admission.h): the in-flight bound of each RPC class, the refusal naming its
// limit, recovery once slots are released, and the drain state of a graceful shutdown. First the
// class alone, then through the real gRPC adapter (GrpcService on an in-process gRPC server over
// a BanditCore with a ManualClock), where the test holds the slots itself: deterministic, no
// timing.
#include "server/admission.h"

#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/time/clock.h"
#include "bandit/v1/bandit.grpc.pb.h"
#include "server/config.h"
#include "server/grpc_service.h"
#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testing::AllOf;
using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;

AdmissionLimits Limits(int64_t choose, int64_t rewards, int64_t streams, int64_t other) {
  AdmissionLimits l;
  l.choose = choose;
  l.rewards = rewards;
  l.streams = streams;
  l.other = other;
  return l;
}

TEST(AdmissionTest, AdmitsUpToTheLimitThenRefusesNamingItAndAdmitsAgainOnceReleased) {
  Admission admission(Limits(2, 1, 1, 1));
  absl::StatusOr<Admission::Ticket> a = admission.Admit(RpcClass::kChoose);
  absl::StatusOr<Admission::Ticket> b = admission.Admit(RpcClass::kChoose);
  ASSERT_THAT(a, IsOk());
  ASSERT_THAT(b, IsOk());
  EXPECT_EQ(admission.in_flight(RpcClass::kChoose), 2);
  EXPECT_THAT(
      admission.Admit(RpcClass::kChoose),
      StatusIs(absl::StatusCode::kResourceExhausted,
               AllOf(HasSubstr("max_inflight_choose (2)"), HasSubstr("retry with backoff"))));
  EXPECT_EQ(admission.shed(RpcClass::kChoose), 1);
  // The other classes have their own bounds.
  absl::StatusOr<Admission::Ticket> r = admission.Admit(RpcClass::kRewards);
  ASSERT_THAT(r, IsOk());
  EXPECT_THAT(admission.Admit(RpcClass::kRewards), StatusIs(absl::StatusCode::kResourceExhausted,
                                                            HasSubstr("max_inflight_rewards (1)")));
  EXPECT_THAT(admission.Admit(RpcClass::kStream), IsOk());  // released at once (a temporary)
  EXPECT_EQ(admission.in_flight(RpcClass::kStream), 0);

  *a = Admission::Ticket();  // releases one Choose slot
  EXPECT_EQ(admission.in_flight(RpcClass::kChoose), 1);
  EXPECT_THAT(admission.Admit(RpcClass::kChoose), IsOk());
}

TEST(AdmissionTest, AMovedTicketIsReleasedOnceByItsLastHolder) {
  Admission admission(Limits(1, 1, 1, 1));
  absl::StatusOr<Admission::Ticket> t = admission.Admit(RpcClass::kOther);
  ASSERT_THAT(t, IsOk());
  {
    Admission::Ticket moved = *std::move(t);
    EXPECT_TRUE(moved.held());
    EXPECT_FALSE(t->held());
    EXPECT_THAT(admission.Admit(RpcClass::kOther),
                StatusIs(absl::StatusCode::kResourceExhausted, HasSubstr("max_inflight_other")));
  }
  EXPECT_EQ(admission.in_flight(RpcClass::kOther), 0);
  EXPECT_THAT(admission.Admit(RpcClass::kOther), IsOk());
}

TEST(AdmissionTest, DrainingRefusesNewCallsWithUnavailableAndWaitsForTheAdmittedOnes) {
  Admission admission(Limits(4, 4, 4, 4));
  absl::StatusOr<Admission::Ticket> held = admission.Admit(RpcClass::kStream);
  ASSERT_THAT(held, IsOk());
  admission.StartDraining();
  EXPECT_TRUE(admission.draining());
  EXPECT_THAT(admission.Admit(RpcClass::kChoose),
              StatusIs(absl::StatusCode::kUnavailable, HasSubstr("shutting down")));
  EXPECT_EQ(admission.refused_draining(), 1);
  // A deadline already past: not idle while the stream holds its slot.
  EXPECT_FALSE(admission.WaitIdle(absl::InfinitePast()));
  // The slot is released on another thread; WaitIdle returns when it is (no deadline).
  std::thread release([t = *std::move(held)]() mutable { t = Admission::Ticket(); });
  EXPECT_TRUE(admission.WaitIdle(absl::InfiniteFuture()));
  release.join();
  EXPECT_EQ(admission.in_flight(RpcClass::kStream), 0);
}

TEST(AdmissionTest, ConfigDefaultsAreDocumentedValuesAndBadLimitsAreRefusedNamingTheField) {
  bandit::server::v1::ServerConfig config;
  ApplyConfigDefaults(&config);
  EXPECT_EQ(config.max_inflight_choose(), 64);
  EXPECT_EQ(config.max_inflight_rewards(), 64);
  EXPECT_EQ(config.max_reward_streams(), 64);
  EXPECT_EQ(config.max_inflight_other(), 64);
  EXPECT_EQ(config.max_concurrent_streams(), 1000);
  EXPECT_EQ(config.rpc_memory_limit_mb(), 1024);
  EXPECT_EQ(config.shutdown_grace_ms(), 10000);
  EXPECT_EQ(config.memtable_budget_mb(), 128);
  EXPECT_THAT(ValidateConfig(config), IsOk());
  const AdmissionLimits l = AdmissionLimitsOf(config);
  EXPECT_EQ(l.choose, 64);
  EXPECT_EQ(l.other, 64);

  bandit::server::v1::ServerConfig bad = config;
  bad.set_max_inflight_choose(-1);
  EXPECT_THAT(ValidateConfig(bad), StatusIs(absl::StatusCode::kInvalidArgument,
                                            HasSubstr("config.max_inflight_choose")));
  bad = config;
  bad.set_shutdown_grace_ms(-5);
  EXPECT_THAT(ValidateConfig(bad),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("config.shutdown_grace_ms")));
}

// ---- through the gRPC adapter

absl::Status ToAbsl(const grpc::Status& s) {
  return absl::Status(static_cast<absl::StatusCode>(s.error_code()), s.error_message());
}

class AdmittedServiceTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_THAT(h_.Open(), IsOk());
    bandit::v1::CreateModelRequest req;
    *req.mutable_spec() = testutil::BasicSpec("m");
    ASSERT_THAT(h_->admin().CreateModel(req), IsOk());
    service_ = std::make_unique<GrpcService>(&h_.core(), TokenTable{}, &admission_);
    grpc::ServerBuilder builder;
    builder.RegisterService(service_.get());
    server_ = builder.BuildAndStart();
    ASSERT_NE(server_, nullptr);
    stub_ = bandit::v1::BanditService::NewStub(server_->InProcessChannel(grpc::ChannelArguments()));
  }
  void TearDown() override {
    if (server_) server_->Shutdown();
  }

  absl::Status Choose(const std::string& event_id) {
    grpc::ClientContext ctx;
    bandit::v1::ChooseResponse resp;
    return ToAbsl(
        stub_->Choose(&ctx, testutil::MakeChoose("m", {0.5, 1.0}, {"a", "b"}, event_id), &resp));
  }
  absl::Status Reward(const std::string& event_id) {
    grpc::ClientContext ctx;
    bandit::v1::RewardRequest req;
    req.set_event_id(event_id);
    req.set_reward(1.0);
    bandit::v1::RewardResponse resp;
    return ToAbsl(stub_->Reward(&ctx, req, &resp));
  }
  absl::Status GetModel() {
    grpc::ClientContext ctx;
    bandit::v1::GetModelRequest req;
    req.set_name("m");
    bandit::v1::Model resp;
    return ToAbsl(stub_->GetModel(&ctx, req, &resp));
  }

  testutil::CoreHarness h_;
  Admission admission_{Limits(1, 1, 1, 1)};
  std::unique_ptr<GrpcService> service_;
  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<bandit::v1::BanditService::Stub> stub_;
};

TEST_F(AdmittedServiceTest, CallsBeyondTheLimitAreResourceExhaustedNamingItThenSucceedAgain) {
  // A limit of 1 admits calls one after another. A slot is released when gRPC reports the call
  // done, just after the client has its answer: WaitIdle waits for that.
  ASSERT_THAT(Choose("e1"), IsOk());
  ASSERT_TRUE(admission_.WaitIdle(absl::InfiniteFuture()));
  ASSERT_THAT(Choose("e2"), IsOk());
  ASSERT_TRUE(admission_.WaitIdle(absl::InfiniteFuture()));
  // The test holds the only Choose slot, as a call in flight would.
  absl::StatusOr<Admission::Ticket> busy = admission_.Admit(RpcClass::kChoose);
  ASSERT_THAT(busy, IsOk());
  EXPECT_THAT(Choose("e3"), StatusIs(absl::StatusCode::kResourceExhausted,
                                     AllOf(HasSubstr("max_inflight_choose (1)"),
                                           HasSubstr("retry with backoff"))));
  EXPECT_EQ(h_->counters().resource_exhausted.load(), 1);
  EXPECT_EQ(h_->counters().choose.load(), 2);  // the refused call did nothing
  // Other classes are admitted meanwhile.
  EXPECT_THAT(Reward("e1"), IsOk());
  EXPECT_THAT(GetModel(), IsOk());
  *busy = Admission::Ticket();
  ASSERT_TRUE(admission_.WaitIdle(absl::InfiniteFuture()));

  absl::StatusOr<Admission::Ticket> busy_rewards = admission_.Admit(RpcClass::kRewards);
  ASSERT_THAT(busy_rewards, IsOk());
  EXPECT_THAT(Reward("e2"), StatusIs(absl::StatusCode::kResourceExhausted,
                                     HasSubstr("max_inflight_rewards (1)")));
  *busy_rewards = Admission::Ticket();

  // Load gone: the refused calls succeed when sent again (e3's client event id is still free,
  // e2's reward was not taken).
  EXPECT_THAT(Choose("e3"), IsOk());
  EXPECT_THAT(Reward("e2"), IsOk());
  ASSERT_TRUE(admission_.WaitIdle(absl::InfiniteFuture()));
  EXPECT_EQ(h_->counters().choose.load(), 3);
  EXPECT_EQ(h_->counters().rewards_accepted.load(), 2);
  EXPECT_EQ(admission_.shed(RpcClass::kChoose), 1);
  EXPECT_EQ(admission_.shed(RpcClass::kRewards), 1);
}

TEST_F(AdmittedServiceTest, WhileDrainingEveryNewCallIsUnavailable) {
  ASSERT_THAT(Choose("before"), IsOk());
  admission_.StartDraining();
  EXPECT_THAT(Choose("after"),
              StatusIs(absl::StatusCode::kUnavailable, HasSubstr("shutting down")));
  EXPECT_THAT(Reward("before"),
              StatusIs(absl::StatusCode::kUnavailable, HasSubstr("shutting down")));
  EXPECT_THAT(GetModel(), StatusIs(absl::StatusCode::kUnavailable, HasSubstr("shutting down")));
  grpc::ClientContext ctx;
  bandit::v1::RewardStreamSummary summary;
  std::unique_ptr<grpc::ClientWriter<bandit::v1::RewardRequest>> stream =
      stub_->RewardStream(&ctx, &summary);
  EXPECT_THAT(ToAbsl(stream->Finish()),
              StatusIs(absl::StatusCode::kUnavailable, HasSubstr("shutting down")));
  EXPECT_TRUE(admission_.WaitIdle(absl::InfiniteFuture()));
}

}  // namespace
}  // namespace server
