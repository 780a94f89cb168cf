// Deferred activation on the real server: decisions chosen with defer_learning are learned only
// once shown (Activate) or rewarded; those never activated within their window are dropped.
//
// 80 deferred decisions over 3 arms, in four groups chosen at random (fixed seed):
//   activated only              -> learned with the default reward 0 (imputed), DEFAULTED
//   activated, then rewarded    -> learned with the reward, REWARDED
//   rewarded without activation -> the reward activates it, REWARDED
//   never activated             -> DROPPED: not learned, not in the regret estimate
// Each arm's statistics must equal a direct ridge solve over exactly the activated ones (1e-9),
// the counters must say how many were dropped, the export must show them as DROPPED, and
// activation answers (already active, late, unknown) must be what the API documents.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <map>
#include <string>
#include <vector>

#include "bandit/random.h"
#include "tests/integration/server_harness.h"
#include "tests/testutil/status_matchers.h"

namespace integration {
namespace {

namespace v1 = ::bandit::v1;
using ::testutil::IsOk;
using ::testutil::StatusIs;

constexpr int kDecisions = 80;
constexpr int kContextDim = 3;
constexpr double kLambda = 1.0;
// The window of the decisions that must expire; the test waits for it on the server's counters.
constexpr int kExpiryWindowSeconds = 3;

enum class Group { kActivated, kActivatedRewarded, kRewardedOnly, kNever };

absl::Status Activate(ServerHarness& server, const std::string& event_id,
                      v1::ActivateResponse* resp) {
  v1::ActivateRequest req;
  req.set_event_id(event_id);
  return ToAbsl(server.stub().Activate(MakeContext().get(), req, resp));
}

absl::Status Reward(ServerHarness& server, const std::string& event_id, double reward) {
  v1::RewardRequest req;
  req.set_event_id(event_id);
  req.set_reward(reward);
  v1::RewardResponse resp;
  return ToAbsl(server.stub().Reward(MakeContext().get(), req, &resp));
}

TEST(DeferredActivationTest, OnlyActivatedDecisionsAreLearnedAndTheRestDropped) {
  ServerOptions options;
  options.expiry_interval_ms = 10;
  auto started = ServerHarness::Start(options);
  if (!started.ok() && started.status().code() == absl::StatusCode::kFailedPrecondition) {
    GTEST_SKIP() << started.status().ToString();
  }
  ASSERT_THAT(started.status(), IsOk());
  ServerHarness& server = **started;

  const std::vector<std::string> arms = {"a", "b", "c"};
  v1::CreateModelRequest create;
  v1::ModelSpec& spec = *create.mutable_spec();
  spec.set_name("deferred");
  spec.set_context_dim(kContextDim);
  spec.set_ridge_lambda(kLambda);
  // Two windows, so that nothing depends on the machine's speed (a sanitizer build runs several
  // times slower; a decision keeps the window it was made with). The rewarded decisions are made
  // first with a window no run outlasts, and activated and rewarded in shuffled order. Those that
  // must expire (activated only: DEFAULTED; never activated: DROPPED) are made afterwards with
  // kExpiryWindowSeconds, each activated right after its Choose (one RPC, not the whole
  // shuffle, inside its window), and the test then waits for their expiry.
  spec.mutable_reward_window()->set_seconds(3600);
  spec.set_epsilon(0.5);
  spec.set_policy(v1::EPSILON_GREEDY);  // spreads the choices over the arms
  v1::Model model;
  ASSERT_THAT(ToAbsl(server.stub().CreateModel(MakeContext().get(), create, &model)), IsOk());

  bandit::Rng rng(31);
  struct Decision {
    std::string event_id;
    int arm;
    Eigen::VectorXd x;
    Group group;
    double reward;
  };
  std::vector<Decision> decisions;
  for (int t = 0; t < kDecisions; ++t) {
    Eigen::VectorXd x(kContextDim + 1);
    x(0) = 1.0;
    for (int j = 1; j <= kContextDim; ++j) x(j) = rng.Normal();
    const Group group = static_cast<Group>(rng.Below(4));
    decisions.push_back({"d-" + std::to_string(t), -1, x, group, 0.25 + 0.5 * rng.Uniform()});
  }
  auto choose = [&](Decision& d) {
    v1::ChooseRequest req;
    req.set_model("deferred");
    req.set_defer_learning(true);
    req.set_event_id(d.event_id);
    for (int j = 1; j <= kContextDim; ++j) req.mutable_context()->add_dense(d.x(j));
    for (const std::string& a : arms) req.add_candidates()->set_arm_id(a);
    v1::ChooseResponse resp;
    ASSERT_THAT(ToAbsl(server.stub().Choose(MakeContext().get(), req, &resp)), IsOk());
    d.arm = static_cast<int>(std::find(arms.begin(), arms.end(), resp.arm_id()) - arms.begin());
    ASSERT_LT(d.arm, static_cast<int>(arms.size())) << "not a candidate: " << resp.arm_id();
  };
  auto expires = [](const Decision& d) {
    return d.group == Group::kActivated || d.group == Group::kNever;
  };
  for (Decision& d : decisions) {
    if (!expires(d)) ASSERT_NO_FATAL_FAILURE(choose(d));
  }
  // Activations and rewards of the rewarded ones, out of order.
  std::vector<int> order(kDecisions);
  for (int i = 0; i < kDecisions; ++i) order[i] = i;
  std::shuffle(order.begin(), order.end(), rng);
  int activated = 0, rewarded = 0, dropped = 0;
  for (int i : order) {
    const Decision& d = decisions[i];
    v1::ActivateResponse act;
    switch (d.group) {
      case Group::kActivatedRewarded:
        ASSERT_THAT(Activate(server, d.event_id, &act), IsOk());
        ASSERT_THAT(Reward(server, d.event_id, d.reward), IsOk());
        ++rewarded;
        break;
      case Group::kRewardedOnly:
        ASSERT_THAT(Reward(server, d.event_id, d.reward), IsOk());
        ASSERT_THAT(Activate(server, d.event_id, &act), IsOk());
        EXPECT_TRUE(act.already_active()) << "a reward activates a deferred decision";
        ++rewarded;
        break;
      case Group::kActivated:
      case Group::kNever:
        break;
    }
  }
  // The decisions that expire.
  v1::UpdateModelRequest update;
  *update.mutable_spec() = spec;
  update.mutable_spec()->mutable_reward_window()->set_seconds(kExpiryWindowSeconds);
  ASSERT_THAT(ToAbsl(server.stub().UpdateModel(MakeContext().get(), update, &model)), IsOk());
  for (Decision& d : decisions) {
    if (!expires(d)) continue;
    ASSERT_NO_FATAL_FAILURE(choose(d));
    if (d.group == Group::kNever) {
      ++dropped;
      continue;
    }
    v1::ActivateResponse act;
    ASSERT_THAT(Activate(server, d.event_id, &act), IsOk());
    EXPECT_FALSE(act.already_active());
    ASSERT_THAT(Activate(server, d.event_id, &act), IsOk());
    EXPECT_TRUE(act.already_active()) << "a second activation changes nothing";
    ++activated;
  }
  v1::ActivateResponse unknown;
  EXPECT_THAT(Activate(server, "no-such-event", &unknown),
              StatusIs(absl::StatusCode::kNotFound, ::testing::_));

  // Every window ends: the never-activated ones are dropped, the others finalised.
  PollPolicy slow;
  slow.max_wait = std::chrono::milliseconds(200);
  absl::StatusOr<v1::GetRegretResponse> done = WaitForRegret(
      server, "deferred", "every decision finalised or dropped",
      [](const v1::GetRegretResponse& r) { return r.pending() == 0; }, slow);
  ASSERT_THAT(done.status(), IsOk());
  EXPECT_EQ(done->dropped(), dropped);
  EXPECT_EQ(done->rewards_received(), rewarded);
  EXPECT_EQ(done->defaulted(), activated);
  EXPECT_EQ(done->finalized(), activated + rewarded);

  // A dropped decision cannot be activated any more.
  for (const Decision& d : decisions) {
    if (d.group != Group::kNever) continue;
    v1::ActivateResponse late;
    EXPECT_THAT(Activate(server, d.event_id, &late),
                StatusIs(absl::StatusCode::kFailedPrecondition, ::testing::_));
    break;
  }

  // Each arm: a direct ridge solve over exactly the activated decisions.
  for (int a = 0; a < static_cast<int>(arms.size()); ++a) {
    Eigen::MatrixXd precision =
        kLambda * Eigen::MatrixXd::Identity(kContextDim + 1, kContextDim + 1);
    Eigen::VectorXd b = Eigen::VectorXd::Zero(kContextDim + 1);
    int64_t count = 0;
    double reward_sum = 0.0;
    for (const Decision& d : decisions) {
      if (d.arm != a || d.group == Group::kNever) continue;
      const double r = d.group == Group::kActivated ? 0.0 : d.reward;
      precision += d.x * d.x.transpose();
      b += r * d.x;
      reward_sum += r;
      ++count;
    }
    const Eigen::VectorXd theta = precision.ldlt().solve(b);
    v1::GetArmRequest req;
    req.set_model("deferred");
    req.set_arm_id(arms[a]);
    v1::GetArmResponse arm;
    ASSERT_THAT(ToAbsl(server.stub().GetArm(MakeContext().get(), req, &arm)), IsOk());
    EXPECT_EQ(arm.update_count(), count) << arms[a];
    EXPECT_NEAR(arm.reward_sum(), reward_sum, 1e-9 * std::max(1.0, reward_sum)) << arms[a];
    ASSERT_EQ(arm.theta_size(), kContextDim + 1);
    for (int j = 0; j <= kContextDim; ++j) {
      EXPECT_NEAR(arm.theta(j), theta(j), 1e-9 * std::max(1.0, theta.norm()))
          << arms[a] << " " << j;
    }
  }

  // The decision log shows the dropped ones as such.
  v1::ExportDecisionsRequest ex;
  ex.set_model("deferred");
  auto ctx = MakeContext();
  auto reader = server.stub().ExportDecisions(ctx.get(), ex);
  std::map<v1::Outcome, int> outcomes;
  v1::DecisionRecord rec;
  while (reader->Read(&rec)) ++outcomes[rec.outcome()];
  ASSERT_THAT(ToAbsl(reader->Finish()), IsOk());
  EXPECT_EQ(outcomes[v1::DROPPED], dropped);
  EXPECT_EQ(outcomes[v1::REWARDED], rewarded);
  EXPECT_EQ(outcomes[v1::DEFAULTED], activated);
}

}  // namespace
}  // namespace integration
