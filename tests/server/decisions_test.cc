// server::Decisions (Choose) through a real BanditCore: every validation error names its field
// and changes nothing, decisions are reproducible from (seed, event id) on a fresh server, and
// every policy answers with a propensity in (0, 1].
#include "server/decisions.h"

#include <cmath>
#include <cstdint>
#include <limits>
#include <set>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "bandit/v1/bandit.pb.h"
#include "server/bandit_core.h"
#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::MakeChoose;
using ::testutil::StatusIs;

absl::Status CreateModel(testutil::CoreHarness& h, const bandit::v1::ModelSpec& spec) {
  bandit::v1::CreateModelRequest req;
  *req.mutable_spec() = spec;
  return h->admin().CreateModel(req).status();
}

int64_t Decisions(testutil::CoreHarness& h, const std::string& model) {
  bandit::v1::GetRegretRequest req;
  req.set_model(model);
  absl::StatusOr<bandit::v1::GetRegretResponse> r = h->reports().GetRegret(req);
  EXPECT_THAT(r, IsOk());
  return r.ok() ? r->decisions() : -1;
}

class DecisionsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_THAT(h_.Open(), IsOk());
    bandit::v1::ModelSpec plain = testutil::BasicSpec("m");
    plain.set_max_candidates(4);
    ASSERT_THAT(CreateModel(h_, plain), IsOk());
    bandit::v1::ModelSpec with_arms = testutil::BasicSpec("af");
    with_arms.set_arm_feature_dim(2);
    ASSERT_THAT(CreateModel(h_, with_arms), IsOk());
  }

  absl::Status Choose(const bandit::v1::ChooseRequest& req, bandit::v1::ChooseResponse* resp = nullptr) {
    bandit::v1::ChooseResponse ignored;
    return h_->decisions().Choose(req, resp != nullptr ? resp : &ignored);
  }

  testutil::CoreHarness h_;
};

TEST_F(DecisionsTest, ValidationErrorsNameTheFieldAndLogNothing) {
  struct Case {
    std::string name;
    bandit::v1::ChooseRequest req;
    absl::StatusCode code;
    std::string message;
  };
  std::vector<Case> cases;
  auto add = [&](std::string name, bandit::v1::ChooseRequest req, std::string message,
                 absl::StatusCode code = absl::StatusCode::kInvalidArgument) {
    cases.push_back({std::move(name), std::move(req), code, std::move(message)});
  };
  add("context size", MakeChoose("m", {1}, {"a"}), "context.dense has 1 values");
  add("context not finite", MakeChoose("m", {1, std::nan("")}, {"a"}), "context.dense[1] is not finite");
  // Finite but large enough to overflow the arm's posterior sums (fuzz/regressions/core_fuzzer).
  add("context too large", MakeChoose("m", {1e200, 1}, {"a"}), "context.dense[0] is not finite or |value| > 1e+12");
  {
    bandit::v1::ChooseRequest r = MakeChoose("m", {1, 2}, {"a"});
    (*r.mutable_context()->mutable_named())["x"] = 1.0;
    add("context dense and named", r, "context: set dense or named");
  }
  add("no candidates", MakeChoose("m", {1, 2}, {}), "candidates must not be empty");
  add("too many candidates", MakeChoose("m", {1, 2}, {"a", "b", "c", "d", "e"}), "max_candidates 4");
  add("empty arm id", MakeChoose("m", {1, 2}, {"a", ""}), "candidates[1].arm_id");
  add("long arm id", MakeChoose("m", {1, 2}, {std::string(129, 'a').c_str()}), "candidates[0].arm_id");
  add("control character in arm id", MakeChoose("m", {1, 2}, {"a", "b", "c\n"}), "candidates[2].arm_id");
  add("duplicated arm", MakeChoose("m", {1, 2}, {"a", "b", "a"}), "candidates[2].arm_id \"a\" is duplicated");
  {
    bandit::v1::ChooseRequest r = MakeChoose("m", {1, 2}, {"a", "b"});
    r.mutable_candidates(1)->mutable_features()->add_dense(1.0);
    add("arm features without arm_feature_dim", r, "candidates[1].features");
  }
  {
    bandit::v1::ChooseRequest r = MakeChoose("af", {1, 2}, {"a", "b"});
    for (double v : {1.0, 2.0}) r.mutable_candidates(0)->mutable_features()->add_dense(v);
    r.mutable_candidates(1)->mutable_features()->add_dense(1.0);
    add("arm features size", r, "candidates[1].features.dense has 1 values");
  }
  {
    bandit::v1::ChooseRequest r = MakeChoose("m", {1, 2}, {"a"});
    r.set_top_n(-1);
    add("negative top_n", r, "top_n");
  }
  add("long event id", MakeChoose("m", {1, 2}, {"a"}, std::string(129, 'e')), "event_id");
  add("control character in event id", MakeChoose("m", {1, 2}, {"a"}, "e\x7f"), "event_id");
  add("malformed model", MakeChoose("No Such", {1, 2}, {"a"}), "model");
  add("unknown model", MakeChoose("nope", {1, 2}, {"a"}), "model: model \"nope\" not found",
      absl::StatusCode::kNotFound);

  for (const Case& c : cases) {
    EXPECT_THAT(Choose(c.req), StatusIs(c.code, HasSubstr(c.message))) << c.name;
  }
  ASSERT_THAT(h_->Drain(), IsOk());
  EXPECT_EQ(h_->counters().choose.load(), 0);
  EXPECT_EQ(Decisions(h_, "m"), 0);
  EXPECT_EQ(Decisions(h_, "af"), 0);
}

