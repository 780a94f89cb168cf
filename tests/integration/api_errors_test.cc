// The API's error contract against the real server: duplicate / unknown / late rewards, every
// class of invalid request (INVALID_ARGUMENT naming the field, nothing stored changes), model
// CRUD status codes, client event id reuse, and the health service.
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <functional>
#include <limits>
#include <memory>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <google/protobuf/util/message_differencer.h>
#include <gtest/gtest.h>

#include "tests/integration/server_harness.h"
#include "tests/testutil/status_matchers.h"

namespace integration {
namespace {

namespace v1 = ::bandit::v1;
using ::testing::ContainsRegex;
using ::testutil::IsOk;
using ::testutil::StatusIs;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

std::string Lower(std::string s) {
  std::transform(s.begin(), s.end(), s.begin(), [](unsigned char c) { return std::tolower(c); });
  return s;
}

// INVALID_ARGUMENT whose message (lower-cased) matches `field_regex`.
MATCHER_P(InvalidArgumentNaming, field_regex,
          std::string("INVALID_ARGUMENT naming /") + field_regex + "/") {
  const absl::Status& s = arg;
  *result_listener << "status is " << s.ToString();
  return s.code() == absl::StatusCode::kInvalidArgument &&
         testing::ExplainMatchResult(ContainsRegex(field_regex), Lower(std::string(s.message())),
                                     result_listener);
}

v1::ModelSpec Spec(const std::string& name, int context_dim = 4) {
  v1::ModelSpec spec;
  spec.set_name(name);
  spec.set_policy(v1::LINUCB);
  spec.set_context_dim(context_dim);
  spec.set_max_candidates(5);
  spec.mutable_reward_window()->set_seconds(600);  // nothing expires during a test
  spec.set_seed(42);
  return spec;
}

v1::ChooseRequest ChooseReq(const std::string& model, const std::string& event_id,
                            std::vector<double> context, std::vector<std::string> arms) {
  v1::ChooseRequest req;
  req.set_model(model);
  req.set_event_id(event_id);
  for (double v : context) req.mutable_context()->add_dense(v);
  for (const std::string& a : arms) req.add_candidates()->set_arm_id(a);
  return req;
}

struct ModelState {
  v1::Model model;
  std::vector<v1::GetArmResponse> arms;
  v1::GetRegretResponse regret;
};

class ApiErrorsTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    ServerOptions options;
    options.expiry_interval_ms = 10;
    auto server = ServerHarness::Start(options);
    if (server.ok()) {
      server_ = server->release();
    } else {
      start_error_ = new absl::Status(server.status());
    }
  }
  static void TearDownTestSuite() {
    delete server_;
    server_ = nullptr;
    delete start_error_;
    start_error_ = nullptr;
  }

  void SetUp() override {
    if (server_ == nullptr) {
      if (start_error_->code() == absl::StatusCode::kFailedPrecondition) {
        GTEST_SKIP() << start_error_->ToString();
      }
      FAIL() << "server did not start: " << start_error_->ToString();
    }
  }

  v1::BanditService::Stub& stub() { return server_->stub(); }

