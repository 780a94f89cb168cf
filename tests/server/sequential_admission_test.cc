// A client that waits for each answer before sending its next call is never refused by
// admission (server/grpc_service.cc, AdmittedUnaryReactor), however late gRPC reports its
// earlier calls done; and a graceful stop still waits for every admitted call's answer to be
// written (GrpcService::WaitCallsDone).
//
// gRPC reports a call done (the reactor's OnDone) only after the client has its answer, and on
// a loaded machine (a sanitizer build, a busy executor) that can lag many calls behind. Here
// the lag is made deterministic, with no timing: a server interceptor holds back each Choose
// call's POST_RECV_CLOSE hook (which must pass before gRPC runs OnDone) until the test
// releases it. With the slot held until OnDone, the second sequential Choose on a limit of 1
// was RESOURCE_EXHAUSTED.
#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/support/server_interceptor.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <memory>
#include <string>
#include <vector>

#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "bandit/v1/bandit.grpc.pb.h"
#include "server/admission.h"
#include "server/grpc_service.h"
#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testutil::IsOk;

absl::Status ToAbsl(const grpc::Status& s) {
  return absl::Status(static_cast<absl::StatusCode>(s.error_code()), s.error_message());
}

// The calls whose completion (and so OnDone) is held back, until Release.
class HeldCompletions {
 public:
  void Hold(grpc::experimental::InterceptorBatchMethods* methods) {
    absl::MutexLock lock(&mu_);
    if (released_) {
      methods->Proceed();
      return;
    }
    held_.push_back(methods);
  }
  // Lets every held call (and every later one) complete.
  void Release() {
    std::vector<grpc::experimental::InterceptorBatchMethods*> held;
    {
      absl::MutexLock lock(&mu_);
      released_ = true;
      held.swap(held_);
    }
    for (auto* methods : held) methods->Proceed();
  }
  size_t held() const {
    absl::MutexLock lock(&mu_);
    return held_.size();
  }
  // Blocks until `n` calls are held (gRPC runs the hook on its own thread, after the client
  // may already have its answer).
  void AwaitHeld(size_t n) const {
    absl::MutexLock lock(&mu_);
    auto enough = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return held_.size() >= n; };
    mu_.Await(absl::Condition(&enough));
  }

 private:
  mutable absl::Mutex mu_;
  std::vector<grpc::experimental::InterceptorBatchMethods*> held_ ABSL_GUARDED_BY(mu_);
  bool released_ ABSL_GUARDED_BY(mu_) = false;
};

class HoldCompletion final : public grpc::experimental::Interceptor {
 public:
  HoldCompletion(HeldCompletions* held, bool hold) : held_(held), hold_(hold) {}
  void Intercept(grpc::experimental::InterceptorBatchMethods* methods) override {
    if (hold_ && methods->QueryInterceptionHookPoint(
                     grpc::experimental::InterceptionHookPoints::POST_RECV_CLOSE)) {
      held_->Hold(methods);
      return;
    }
    methods->Proceed();
  }

 private:
  HeldCompletions* held_;
  const bool hold_;
};

// Holds the completion of the calls of the methods in `methods`.
class HoldCompletionFactory final : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  HoldCompletionFactory(HeldCompletions* held, std::vector<std::string> methods)
      : held_(held), methods_(std::move(methods)) {}
  grpc::experimental::Interceptor* CreateServerInterceptor(
      grpc::experimental::ServerRpcInfo* info) override {
    const bool hold = std::find(methods_.begin(), methods_.end(), info->method()) != methods_.end();
    return new HoldCompletion(held_, hold);
  }

 private:
  HeldCompletions* held_;
  const std::vector<std::string> methods_;
};

class SequentialAdmissionTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_THAT(h_.Open(), IsOk());
    bandit::v1::CreateModelRequest req;
    *req.mutable_spec() = testutil::BasicSpec("m");
    ASSERT_THAT(h_->admin().CreateModel(req), IsOk());
    service_ = std::make_unique<GrpcService>(&h_.core(), TokenTable{}, &admission_);
    grpc::ServerBuilder builder;
    builder.RegisterService(service_.get());
    std::vector<std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>> creators;
    creators.push_back(std::make_unique<HoldCompletionFactory>(
        &held_, std::vector<std::string>{"/bandit.v1.BanditService/Choose",
                                         "/bandit.v1.BanditService/RewardStream"}));
    builder.experimental().SetInterceptorCreators(std::move(creators));
    server_ = builder.BuildAndStart();
    ASSERT_NE(server_, nullptr);
    stub_ = bandit::v1::BanditService::NewStub(server_->InProcessChannel(grpc::ChannelArguments()));
  }
  void TearDown() override {
    held_.Release();
    if (server_) server_->Shutdown();
  }

  absl::Status Choose(const std::string& event_id) {
    grpc::ClientContext ctx;
    bandit::v1::ChooseResponse resp;
    return ToAbsl(
        stub_->Choose(&ctx, testutil::MakeChoose("m", {0.5, 1.0}, {"a", "b"}, event_id), &resp));
  }
  // Opens a RewardStream, sends a reward for `event_id`, closes it and returns its status.
  absl::Status StreamReward(const std::string& event_id, bandit::v1::RewardStreamSummary* summary) {
    grpc::ClientContext ctx;
    std::unique_ptr<grpc::ClientWriter<bandit::v1::RewardRequest>> stream =
        stub_->RewardStream(&ctx, summary);
    bandit::v1::RewardRequest req;
    req.set_event_id(event_id);
    req.set_reward(1.0);
    stream->Write(req);
    stream->WritesDone();
    return ToAbsl(stream->Finish());
  }

  testutil::CoreHarness h_;
  AdmissionLimits limits_{.choose = 1, .rewards = 1, .streams = 1, .other = 1};
  Admission admission_{limits_};
  HeldCompletions held_;
  std::unique_ptr<GrpcService> service_;
  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<bandit::v1::BanditService::Stub> stub_;
};

TEST_F(SequentialAdmissionTest, ASequentialClientIsNeverRefusedWhileItsCallsAreNotYetReportedDone) {
  // Ten calls one after another on a limit of 1, none of them reported done by gRPC yet.
  constexpr int kCalls = 10;
  for (int i = 0; i < kCalls; ++i) {
    ASSERT_THAT(Choose("e" + std::to_string(i)), IsOk()) << "call " << i;
  }
  // None was reported done: each call's completion is held (the last may still be on its way).
  held_.AwaitHeld(kCalls);
  EXPECT_EQ(held_.held(), static_cast<size_t>(kCalls));
  EXPECT_EQ(admission_.in_flight(RpcClass::kChoose), 0);
  EXPECT_EQ(admission_.shed(RpcClass::kChoose), 0);
  EXPECT_EQ(h_->counters().resource_exhausted.load(), 0);
  EXPECT_EQ(h_->counters().choose.load(), kCalls);
  // A stream closed by its client gives its slot back the same way.
  for (int i = 0; i < 3; ++i) {
    bandit::v1::RewardStreamSummary summary;
    ASSERT_THAT(StreamReward("e" + std::to_string(i), &summary), IsOk()) << "stream " << i;
    EXPECT_EQ(summary.accepted(), 1);
  }
  EXPECT_EQ(admission_.shed(RpcClass::kStream), 0);
}

TEST_F(SequentialAdmissionTest, AGracefulStopWaitsUntilEveryAnsweredCallIsReportedDone) {
  ASSERT_THAT(Choose("e1"), IsOk());
  ASSERT_THAT(Choose("e2"), IsOk());
  held_.AwaitHeld(2);
  // Admission is idle (both answers were ready) but the calls are not done yet.
  EXPECT_TRUE(admission_.WaitIdle(absl::InfinitePast()));
  EXPECT_FALSE(service_->WaitCallsDone(absl::InfinitePast()));
  held_.Release();
  EXPECT_TRUE(service_->WaitCallsDone(absl::InfiniteFuture()));
}

}  // namespace
}  // namespace server
