// BanditClient against an in-process fake BanditService on 127.0.0.1:0: deadlines, which calls
// are retried (counted in the fake), token metadata, and status code/message preservation.
#include "client/bandit_client.h"

#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <memory>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "absl/synchronization/notification.h"
#include "absl/time/time.h"
#include "tests/testutil/status_matchers.h"

namespace bandit::client {
namespace {

using ::testing::ElementsAre;
using ::testutil::IsOk;
using ::testutil::StatusIs;
namespace v1 = ::bandit::v1;

// Answers a few RPCs. Each RPC's first `fail_first_*` calls return `failure`; "blocking" RPCs
// wait for `release` (so the client's deadline, not the fake, ends the call).
class FakeBanditService final : public v1::BanditService::Service {
 public:
  std::atomic<int> get_model_calls{0};
  std::atomic<int> choose_calls{0};
  std::atomic<int> reward_calls{0};
  std::atomic<int> export_calls{0};
  std::atomic<int> delete_calls{0};

  std::atomic<int> fail_first_get_model{0};
  std::atomic<int> fail_first_choose{0};
  std::atomic<int> fail_first_reward{0};
  std::atomic<int> fail_first_export{0};
  std::atomic<int> fail_first_delete{0};
  grpc::Status failure{grpc::StatusCode::UNAVAILABLE, "fake is down"};
  std::atomic<bool> block_get_model{false};
  std::atomic<bool> block_choose{false};
  // ExportDecisions sends this many records, then fails with `failure` if export_fail_after.
  std::atomic<int> export_records{3};
  std::atomic<bool> export_fail_after{false};
  absl::Notification release;

  absl::Mutex mu;
  std::vector<std::string> authorization ABSL_GUARDED_BY(mu);  // one entry per call seen
  std::vector<absl::Time> deadlines ABSL_GUARDED_BY(mu);
  std::vector<std::string> streamed_events ABSL_GUARDED_BY(mu);

  grpc::Status GetModel(grpc::ServerContext* context, const v1::GetModelRequest* request,
                        v1::Model* response) override {
    Record(context);
    if (get_model_calls.fetch_add(1) < fail_first_get_model) return failure;
    if (block_get_model) Block(context);
    if (request->name() == "missing") {
      return grpc::Status(grpc::StatusCode::NOT_FOUND, "model 'missing' not found");
    }
    response->mutable_spec()->set_name(request->name());
    response->set_version(7);
    return grpc::Status::OK;
  }

  grpc::Status DeleteModel(grpc::ServerContext* context, const v1::DeleteModelRequest*,
                           v1::DeleteModelResponse*) override {
    Record(context);
    if (delete_calls.fetch_add(1) < fail_first_delete) return failure;
    return grpc::Status::OK;
  }

  grpc::Status Choose(grpc::ServerContext* context, const v1::ChooseRequest* request,
                      v1::ChooseResponse* response) override {
    Record(context);
    if (choose_calls.fetch_add(1) < fail_first_choose) return failure;
    if (block_choose) Block(context);
    response->set_event_id(request->event_id().empty() ? "generated" : request->event_id());
    response->set_arm_id(request->candidates(0).arm_id());
    response->set_propensity(1.0);
    return grpc::Status::OK;
  }

  grpc::Status Reward(grpc::ServerContext* context, const v1::RewardRequest*,
                      v1::RewardResponse* response) override {
    Record(context);
    if (reward_calls.fetch_add(1) < fail_first_reward) return failure;
    response->set_duplicate(false);
    return grpc::Status::OK;
  }

  grpc::Status RewardStream(grpc::ServerContext* context,
                            grpc::ServerReader<v1::RewardRequest>* reader,
                            v1::RewardStreamSummary* summary) override {
    Record(context);
    v1::RewardRequest request;
    while (reader->Read(&request)) {
      absl::MutexLock lock(&mu);
      streamed_events.push_back(request.event_id());
      if (request.reward() < 0) {
        summary->set_invalid(summary->invalid() + 1);
      } else {
        summary->set_accepted(summary->accepted() + 1);
      }
    }
    return grpc::Status::OK;
  }