  absl::Status CreateModel(const v1::ModelSpec& spec, v1::Model* out = nullptr) {
    v1::CreateModelRequest req;
    *req.mutable_spec() = spec;
    v1::Model resp;
    absl::Status s = ToAbsl(stub().CreateModel(MakeContext().get(), req, &resp));
    if (out != nullptr) *out = resp;
    return s;
  }
  absl::Status GetModel(const std::string& name, v1::Model* out = nullptr) {
    v1::GetModelRequest req;
    req.set_name(name);
    v1::Model resp;
    absl::Status s = ToAbsl(stub().GetModel(MakeContext().get(), req, &resp));
    if (out != nullptr) *out = resp;
    return s;
  }
  absl::Status UpdateModel(const v1::ModelSpec& spec, v1::Model* out = nullptr) {
    v1::UpdateModelRequest req;
    *req.mutable_spec() = spec;
    v1::Model resp;
    absl::Status s = ToAbsl(stub().UpdateModel(MakeContext().get(), req, &resp));
    if (out != nullptr) *out = resp;
    return s;
  }
  absl::Status DeleteModel(const std::string& name) {
    v1::DeleteModelRequest req;
    req.set_name(name);
    v1::DeleteModelResponse resp;
    return ToAbsl(stub().DeleteModel(MakeContext().get(), req, &resp));
  }
  std::vector<std::string> ListModelNames() {
    v1::ListModelsResponse resp;
    EXPECT_THAT(ToAbsl(stub().ListModels(MakeContext().get(), v1::ListModelsRequest(), &resp)),
                IsOk());
    std::vector<std::string> names;
    for (const v1::Model& m : resp.models()) names.push_back(m.spec().name());
    std::sort(names.begin(), names.end());
    return names;
  }
  absl::Status Choose(const v1::ChooseRequest& req, v1::ChooseResponse* out = nullptr) {
    v1::ChooseResponse resp;
    absl::Status s = ToAbsl(stub().Choose(MakeContext().get(), req, &resp));
    if (out != nullptr) *out = resp;
    return s;
  }
  absl::Status Reward(const std::string& event_id, double reward, bool* duplicate = nullptr) {
    v1::RewardRequest req;
    req.set_event_id(event_id);
    req.set_reward(reward);
    v1::RewardResponse resp;
    absl::Status s = ToAbsl(stub().Reward(MakeContext().get(), req, &resp));
    if (duplicate != nullptr) *duplicate = resp.duplicate();
    return s;
  }
  v1::GetRegretResponse Regret(const std::string& model) {
    v1::GetRegretRequest req;
    req.set_model(model);
    v1::GetRegretResponse resp;
    EXPECT_THAT(ToAbsl(stub().GetRegret(MakeContext().get(), req, &resp)), IsOk());
    return resp;
  }
  v1::GetArmResponse Arm(const std::string& model, const std::string& arm) {
    v1::GetArmRequest req;
    req.set_model(model);
    req.set_arm_id(arm);
    v1::GetArmResponse resp;
    EXPECT_THAT(ToAbsl(stub().GetArm(MakeContext().get(), req, &resp)), IsOk());
    return resp;
  }
  ModelState Snapshot(const std::string& model, const std::vector<std::string>& arms) {
    ModelState state;
    EXPECT_THAT(GetModel(model, &state.model), IsOk());
    for (const std::string& a : arms) state.arms.push_back(Arm(model, a));
    state.regret = Regret(model);
    return state;
  }
  static void ExpectSameState(const ModelState& before, const ModelState& after) {
    using google::protobuf::util::MessageDifferencer;
    EXPECT_TRUE(MessageDifferencer::Equals(before.model, after.model))
        << "GetModel before:\n" << before.model.DebugString() << "after:\n" << after.model.DebugString();
    ASSERT_EQ(before.arms.size(), after.arms.size());
    for (size_t i = 0; i < before.arms.size(); ++i) {
      EXPECT_TRUE(MessageDifferencer::Equals(before.arms[i], after.arms[i]))
          << "GetArm before:\n" << before.arms[i].DebugString() << "after:\n"
          << after.arms[i].DebugString();
    }
    EXPECT_TRUE(MessageDifferencer::Equals(before.regret, after.regret))
        << "GetRegret before:\n" << before.regret.DebugString() << "after:\n"
        << after.regret.DebugString();
  }

  // Rewards reach the posterior through an asynchronous learner: these wait (a bounded number of
  // polls) until the server reports the condition, and fail naming the last counters otherwise.
  absl::Status WaitForRegret(const std::string& model, const std::string& what,
                             const std::function<bool(const v1::GetRegretResponse&)>& done) {
    return integration::WaitForRegret(*server_, model, what, done).status();
  }
  absl::Status WaitForArmUpdates(const std::string& model, const std::string& arm, int64_t count) {
    return WaitForArms(*server_, model, {arm}, arm + " update_count == " + std::to_string(count),
                       [&](const std::vector<v1::GetArmResponse>& arms) {
                         return arms[0].update_count() == count;
                       })
        .status();
  }

