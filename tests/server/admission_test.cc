// Admission (server/admission.h): the in-flight bound of each RPC class, the refusal naming its
// limit, recovery once slots are released, and the drain state of a graceful shutdown. First the
// class alone, then through the real gRPC adapter (GrpcService on an in-process gRPC server over
// a BanditCore with a ManualClock), where the test holds the slots itself: deterministic, no
// timing.
#include "server/admission.h"

#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <deque>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/time/clock.h"
#include "bandit/v1/bandit.grpc.pb.h"
#include "server/clock.h"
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

// ---- admission by queueing delay, on a manual clock

AdmissionLimits DelayLimits(int64_t target_us, int64_t floor, int64_t max_choose = 64) {
  AdmissionLimits l = Limits(max_choose, 64, 64, 64);
  l.delay_target_us = target_us;
  l.delay_floor = floor;
  return l;
}

TEST(AdmissionDelayTest, PastTheFloorACallIsRefusedWhileTheOldestInFlightHasStalled) {
  ManualClock clock(0);
  // A stall: the oldest call older than kStallFactor x the target, 1000 us.
  static_assert(kStallFactor * 200 == 1000);
  Admission admission(DelayLimits(/*target_us=*/200, /*floor=*/2), clock.AsClock());
  absl::StatusOr<Admission::Ticket> a = admission.Admit(RpcClass::kChoose);
  ASSERT_THAT(a, IsOk());
  clock.Advance(600);
  absl::StatusOr<Admission::Ticket> b = admission.Admit(RpcClass::kChoose);  // below the floor
  ASSERT_THAT(b, IsOk());
  clock.Advance(400);  // a is exactly 1000 us old: not older than 5 x the target
  absl::StatusOr<Admission::Ticket> c = admission.Admit(RpcClass::kChoose);
  ASSERT_THAT(c, IsOk());
  clock.Advance(1);
  EXPECT_THAT(admission.Admit(RpcClass::kChoose),
              StatusIs(absl::StatusCode::kResourceExhausted,
                       AllOf(HasSubstr("admission_delay_target_us (200)"),
                             HasSubstr("the oldest of 3 Choose calls in flight was admitted 1001 us"),
                             HasSubstr("retry with backoff"))));
  EXPECT_EQ(admission.shed(RpcClass::kChoose), 1);
  EXPECT_EQ(admission.shed_for_delay(RpcClass::kChoose), 1);
  EXPECT_EQ(admission.in_flight(RpcClass::kChoose), 3);
  // Reward/Activate has its own oldest call: none yet.
  EXPECT_THAT(admission.Admit(RpcClass::kRewards), IsOk());

  // The oldest call finishes: the next oldest (b, 401 us) is within 5 x the target again. (No
  // throughput window has passed: only the stall rule applies.)
  EXPECT_EQ(admission.delay_limit(RpcClass::kChoose), 64);
  *a = Admission::Ticket();
  EXPECT_THAT(admission.Admit(RpcClass::kChoose), IsOk());
  // Below the floor nothing is refused for delay, however old the call in flight is.
  *b = Admission::Ticket();
  clock.Advance(1'000'000'000);
  EXPECT_EQ(admission.in_flight(RpcClass::kChoose), 1);
  absl::StatusOr<Admission::Ticket> d = admission.Admit(RpcClass::kChoose);
  EXPECT_THAT(d, IsOk());
  EXPECT_THAT(admission.Admit(RpcClass::kChoose),
              StatusIs(absl::StatusCode::kResourceExhausted, HasSubstr("admission_delay_target_us")));
  EXPECT_EQ(admission.shed_for_delay(RpcClass::kChoose), 2);
}

TEST(AdmissionDelayTest, ASequentialClientIsNeverShedHoweverSlowItsCallsAre) {
  ManualClock clock(0);
  Admission admission(DelayLimits(/*target_us=*/1, /*floor=*/1), clock.AsClock());
  for (int i = 0; i < 1000; ++i) {
    absl::StatusOr<Admission::Ticket> t = admission.Admit(RpcClass::kChoose);
    ASSERT_THAT(t, IsOk()) << "call " << i;
    clock.Advance(1'000'000);  // each call takes a second, a million times the target
  }
  EXPECT_EQ(admission.shed(RpcClass::kChoose), 0);
}

TEST(AdmissionDelayTest, OffAtZeroAndNeverForStreamsOrOtherCallsWhoseCallsLastLong) {
  ManualClock clock(0);
  Admission off(DelayLimits(/*target_us=*/0, /*floor=*/1, /*max_choose=*/3), clock.AsClock());
  std::vector<Admission::Ticket> held;
  for (int i = 0; i < 3; ++i) {
    absl::StatusOr<Admission::Ticket> t = off.Admit(RpcClass::kChoose);
    ASSERT_THAT(t, IsOk());
    held.push_back(*std::move(t));
    clock.Advance(1'000'000);
  }
  EXPECT_FALSE(off.delay_rule(RpcClass::kChoose));
  // Only the count bounds it.
  EXPECT_THAT(off.Admit(RpcClass::kChoose),
              StatusIs(absl::StatusCode::kResourceExhausted, HasSubstr("max_inflight_choose (3)")));
  EXPECT_EQ(off.shed_for_delay(RpcClass::kChoose), 0);

  Admission on(DelayLimits(/*target_us=*/10, /*floor=*/1), clock.AsClock());
  EXPECT_TRUE(on.delay_rule(RpcClass::kChoose));
  EXPECT_TRUE(on.delay_rule(RpcClass::kRewards));
  for (RpcClass c : {RpcClass::kStream, RpcClass::kOther}) {
    EXPECT_FALSE(on.delay_rule(c));
    absl::StatusOr<Admission::Ticket> first = on.Admit(c);  // an open stream, an export
    ASSERT_THAT(first, IsOk());
    clock.Advance(1'000'000);
    EXPECT_THAT(on.Admit(c), IsOk()) << RpcClassName(c);
  }
  // The count limit still applies with the delay rule on, and is named as before.
  Admission both(DelayLimits(/*target_us=*/1'000'000, /*floor=*/1, /*max_choose=*/1),
                 clock.AsClock());
  absl::StatusOr<Admission::Ticket> only = both.Admit(RpcClass::kChoose);
  ASSERT_THAT(only, IsOk());
  EXPECT_THAT(both.Admit(RpcClass::kChoose),
              StatusIs(absl::StatusCode::kResourceExhausted, HasSubstr("max_inflight_choose (1)")));
  EXPECT_EQ(both.shed_for_delay(RpcClass::kChoose), 0);
}

TEST(AdmissionDelayTest, BelowCapacityTheArrivalRateNeverBecomesALimit) {
  // Two calls always in flight, each completing after 1 ms, for a second: the class is busy in
  // every window but refuses nothing, so its completions (2000/s) are the arrivals, not what it
  // could serve; a limit of 2000/s x 10 ms = 20 calls would shed the first burst of 21.
  ManualClock clock(0);
  Admission admission(DelayLimits(/*target_us=*/10000, /*floor=*/1), clock.AsClock());
  std::deque<Admission::Ticket> held;
  for (int i = 0; i < 2; ++i) held.push_back(*admission.Admit(RpcClass::kChoose));
  for (int i = 0; i < 2000; ++i) {
    clock.Advance(500);
    held.pop_front();
    absl::StatusOr<Admission::Ticket> t = admission.Admit(RpcClass::kChoose);
    ASSERT_THAT(t, IsOk());
    held.push_back(*std::move(t));
  }
  EXPECT_EQ(admission.delay_limit(RpcClass::kChoose), 64);  // no estimate: the count limit
  for (int i = 0; i < 40; ++i) {
    EXPECT_THAT(admission.Admit(RpcClass::kChoose), IsOk()) << i;  // a burst of 40 at once
  }
}

// A reference model of the overload the rule is for: one FIFO server taking kServiceUs per call,
// calls arriving at 3x its capacity for a second, each holding its ticket until served. With the
// count limit alone, admitted calls wait behind up to max_inflight_choose others (64 x the
// service time). With the delay rule, once the first 100 ms window has measured the throughput
// X, at most X x target calls are in flight, so an admitted call waits about the target; before
// that only the count limit and the stall rule bound it. The server is never left idle
// (throughput is kept: shedding only refuses what it could not serve anyway).
struct SimResult {
  int64_t admitted = 0;
  int64_t shed = 0;
  int64_t max_sojourn_us = 0;         // from admission until served, over the whole second
  int64_t max_steady_sojourn_us = 0;  // the same for calls admitted after the first 200 ms
  int64_t idle_us = 0;
  int64_t delay_limit = 0;            // at the end
};

constexpr int64_t kServiceUs = 300;

SimResult SimulateBurst(const AdmissionLimits& limits) {
  constexpr int64_t kGapUs = 100;  // 3x capacity
  constexpr int64_t kDurationUs = 1'000'000;
  ManualClock clock(0);
  Admission admission(limits, clock.AsClock());
  struct Call {
    int64_t admitted_us;
    Admission::Ticket ticket;
  };
  std::deque<Call> queue;
  SimResult r;
  int64_t busy_until = 0;  // completion time of the head of the queue
  for (int64_t t = 0; t < kDurationUs; t += kGapUs) {
    // Serve (release) every call that completes by t, in order.
    while (!queue.empty() && busy_until <= t) {
      clock.Set(busy_until);
      const int64_t sojourn = busy_until - queue.front().admitted_us;
      r.max_sojourn_us = std::max(r.max_sojourn_us, sojourn);
      if (queue.front().admitted_us >= 200'000) {
        r.max_steady_sojourn_us = std::max(r.max_steady_sojourn_us, sojourn);
      }
      queue.pop_front();
      if (!queue.empty()) busy_until += kServiceUs;
    }
    clock.Set(t);
    absl::StatusOr<Admission::Ticket> ticket = admission.Admit(RpcClass::kChoose);
    if (!ticket.ok()) {
      ++r.shed;
      continue;
    }
    ++r.admitted;
    if (queue.empty()) {
      if (t > busy_until) r.idle_us += t - busy_until;
      busy_until = t + kServiceUs;
    }
    queue.push_back({t, *std::move(ticket)});
  }
  r.delay_limit = admission.delay_limit(RpcClass::kChoose);
  return r;
}

TEST(AdmissionDelayTest, UnderASustainedBurstAdmittedCallsWaitAboutTheTargetNotTheCountLimit) {
  constexpr int64_t kTargetUs = 3000;
  const SimResult count_only = SimulateBurst(DelayLimits(/*target_us=*/0, /*floor=*/8));
  const SimResult delay = SimulateBurst(DelayLimits(kTargetUs, /*floor=*/8));
  // The count limit: 64 calls queued x 300 us.
  EXPECT_GE(count_only.max_steady_sojourn_us, 63 * kServiceUs);
  EXPECT_EQ(count_only.delay_limit, 64);
  // The delay rule: the throughput is 1 / 300 us, so 10 calls in flight, each waiting at most
  // the 9 ahead of it plus its own service.
  EXPECT_EQ(delay.delay_limit, kTargetUs / kServiceUs);
  EXPECT_LE(delay.max_steady_sojourn_us, kTargetUs + kServiceUs);
  EXPECT_LE(delay.max_sojourn_us, count_only.max_sojourn_us);
  // Same throughput: the server is busy from the first call to the end in both runs.
  EXPECT_EQ(delay.idle_us, 0);
  EXPECT_EQ(count_only.idle_us, 0);
  EXPECT_NEAR(static_cast<double>(delay.admitted), static_cast<double>(count_only.admitted), 64);
  EXPECT_GT(delay.shed, count_only.shed);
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
  EXPECT_EQ(config.admission_delay_target_us(), 20000);
  EXPECT_EQ(config.admission_delay_floor(), 8);
  EXPECT_THAT(ValidateConfig(config), IsOk());
  const AdmissionLimits l = AdmissionLimitsOf(config);
  EXPECT_EQ(l.choose, 64);
  EXPECT_EQ(l.other, 64);
  EXPECT_EQ(l.delay_target_us, 20000);
  EXPECT_EQ(l.delay_floor, 8);
  bandit::server::v1::ServerConfig off;
  off.set_admission_delay_target_us(0);  // set to 0 explicitly: off, not the default
  ApplyConfigDefaults(&off);
  EXPECT_EQ(off.admission_delay_target_us(), 0);
  EXPECT_THAT(ValidateConfig(off), IsOk());

  bandit::server::v1::ServerConfig bad = config;
  bad.set_max_inflight_choose(-1);
  EXPECT_THAT(ValidateConfig(bad), StatusIs(absl::StatusCode::kInvalidArgument,
                                            HasSubstr("config.max_inflight_choose")));
  bad = config;
  bad.set_admission_delay_target_us(-1);
  EXPECT_THAT(ValidateConfig(bad), StatusIs(absl::StatusCode::kInvalidArgument,
                                            HasSubstr("config.admission_delay_target_us")));
  bad = config;
  bad.set_admission_delay_floor(0);
  EXPECT_THAT(ValidateConfig(bad), StatusIs(absl::StatusCode::kInvalidArgument,
                                            HasSubstr("config.admission_delay_floor")));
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