  grpc::Status ExportDecisions(grpc::ServerContext* context,
                               const v1::ExportDecisionsRequest* request,
                               grpc::ServerWriter<v1::DecisionRecord>* writer) override {
    Record(context);
    if (export_calls.fetch_add(1) < fail_first_export) return failure;
    for (int i = 0; i < export_records; ++i) {
      v1::DecisionRecord record;
      record.set_model(request->model());
      record.set_event_id(absl::StrCat("e", i));
      if (!writer->Write(record)) return grpc::Status(grpc::StatusCode::CANCELLED, "gone");
    }
    if (export_fail_after) return failure;
    return grpc::Status::OK;
  }

 private:
  void Record(grpc::ServerContext* context) {
    absl::MutexLock lock(&mu);
    const auto& metadata = context->client_metadata();
    auto it = metadata.find("authorization");
    authorization.push_back(
        it == metadata.end() ? "" : std::string(it->second.data(), it->second.size()));
    deadlines.push_back(absl::FromChrono(context->deadline()));
  }
  // Waits until the test releases the fake or gRPC reports the call over (the client's deadline
  // passed, or it cancelled), so no handler outlives its call. The poll bound only keeps a broken
  // test from hanging.
  void Block(grpc::ServerContext* context) {
    for (int poll = 0; poll < 60000 && !context->IsCancelled(); ++poll) {
      if (release.WaitForNotificationWithTimeout(absl::Milliseconds(1))) return;
    }
  }
};

class BanditClientTest : public ::testing::Test {
 protected:
  void SetUp() override {
    grpc::ServerBuilder builder;
    builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port_);
    builder.RegisterService(&service_);
    server_ = builder.BuildAndStart();
    ASSERT_NE(server_, nullptr);
    ASSERT_GT(port_, 0);
  }

  void TearDown() override {
    if (!service_.release.HasBeenNotified()) service_.release.Notify();
    server_->Shutdown();
  }

  // Makes the channel connect (one DeleteModel, counted apart from the RPCs under test), so a
  // short deadline is spent waiting on the fake, not on TCP setup on a loaded machine.
  void WarmUp(const BanditClient& client) {
    EXPECT_THAT(client.DeleteModel("warm"), IsOk());
    absl::MutexLock lock(&service_.mu);
    service_.authorization.clear();
    service_.deadlines.clear();
  }

  // Fast backoff: the retry tests count attempts, they do not measure waits.
  ClientOptions Options() const {
    ClientOptions options;
    options.target = absl::StrCat("127.0.0.1:", port_);
    options.initial_backoff = absl::Milliseconds(1);
    options.max_backoff = absl::Milliseconds(4);
    return options;
  }

  std::unique_ptr<BanditClient> MakeClient(const ClientOptions& options) {
    absl::StatusOr<std::unique_ptr<BanditClient>> client = BanditClient::Connect(options);
    EXPECT_THAT(client, IsOk());
    return client.ok() ? *std::move(client) : nullptr;
  }

  static v1::ChooseRequest ChooseAB() {
    v1::ChooseRequest request;
    request.set_model("m");
    request.add_candidates()->set_arm_id("a");
    request.add_candidates()->set_arm_id("b");
    return request;
  }