  // A model with one decision pending (`<name>-pending`, arms a and b) and one rewarded with 1
  // (`<name>-rewarded`, arm a) whose update has reached the posterior.
  void SetUpModelWithHistory(const std::string& name) {
    ASSERT_THAT(CreateModel(Spec(name)), IsOk());
    ASSERT_THAT(Choose(ChooseReq(name, name + "-pending", {0.1, 0.2, 0.3, 0.4}, {"a", "b"})), IsOk());
    ASSERT_THAT(Choose(ChooseReq(name, name + "-rewarded", {0.5, -0.5, 1.0, 0.0}, {"a"})), IsOk());
    ASSERT_THAT(Reward(name + "-rewarded", 1.0), IsOk());
    // Both decisions are learned at once (imputed default 0); the reward's correction is what
    // brings arm a's reward_sum to 1.
    ASSERT_THAT(WaitForArms(*server_, name, {"a"}, "a reward_sum == 1",
                            [](const std::vector<v1::GetArmResponse>& arms) {
                              return arms[0].reward_sum() == 1.0;
                            })
                    .status(),
                IsOk())
        << "the reward for " << name << "-rewarded never reached arm a's posterior";
    ASSERT_THAT(WaitForRegret(name, "rewards_received == 1",
                              [](const v1::GetRegretResponse& r) { return r.rewards_received() == 1; }),
                IsOk());
  }

  static ServerHarness* server_;
  static absl::Status* start_error_;
};

ServerHarness* ApiErrorsTest::server_ = nullptr;
absl::Status* ApiErrorsTest::start_error_ = nullptr;

TEST_F(ApiErrorsTest, HealthServiceReportsServing) {
  for (const std::string& service : std::vector<std::string>{"", "bandit.v1.BanditService"}) {
    // CheckHealth accepts only the exact HealthCheckResponse encoding.
    absl::StatusOr<ServingStatus> status = CheckHealth(server_->channel(), service);
    ASSERT_THAT(status, IsOk()) << "service '" << service << "'";
    EXPECT_EQ(*status, ServingStatus::kServing) << "service '" << service << "'";
  }
}

TEST_F(ApiErrorsTest, ModelCrudStatusCodes) {
  v1::Model created;
  ASSERT_THAT(CreateModel(Spec("crud"), &created), IsOk());
  EXPECT_EQ(created.spec().name(), "crud");
  EXPECT_EQ(created.spec().context_dim(), 4);
  EXPECT_THAT(CreateModel(Spec("crud")), StatusIs(absl::StatusCode::kAlreadyExists, testing::_));

  v1::Model got;
  ASSERT_THAT(GetModel("crud", &got), IsOk());
  EXPECT_EQ(got.version(), created.version());
  EXPECT_THAT(GetModel("crud-missing"), StatusIs(absl::StatusCode::kNotFound, testing::_));
  EXPECT_THAT(ListModelNames(), testing::Contains("crud"));

  v1::ModelSpec updated_spec = got.spec();
  updated_spec.set_alpha(2.5);
  v1::Model updated;
  ASSERT_THAT(UpdateModel(updated_spec, &updated), IsOk());
  EXPECT_EQ(updated.version(), created.version() + 1);
  EXPECT_EQ(updated.spec().alpha(), 2.5);
  v1::ModelSpec missing = updated_spec;
  missing.set_name("crud-missing");
  EXPECT_THAT(UpdateModel(missing), StatusIs(absl::StatusCode::kNotFound, testing::_));

  // Immutable fields: INVALID_ARGUMENT naming the field, model unchanged.
  v1::Model before;
  ASSERT_THAT(GetModel("crud", &before), IsOk());
  v1::ModelSpec bad = before.spec();
  bad.set_context_dim(5);
  EXPECT_THAT(UpdateModel(bad), InvalidArgumentNaming("context_dim"));
  bad = before.spec();
  bad.set_ridge_lambda(3.0);
  EXPECT_THAT(UpdateModel(bad), InvalidArgumentNaming("ridge_lambda"));
  v1::Model after;
  ASSERT_THAT(GetModel("crud", &after), IsOk());
  EXPECT_TRUE(google::protobuf::util::MessageDifferencer::Equals(before, after))
      << before.DebugString() << " vs " << after.DebugString();

  EXPECT_THAT(DeleteModel("crud-missing"), StatusIs(absl::StatusCode::kNotFound, testing::_));
  ASSERT_THAT(DeleteModel("crud"), IsOk());
  EXPECT_THAT(GetModel("crud"), StatusIs(absl::StatusCode::kNotFound, testing::_));
  EXPECT_THAT(Choose(ChooseReq("crud", "", {0, 0, 0, 0}, {"a"})),
              StatusIs(absl::StatusCode::kNotFound, testing::_));
  v1::GetRegretRequest regret_req;
  regret_req.set_model("crud");
  v1::GetRegretResponse regret_resp;
  EXPECT_THAT(ToAbsl(stub().GetRegret(MakeContext().get(), regret_req, &regret_resp)),
              StatusIs(absl::StatusCode::kNotFound, testing::_));
  EXPECT_THAT(ListModelNames(), testing::Not(testing::Contains("crud")));
}