TEST_F(DecisionsTest, ReusedClientEventIdIsAlreadyExistsAndChangesNothing) {
  bandit::v1::ChooseResponse first;
  ASSERT_THAT(Choose(MakeChoose("m", {1, 2}, {"a", "b"}, "client-1"), &first), IsOk());
  EXPECT_EQ(first.event_id(), "client-1");
  EXPECT_THAT(Choose(MakeChoose("m", {1, 2}, {"a", "b"}, "client-1")),
              StatusIs(absl::StatusCode::kAlreadyExists, HasSubstr("client-1")));
  // Also once the first decision is finalised (its outcome remembers the id).
  bandit::v1::RewardRequest reward;
  reward.set_event_id("client-1");
  reward.set_reward(1.0);
  ASSERT_THAT(h_->rewards().Reward(reward), IsOk());
  ASSERT_THAT(h_->Drain(), IsOk());
  EXPECT_THAT(Choose(MakeChoose("m", {1, 2}, {"a", "b"}, "client-1")),
              StatusIs(absl::StatusCode::kAlreadyExists, HasSubstr("client-1")));
  // And across models: event ids are global.
  bandit::v1::ChooseRequest other_model = MakeChoose("af", {1, 2}, {"a"}, "client-1");
  for (double v : {0.0, 1.0}) other_model.mutable_candidates(0)->mutable_features()->add_dense(v);
  EXPECT_THAT(Choose(other_model), StatusIs(absl::StatusCode::kAlreadyExists, HasSubstr("client-1")));
  ASSERT_THAT(h_->Drain(), IsOk());
  EXPECT_EQ(h_->counters().choose.load(), 1);
  EXPECT_EQ(Decisions(h_, "m"), 1);
  EXPECT_EQ(Decisions(h_, "af"), 0);
}

TEST_F(DecisionsTest, AnswersTheChosenArmRankingAndAFreshEventId) {
  std::set<std::string> ids;
  for (int i = 0; i < 20; ++i) {
    bandit::v1::ChooseRequest req = MakeChoose("m", {0.1 * i, 1}, {"a", "b", "c"});
    req.set_top_n(i % 4);  // 0 = all
    bandit::v1::ChooseResponse resp;
    ASSERT_THAT(Choose(req, &resp), IsOk());
    EXPECT_THAT(resp.arm_id(), ::testing::AnyOf("a", "b", "c"));
    EXPECT_EQ(resp.ranking_size(), i % 4 == 0 ? 3 : i % 4);
    EXPECT_EQ(resp.model_version(), 1);
    EXPECT_FALSE(resp.event_id().empty());
    ids.insert(resp.event_id());
  }
  EXPECT_EQ(ids.size(), 20u);
  ASSERT_THAT(h_->Drain(), IsOk());
  EXPECT_EQ(h_->counters().choose.load(), 20);
  EXPECT_EQ(Decisions(h_, "m"), 20);
}