  FakeBanditService service_;
  std::unique_ptr<grpc::Server> server_;
  int port_ = 0;
};

TEST_F(BanditClientTest, GetModelReturnsTheServersAnswer) {
  auto client = MakeClient(Options());
  absl::StatusOr<v1::Model> model = client->GetModel("ctr");
  ASSERT_THAT(model, IsOk());
  EXPECT_EQ(model->spec().name(), "ctr");
  EXPECT_EQ(model->version(), 7);
  EXPECT_EQ(service_.get_model_calls.load(), 1);
}

TEST_F(BanditClientTest, GetModelIsRetriedOnUnavailableUntilItSucceeds) {
  service_.fail_first_get_model = 2;
  auto client = MakeClient(Options());
  absl::StatusOr<v1::Model> model = client->GetModel("ctr");
  ASSERT_THAT(model, IsOk());
  EXPECT_EQ(model->spec().name(), "ctr");
  EXPECT_EQ(service_.get_model_calls.load(), 3);  // two failures + the success
}

TEST_F(BanditClientTest, GetModelGivesUpAfterMaxRetriesKeepingTheLastStatus) {
  service_.fail_first_get_model = 1000;
  ClientOptions options = Options();
  options.max_retries = 3;
  auto client = MakeClient(options);
  EXPECT_THAT(client->GetModel("ctr"), StatusIs(absl::StatusCode::kUnavailable, "fake is down"));
  EXPECT_EQ(service_.get_model_calls.load(), 4);  // 1 attempt + 3 retries
}

TEST_F(BanditClientTest, ZeroMaxRetriesMeansOneAttempt) {
  service_.fail_first_get_model = 1000;
  ClientOptions options = Options();
  options.max_retries = 0;
  auto client = MakeClient(options);
  EXPECT_THAT(client->GetModel("ctr"), StatusIs(absl::StatusCode::kUnavailable, "fake is down"));
  EXPECT_EQ(service_.get_model_calls.load(), 1);
}

TEST_F(BanditClientTest, ChooseIsNeverRetried) {
  service_.fail_first_choose = 1000;
  auto client = MakeClient(Options());
  EXPECT_THAT(client->Choose(ChooseAB()), StatusIs(absl::StatusCode::kUnavailable, "fake is down"));
  EXPECT_EQ(service_.choose_calls.load(), 1);
}

TEST_F(BanditClientTest, DeleteModelIsNeverRetried) {
  service_.fail_first_delete = 1000;
  auto client = MakeClient(Options());
  EXPECT_THAT(client->DeleteModel("m"), StatusIs(absl::StatusCode::kUnavailable, "fake is down"));
  EXPECT_EQ(service_.delete_calls.load(), 1);
}

TEST_F(BanditClientTest, RewardIsRetriedOnUnavailable) {
  service_.fail_first_reward = 1;
  auto client = MakeClient(Options());
  v1::RewardRequest request;
  request.set_event_id("e1");
  request.set_reward(1);
  EXPECT_THAT(client->Reward(request), IsOk());
  EXPECT_EQ(service_.reward_calls.load(), 2);
}

TEST_F(BanditClientTest, OtherErrorCodesAreNotRetriedAndKeepCodeAndMessage) {
  auto client = MakeClient(Options());
  EXPECT_THAT(client->GetModel("missing"),
              StatusIs(absl::StatusCode::kNotFound, "model 'missing' not found"));
  EXPECT_EQ(service_.get_model_calls.load(), 1);

  service_.failure = grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED, "slow down");
  service_.fail_first_reward = 1000;
  v1::RewardRequest request;
  request.set_event_id("e1");
  EXPECT_THAT(client->Reward(request), StatusIs(absl::StatusCode::kResourceExhausted, "slow down"));
  EXPECT_EQ(service_.reward_calls.load(), 1);
}

TEST_F(BanditClientTest, DeadlineEndsABlockedChooseWithoutRetry) {
  service_.block_choose = true;
  ClientOptions options = Options();
  options.deadline = absl::Milliseconds(200);
  auto client = MakeClient(options);
  WarmUp(*client);
  EXPECT_THAT(client->Choose(ChooseAB()),
              StatusIs(absl::StatusCode::kDeadlineExceeded, ::testing::_));
  EXPECT_EQ(service_.choose_calls.load(), 1);
}

TEST_F(BanditClientTest, DeadlineExceededGetModelIsRetriedWithAFreshDeadlineEachTime) {
  service_.block_get_model = true;
  ClientOptions options = Options();
  options.deadline = absl::Milliseconds(200);
  options.max_retries = 2;
  auto client = MakeClient(options);
  WarmUp(*client);
  EXPECT_THAT(client->GetModel("ctr"), StatusIs(absl::StatusCode::kDeadlineExceeded, ::testing::_));
  EXPECT_EQ(service_.get_model_calls.load(), 3);
  // Each attempt got its own deadline, so they are strictly increasing.
  absl::MutexLock lock(&service_.mu);
  ASSERT_EQ(service_.deadlines.size(), 3u);
  EXPECT_LT(service_.deadlines[0], service_.deadlines[1]);
  EXPECT_LT(service_.deadlines[1], service_.deadlines[2]);
}