TEST_F(ApiErrorsTest, InvalidCreateModelNamesTheFieldAndCreatesNothing) {
  struct Case {
    std::string field_regex;
    std::function<void(v1::ModelSpec&)> mutate;
  };
  const std::vector<Case> cases = {
      {"name", [](v1::ModelSpec& s) { s.set_name(""); }},
      {"name", [](v1::ModelSpec& s) { s.set_name("Upper"); }},
      {"name", [](v1::ModelSpec& s) { s.set_name("has space"); }},
      {"name", [](v1::ModelSpec& s) { s.set_name("dot.name"); }},
      {"name", [](v1::ModelSpec& s) { s.set_name(std::string(65, 'a')); }},
      {"context_dim", [](v1::ModelSpec& s) { s.set_context_dim(-1); }},
      {"arm_feature_dim", [](v1::ModelSpec& s) { s.set_arm_feature_dim(-2); }},
      {"policy", [](v1::ModelSpec& s) { s.set_policy(static_cast<v1::Policy>(99)); }},
      {"alpha", [](v1::ModelSpec& s) { s.set_alpha(-1); }},
      {"alpha", [](v1::ModelSpec& s) { s.set_alpha(kNaN); }},
      {"ts_scale", [](v1::ModelSpec& s) { s.set_ts_scale(-0.5); }},
      {"ridge_lambda", [](v1::ModelSpec& s) { s.set_ridge_lambda(-1); }},
      {"exploration_floor", [](v1::ModelSpec& s) { s.set_exploration_floor(1.0); }},
      {"exploration_floor", [](v1::ModelSpec& s) { s.set_exploration_floor(-0.1); }},
      {"reward_window", [](v1::ModelSpec& s) {
         s.mutable_reward_window()->set_seconds(0);
         s.mutable_reward_window()->set_nanos(500000);  // 0.5 ms < 1 ms
       }},
      {"reward_window", [](v1::ModelSpec& s) { s.mutable_reward_window()->set_seconds(-5); }},
      {"forgetting_half_life",
       [](v1::ModelSpec& s) { s.mutable_forgetting_half_life()->set_seconds(-1); }},
      {"reward", [](v1::ModelSpec& s) {
         s.set_reward_min(1.0);
         s.set_reward_max(0.0);
       }},
      {"max_candidates", [](v1::ModelSpec& s) { s.set_max_candidates(-1); }},
      {"epsilon", [](v1::ModelSpec& s) { s.set_epsilon(1.5); }},
      {"temperature", [](v1::ModelSpec& s) { s.set_temperature(-1); }},
  };
  const std::vector<std::string> models_before = ListModelNames();
  for (size_t i = 0; i < cases.size(); ++i) {
    v1::ModelSpec spec = Spec("create-bad");
    cases[i].mutate(spec);
    EXPECT_THAT(CreateModel(spec), InvalidArgumentNaming(cases[i].field_regex))
        << "case " << i << ": spec " << spec.ShortDebugString();
  }
  EXPECT_THAT(GetModel("create-bad"), StatusIs(absl::StatusCode::kNotFound, testing::_));
  EXPECT_EQ(ListModelNames(), models_before);
  // The valid base spec is accepted, so the cases above failed for the mutated field alone.
  EXPECT_THAT(CreateModel(Spec("create-bad")), IsOk());
}