// The decisions of `n` client event ids on a fresh server with a randomised policy.
std::vector<bandit::v1::ChooseResponse> FreshServerDecisions(bandit::v1::Policy policy,
                                                             uint64_t seed, int n) {
  testutil::CoreHarness h;
  EXPECT_THAT(h.Open(), IsOk());
  bandit::v1::ModelSpec spec = testutil::BasicSpec("r");
  spec.set_policy(policy);
  spec.set_seed(seed);
  spec.set_epsilon(0.5);
  EXPECT_THAT(CreateModel(h, spec), IsOk());
  // Each decision is learned at once; with the learner thread running, when it catches up would
  // change the posteriors later decisions see. Reproducible means: same posteriors, same seed,
  // same event id -> same decision; so keep the posteriors fixed.
  h->Shutdown();
  std::vector<bandit::v1::ChooseResponse> out(n);
  for (int i = 0; i < n; ++i) {
    EXPECT_THAT(h->decisions().Choose(MakeChoose("r", {0.5, -0.25}, {"a", "b", "c", "d"},
                                                 absl::StrCat("ev-", i)),
                                      &out[i]),
                IsOk());
  }
  return out;
}

TEST(DecisionsReproducibilityTest, SameSeedAndEventIdGiveTheSameDecisionOnAFreshServer) {
  for (bandit::v1::Policy policy : {bandit::v1::LINEAR_TS, bandit::v1::EPSILON_GREEDY}) {
    SCOPED_TRACE(bandit::v1::Policy_Name(policy));
    const auto first = FreshServerDecisions(policy, 42, 16);
    const auto second = FreshServerDecisions(policy, 42, 16);
    const auto other_seed = FreshServerDecisions(policy, 43, 16);
    int differs = 0;
    std::set<std::string> chosen;
    for (int i = 0; i < 16; ++i) {
      EXPECT_EQ(first[i].arm_id(), second[i].arm_id()) << i;
      EXPECT_EQ(first[i].propensity(), second[i].propensity()) << i;
      ASSERT_EQ(first[i].ranking_size(), second[i].ranking_size());
      for (int j = 0; j < first[i].ranking_size(); ++j) {
        EXPECT_EQ(first[i].ranking(j).arm_id(), second[i].ranking(j).arm_id());
        EXPECT_EQ(first[i].ranking(j).score(), second[i].ranking(j).score());
      }
      chosen.insert(first[i].arm_id());
      if (first[i].arm_id() != other_seed[i].arm_id()) ++differs;
    }
    // The randomness is real: event ids and the seed both change the draws.
    EXPECT_GT(chosen.size(), 1u);
    EXPECT_GT(differs, 0);
  }
}

TEST(DecisionsPropensityTest, EveryPolicyAnswersAPropensityInZeroOne) {
  testutil::CoreHarness h;
  ASSERT_THAT(h.Open(), IsOk());
  const std::vector<bandit::v1::Policy> policies = {
      bandit::v1::LINUCB, bandit::v1::LINEAR_TS, bandit::v1::EPSILON_GREEDY,
      bandit::v1::DECAYING_EPSILON, bandit::v1::UCB1, bandit::v1::BETA_TS, bandit::v1::SOFTMAX};
  for (bandit::v1::Policy policy : policies) {
    const std::string name = absl::AsciiStrToLower(bandit::v1::Policy_Name(policy));
    bandit::v1::ModelSpec spec = testutil::BasicSpec(name);
    spec.set_policy(policy);
    spec.set_exploration_floor(policy == bandit::v1::SOFTMAX ? 0.1 : 0.0);
    ASSERT_THAT(CreateModel(h, spec), IsOk());
    for (int i = 0; i < 40; ++i) {
      bandit::v1::ChooseResponse resp;
      ASSERT_THAT(h->decisions().Choose(MakeChoose(name, {0.1 * (i % 7), 1.0 - 0.2 * (i % 5)},
                                                   {"a", "b", "c"}),
                                        &resp),
                  IsOk());
      EXPECT_GT(resp.propensity(), 0.0) << name << " decision " << i;
      EXPECT_LE(resp.propensity(), 1.0) << name << " decision " << i;
      // Learn something so later decisions are not all at the prior.
      bandit::v1::RewardRequest reward;
      reward.set_event_id(resp.event_id());
      reward.set_reward(resp.arm_id() == "b" ? 1.0 : 0.2);
      ASSERT_THAT(h->rewards().Reward(reward), IsOk());
      if (i % 8 == 7) {
        ASSERT_THAT(h->Drain(), IsOk());
      }
    }
  }
}

}  // namespace
}  // namespace server