TEST_F(BanditClientTest, DefaultDeadlineOfTwoSecondsReachesTheServer) {
  // The default is the option's value; that an attempt carries ClientOptions::deadline is shown
  // by DeadlineEndsABlockedChooseWithoutRetry (200 ms). Here: the default one reaches the
  // server at all. No wall-clock bounds on where it lies (they measured elapsed time).
  EXPECT_EQ(ClientOptions().deadline, absl::Seconds(2));
  auto client = MakeClient(Options());
  ASSERT_THAT(client->GetModel("ctr"), IsOk());
  absl::MutexLock lock(&service_.mu);
  ASSERT_EQ(service_.deadlines.size(), 1u);
  // gRPC reports a call without a deadline as the clock's largest time point.
  EXPECT_NE(service_.deadlines[0], absl::FromChrono(std::chrono::system_clock::time_point::max()))
      << "the call reached the server without a deadline";
}

TEST_F(BanditClientTest, BearerTokenIsSentAsAuthorizationMetadataOnEveryCall) {
  ClientOptions options = Options();
  options.bearer_token = "s3cret";
  service_.fail_first_get_model = 1;
  auto client = MakeClient(options);
  ASSERT_THAT(client->GetModel("ctr"), IsOk());  // the retry must carry it too
  ASSERT_THAT(client->Choose(ChooseAB()), IsOk());
  absl::MutexLock lock(&service_.mu);
  EXPECT_THAT(service_.authorization,
              ElementsAre("Bearer s3cret", "Bearer s3cret", "Bearer s3cret"));
}

TEST_F(BanditClientTest, NoTokenMeansNoAuthorizationMetadata) {
  auto client = MakeClient(Options());
  ASSERT_THAT(client->GetModel("ctr"), IsOk());
  absl::MutexLock lock(&service_.mu);
  EXPECT_THAT(service_.authorization, ElementsAre(""));
}

TEST_F(BanditClientTest, RewardStreamSendsEveryRequestInOrderAndReturnsTheSummary) {
  auto client = MakeClient(Options());
  std::vector<v1::RewardRequest> rewards(3);
  rewards[0].set_event_id("a");
  rewards[0].set_reward(1);
  rewards[1].set_event_id("b");
  rewards[1].set_reward(-1);
  rewards[2].set_event_id("c");
  rewards[2].set_reward(0);
  absl::StatusOr<v1::RewardStreamSummary> summary = client->RewardStream(rewards);
  ASSERT_THAT(summary, IsOk());
  EXPECT_EQ(summary->accepted(), 2);
  EXPECT_EQ(summary->invalid(), 1);
  absl::MutexLock lock(&service_.mu);
  EXPECT_THAT(service_.streamed_events, ElementsAre("a", "b", "c"));
}

TEST_F(BanditClientTest, RewardStreamFromAGenerator) {
  auto client = MakeClient(Options());
  int produced = 0;
  absl::StatusOr<v1::RewardStreamSummary> summary =
      client->RewardStream([&](v1::RewardRequest& request) {
        if (produced == 5) return false;
        request.set_event_id(absl::StrCat("g", produced++));
        request.set_reward(0.5);
        return true;
      });
  ASSERT_THAT(summary, IsOk());
  EXPECT_EQ(summary->accepted(), 5);
}

TEST_F(BanditClientTest, ExportDecisionsDeliversEveryRecord) {
  auto client = MakeClient(Options());
  v1::ExportDecisionsRequest request;
  request.set_model("m");
  std::vector<std::string> ids;
  EXPECT_THAT(client->ExportDecisions(request,
                                      [&](const v1::DecisionRecord& r) {
                                        ids.push_back(r.event_id());
                                        return absl::OkStatus();
                                      }),
              IsOk());
  EXPECT_THAT(ids, ElementsAre("e0", "e1", "e2"));
}