TEST_F(ApiErrorsTest, InvalidChooseNamesTheFieldAndChangesNothing) {
  const std::string m = "inv-choose";
  ASSERT_NO_FATAL_FAILURE(SetUpModelWithHistory(m));
  const std::vector<std::string> arms = {"a", "b", "c"};
  const ModelState before = Snapshot(m, arms);

  struct Case {
    std::string field_regex;
    v1::ChooseRequest req;
  };
  std::vector<Case> cases;
  auto base = [&](int i) { return ChooseReq(m, m + "-bad-" + std::to_string(i), {1, 2, 3, 4}, {"a", "b"}); };
  auto add = [&](const std::string& field, const std::function<void(v1::ChooseRequest&)>& mutate) {
    v1::ChooseRequest req = base(static_cast<int>(cases.size()));
    mutate(req);
    cases.push_back({field, req});
  };
  add("context", [](v1::ChooseRequest& r) { r.mutable_context()->mutable_dense()->RemoveLast(); });
  add("context", [](v1::ChooseRequest& r) { r.mutable_context()->add_dense(5); });
  add("context", [](v1::ChooseRequest& r) { r.mutable_context()->set_dense(2, kNaN); });
  add("context", [](v1::ChooseRequest& r) { r.mutable_context()->set_dense(0, kInf); });
  add("context", [](v1::ChooseRequest& r) { r.mutable_context()->set_dense(3, -kInf); });
  add("context", [](v1::ChooseRequest& r) { (*r.mutable_context()->mutable_named())["x"] = 1.0; });
  add("context", [](v1::ChooseRequest& r) {
    r.mutable_context()->clear_dense();
    (*r.mutable_context()->mutable_named())["x"] = kNaN;
  });
  add("candidate", [](v1::ChooseRequest& r) { r.clear_candidates(); });
  add("candidate|arm_id", [](v1::ChooseRequest& r) { r.add_candidates()->set_arm_id("a"); });
  add("candidate", [](v1::ChooseRequest& r) {
    for (const char* a : {"c", "d", "e", "f"}) r.add_candidates()->set_arm_id(a);  // 6 > 5
  });
  add("arm_id", [](v1::ChooseRequest& r) { r.mutable_candidates(1)->set_arm_id(""); });
  add("arm_id", [](v1::ChooseRequest& r) { r.mutable_candidates(0)->set_arm_id(std::string(129, 'x')); });
  add("event_id", [](v1::ChooseRequest& r) { r.set_event_id(std::string(129, 'e')); });
  add("model", [](v1::ChooseRequest& r) { r.set_model("Not A Name"); });
  add("model", [](v1::ChooseRequest& r) { r.set_model(""); });
  add("top_n", [](v1::ChooseRequest& r) { r.set_top_n(-1); });
  // The model has arm_feature_dim 0, so per-arm features have the wrong length.
  add("feature", [](v1::ChooseRequest& r) { r.mutable_candidates(0)->mutable_features()->add_dense(1.0); });

  for (size_t i = 0; i < cases.size(); ++i) {
    EXPECT_THAT(Choose(cases[i].req), InvalidArgumentNaming(cases[i].field_regex))
        << "case " << i << ": " << cases[i].req.ShortDebugString();
  }
  ExpectSameState(before, Snapshot(m, arms));
  // No decision was stored under the rejected requests' event ids.
  EXPECT_THAT(Reward(m + "-bad-0", 1.0), StatusIs(absl::StatusCode::kNotFound, testing::_));
  // The valid base request is accepted, so each case failed for its mutation alone.
  EXPECT_THAT(Choose(base(0)), IsOk());
}

TEST_F(ApiErrorsTest, InvalidRewardNamesTheFieldAndChangesNothing) {
  const std::string m = "inv-reward";
  ASSERT_NO_FATAL_FAILURE(SetUpModelWithHistory(m));
  const std::vector<std::string> arms = {"a", "b"};
  const ModelState before = Snapshot(m, arms);
  const std::string pending = m + "-pending";
  EXPECT_THAT(Reward(pending, 1.5), InvalidArgumentNaming("reward"));
  EXPECT_THAT(Reward(pending, -0.01), InvalidArgumentNaming("reward"));
  EXPECT_THAT(Reward(pending, kNaN), InvalidArgumentNaming("reward"));
  EXPECT_THAT(Reward(pending, kInf), InvalidArgumentNaming("reward"));
  EXPECT_THAT(Reward("", 1.0), InvalidArgumentNaming("event_id"));
  EXPECT_THAT(Reward(std::string(129, 'e'), 1.0), InvalidArgumentNaming("event_id"));
  ExpectSameState(before, Snapshot(m, arms));

  // The rejected rewards did not claim "first reward": a valid one is still accepted as new.
  bool duplicate = true;
  ASSERT_THAT(Reward(pending, 0.5, &duplicate), IsOk());
  EXPECT_FALSE(duplicate);
  EXPECT_THAT(WaitForRegret(m, "rewards_received == 2",
                            [](const v1::GetRegretResponse& r) { return r.rewards_received() == 2; }),
              IsOk());
}

TEST_F(ApiErrorsTest, RewardRangeFollowsTheModelSpec) {
  v1::ModelSpec spec = Spec("range");
  spec.set_reward_min(-1.0);
  spec.set_reward_max(2.0);
  ASSERT_THAT(CreateModel(spec), IsOk());
  ASSERT_THAT(Choose(ChooseReq("range", "range-1", {0, 0, 0, 1}, {"a"})), IsOk());
  ASSERT_THAT(Choose(ChooseReq("range", "range-2", {0, 0, 0, 1}, {"a"})), IsOk());
  EXPECT_THAT(Reward("range-1", 2.5), InvalidArgumentNaming("reward"));
  EXPECT_THAT(Reward("range-1", -1.5), InvalidArgumentNaming("reward"));
  EXPECT_THAT(Reward("range-1", 1.5), IsOk());
  EXPECT_THAT(Reward("range-2", -1.0), IsOk());
}

TEST_F(ApiErrorsTest, DuplicateRewardIsOkAndChangesNothing) {
  const std::string m = "dup";
  ASSERT_NO_FATAL_FAILURE(SetUpModelWithHistory(m));
  const std::vector<std::string> arms = {"a", "b"};
  const ModelState before = Snapshot(m, arms);
  bool duplicate = false;
  ASSERT_THAT(Reward(m + "-rewarded", 0.0, &duplicate), IsOk());
  EXPECT_TRUE(duplicate);
  duplicate = false;
  ASSERT_THAT(Reward(m + "-rewarded", 1.0, &duplicate), IsOk());
  EXPECT_TRUE(duplicate);

  ModelState after = Snapshot(m, arms);
  EXPECT_EQ(after.regret.duplicate_rewards(), before.regret.duplicate_rewards() + 2);
  EXPECT_EQ(after.arms[0].reward_sum(), 1.0) << "the first reward (1) must win";
  after.regret.set_duplicate_rewards(before.regret.duplicate_rewards());
  ExpectSameState(before, after);
}

TEST_F(ApiErrorsTest, UnknownRewardIsNotFoundAndChangesNothing) {
  const std::string m = "unknown";
  ASSERT_NO_FATAL_FAILURE(SetUpModelWithHistory(m));
  const std::vector<std::string> arms = {"a", "b"};
  const ModelState before = Snapshot(m, arms);
  EXPECT_THAT(Reward("no-such-event", 1.0), StatusIs(absl::StatusCode::kNotFound, testing::_));
  ModelState after = Snapshot(m, arms);
  // An unknown event names no model, so whether this model's counter moves is not specified.
  after.regret.set_unknown_rewards(before.regret.unknown_rewards());
  ExpectSameState(before, after);
}

TEST_F(ApiErrorsTest, LateRewardIsFailedPreconditionAndCounted) {
  v1::ModelSpec spec = Spec("late");
  spec.mutable_reward_window()->set_seconds(0);
  spec.mutable_reward_window()->set_nanos(50 * 1000 * 1000);  // 50 ms
  spec.set_default_reward(0.25);
  ASSERT_THAT(CreateModel(spec), IsOk());
  ASSERT_THAT(Choose(ChooseReq("late", "late-1", {1, 0, 0, 0}, {"a"})), IsOk());
  // The window is wall-clock time on the server; wait until it reports the expiry.
  ASSERT_THAT(WaitForRegret("late", "the decision defaulted (defaulted == 1, pending == 0)",
                            [](const v1::GetRegretResponse& r) {
                              return r.defaulted() == 1 && r.pending() == 0;
                            }),
              IsOk());
  ASSERT_THAT(WaitForArmUpdates("late", "a", 1), IsOk());
  const v1::GetArmResponse arm_before = Arm("late", "a");
  EXPECT_EQ(arm_before.reward_sum(), 0.25);

  EXPECT_THAT(Reward("late-1", 1.0), StatusIs(absl::StatusCode::kFailedPrecondition, testing::_));
  const v1::GetRegretResponse regret = Regret("late");
  EXPECT_EQ(regret.late_rewards(), 1);
  EXPECT_EQ(regret.rewards_received(), 0);
  EXPECT_EQ(regret.defaulted(), 1);
  EXPECT_TRUE(google::protobuf::util::MessageDifferencer::Equals(arm_before, Arm("late", "a")))
      << "a late reward changed the posterior";
}