TEST_F(BanditClientTest, ExportDecisionsIsRetriedBeforeTheFirstRecord) {
  service_.fail_first_export = 1;
  auto client = MakeClient(Options());
  v1::ExportDecisionsRequest request;
  request.set_model("m");
  std::vector<std::string> ids;
  EXPECT_THAT(client->ExportDecisions(request,
                                      [&](const v1::DecisionRecord& r) {
                                        ids.push_back(r.event_id());
                                        return absl::OkStatus();
                                      }),
              IsOk());
  EXPECT_THAT(ids, ElementsAre("e0", "e1", "e2"));
  EXPECT_EQ(service_.export_calls.load(), 2);
}

TEST_F(BanditClientTest, ExportDecisionsIsNotRetriedAfterARecordWasDelivered) {
  service_.export_records = 2;
  service_.export_fail_after = true;
  auto client = MakeClient(Options());
  v1::ExportDecisionsRequest request;
  request.set_model("m");
  std::vector<std::string> ids;
  EXPECT_THAT(client->ExportDecisions(request,
                                      [&](const v1::DecisionRecord& r) {
                                        ids.push_back(r.event_id());
                                        return absl::OkStatus();
                                      }),
              StatusIs(absl::StatusCode::kUnavailable, "fake is down"));
  EXPECT_THAT(ids, ElementsAre("e0", "e1"));  // delivered once each, never repeated
  EXPECT_EQ(service_.export_calls.load(), 1);
}

TEST_F(BanditClientTest, ExportDecisionsStopsWhenTheCallbackFails) {
  service_.export_records = 100;
  auto client = MakeClient(Options());
  v1::ExportDecisionsRequest request;
  request.set_model("m");
  int seen = 0;
  EXPECT_THAT(client->ExportDecisions(request,
                                      [&](const v1::DecisionRecord&) {
                                        ++seen;
                                        return seen == 2 ? absl::DataLossError("disk full")
                                                         : absl::OkStatus();
                                      }),
              StatusIs(absl::StatusCode::kDataLoss, "disk full"));
  EXPECT_EQ(seen, 2);
  EXPECT_EQ(service_.export_calls.load(), 1);
}

TEST(BanditClientConnectTest, RejectsInvalidOptions) {
  ClientOptions options;
  options.target = "";
  EXPECT_THAT(BanditClient::Connect(options),
              StatusIs(absl::StatusCode::kInvalidArgument, ::testing::HasSubstr("target")));
  options = ClientOptions();
  options.deadline = absl::ZeroDuration();
  EXPECT_THAT(BanditClient::Connect(options),
              StatusIs(absl::StatusCode::kInvalidArgument, ::testing::HasSubstr("deadline")));
  options = ClientOptions();
  options.max_retries = -1;
  EXPECT_THAT(BanditClient::Connect(options),
              StatusIs(absl::StatusCode::kInvalidArgument, ::testing::HasSubstr("max_retries")));
  options = ClientOptions();
  options.max_backoff = absl::Milliseconds(1);  // below initial_backoff (20 ms)
  EXPECT_THAT(BanditClient::Connect(options),
              StatusIs(absl::StatusCode::kInvalidArgument, ::testing::HasSubstr("backoff")));
  EXPECT_THAT(BanditClient::Connect(ClientOptions()), IsOk());  // lazily connects
}

TEST(FromGrpcStatusTest, KeepsEveryCanonicalCodeAndTheMessage) {
  EXPECT_THAT(FromGrpcStatus(grpc::Status::OK), IsOk());
  for (int code = 1; code <= 16; ++code) {
    const absl::Status s = FromGrpcStatus(grpc::Status(static_cast<grpc::StatusCode>(code), "why"));
    EXPECT_EQ(static_cast<int>(s.code()), code);
    EXPECT_EQ(s.message(), "why");
  }
  EXPECT_THAT(FromGrpcStatus(grpc::Status(grpc::StatusCode::PERMISSION_DENIED, "no")),
              StatusIs(absl::StatusCode::kPermissionDenied, "no"));
}

}  // namespace
}  // namespace bandit::client