TEST_F(ApiErrorsTest, ClientEventIdReuseIsAlreadyExists) {
  ASSERT_THAT(CreateModel(Spec("reuse")), IsOk());
  ASSERT_THAT(CreateModel(Spec("reuse-other")), IsOk());
  v1::ChooseResponse first;
  ASSERT_THAT(Choose(ChooseReq("reuse", "reuse-1", {1, 2, 3, 4}, {"a", "b"}), &first), IsOk());
  EXPECT_EQ(first.event_id(), "reuse-1");
  EXPECT_THAT(Choose(ChooseReq("reuse", "reuse-1", {1, 2, 3, 4}, {"a", "b"})),
              StatusIs(absl::StatusCode::kAlreadyExists, testing::_));
  EXPECT_THAT(Choose(ChooseReq("reuse", "reuse-1", {0, 0, 0, 0}, {"c"})),
              StatusIs(absl::StatusCode::kAlreadyExists, testing::_));
  // RewardRequest carries no model, so event ids are unique across models.
  EXPECT_THAT(Choose(ChooseReq("reuse-other", "reuse-1", {1, 2, 3, 4}, {"a"})),
              StatusIs(absl::StatusCode::kAlreadyExists, testing::_));
  EXPECT_EQ(Regret("reuse").decisions(), 1);
  EXPECT_EQ(Regret("reuse-other").decisions(), 0);

  // Generated event ids are distinct.
  v1::ChooseResponse a, b;
  ASSERT_THAT(Choose(ChooseReq("reuse", "", {1, 2, 3, 4}, {"a", "b"}), &a), IsOk());
  ASSERT_THAT(Choose(ChooseReq("reuse", "", {1, 2, 3, 4}, {"a", "b"}), &b), IsOk());
  EXPECT_FALSE(a.event_id().empty());
  EXPECT_NE(a.event_id(), b.event_id());
}

TEST_F(ApiErrorsTest, ChooseResponseIsConsistent) {
  ASSERT_THAT(CreateModel(Spec("shape")), IsOk());
  v1::ChooseResponse resp;
  ASSERT_THAT(Choose(ChooseReq("shape", "shape-1", {1, 2, 3, 4}, {"a", "b", "c"}), &resp), IsOk());
  EXPECT_THAT(resp.arm_id(), testing::AnyOf("a", "b", "c"));
  EXPECT_GT(resp.propensity(), 0.0);
  EXPECT_LE(resp.propensity(), 1.0);
  ASSERT_EQ(resp.ranking_size(), 3);
  for (int i = 1; i < resp.ranking_size(); ++i) {
    EXPECT_GE(resp.ranking(i - 1).score(), resp.ranking(i).score()) << "ranking not best first";
  }
  v1::ChooseRequest top = ChooseReq("shape", "shape-2", {1, 2, 3, 4}, {"a", "b", "c"});
  top.set_top_n(1);
  ASSERT_THAT(Choose(top, &resp), IsOk());
  EXPECT_EQ(resp.ranking_size(), 1);
}

TEST_F(ApiErrorsTest, GetArmValidatesAndReportsPrior) {
  ASSERT_THAT(CreateModel(Spec("arm")), IsOk());
  v1::GetArmResponse fresh = Arm("arm", "never-seen");
  EXPECT_TRUE(fresh.at_prior());
  EXPECT_EQ(fresh.update_count(), 0);

  v1::GetArmRequest req;
  req.set_model("arm");
  req.set_arm_id("a");
  for (double v : {1.0, 2.0, 3.0}) req.mutable_context()->add_dense(v);  // 3 != 4
  v1::GetArmResponse resp;
  EXPECT_THAT(ToAbsl(stub().GetArm(MakeContext().get(), req, &resp)), InvalidArgumentNaming("context"));
  req.set_model("arm-missing");
  req.mutable_context()->add_dense(4.0);
  EXPECT_THAT(ToAbsl(stub().GetArm(MakeContext().get(), req, &resp)),
              StatusIs(absl::StatusCode::kNotFound, testing::_));
}

}  // namespace
}  // namespace integration
