// Task groups against the real server (issue 11): a group of 3 tasks (click / cart / buy, each
// with its own policy, default reward and window) over gRPC. Decisions are made on behalf of
// every task in both exploration modes; each task's rewards arrive separately and shuffled
// across tasks and events; the server is SIGKILLed part way through the rewards and restarted
// (the group, its pending rows and the unapplied log tail must survive), more decisions follow,
// then the remaining rewards. Every task's posterior must equal a direct ridge solve over all the
// group's decisions with that task's own rewards (its default where it sent none), to 1e-9.
// Bad input gets INVALID_ARGUMENT / NOT_FOUND naming the field.
//
// The windows are long (10 min), so nothing expires during the test: every decision is learned
// at once with its task's default (imputation) and corrected exactly by its reward, which makes
// the posteriors the reference as soon as the learner has applied the log.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <iostream>
#include <map>
#include <string>
#include <vector>

#include "bandit/random.h"
#include "tests/integration/server_harness.h"
#include "tests/testutil/status_matchers.h"

namespace integration {
namespace {

namespace v1 = ::bandit::v1;
using ::testing::AllOf;
using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;

constexpr int kContextDim = 4;  // + bias
constexpr int kArms = 5;
constexpr int kPerPhase = 150;  // decisions before the kill, and again after the restart
const std::vector<std::string> kTasks = {"click", "cart", "buy"};
constexpr double kDefaults[] = {0.0, 0.1, 0.2};
constexpr v1::Policy kPolicies[] = {v1::LINUCB, v1::EPSILON_GREEDY, v1::LINEAR_TS};
// Sums of a few hundred terms of magnitude <= ~10 and a well-conditioned 5x5 solve (A >= I):
// rounding is ~1e-13 relative; one reward lost, doubled or given to the wrong task moves theta
// by >= 1e-3.
constexpr double kTol = 1e-9;

std::string ArmId(int k) { return "arm-" + std::to_string(k); }

absl::Status CreateModel(ServerHarness& s, const std::string& name, int context_dim,
                         v1::Policy policy, double default_reward) {
  v1::CreateModelRequest req;
  v1::ModelSpec* spec = req.mutable_spec();
  spec->set_name(name);
  spec->set_context_dim(context_dim);
  spec->set_policy(policy);
  spec->set_default_reward(default_reward);
  spec->mutable_reward_window()->set_seconds(600);
  spec->set_seed(31);
  v1::Model resp;
  return ToAbsl(s.stub().CreateModel(MakeContext().get(), req, &resp));
}

absl::Status CreateGroup(ServerHarness& s, const std::string& name,
                         const std::vector<std::string>& tasks, std::vector<double> weights = {}) {
  v1::CreateGroupRequest req;
  req.mutable_group()->set_name(name);
  for (const auto& t : tasks) req.mutable_group()->add_tasks(t);
  for (double w : weights) req.mutable_group()->add_weights(w);
  v1::TaskGroup resp;
  return ToAbsl(s.stub().CreateGroup(MakeContext().get(), req, &resp));
}

absl::Status Reward(ServerHarness& s, const std::string& id, const std::string& model,
                    double reward, bool* duplicate = nullptr) {
  v1::RewardRequest req;
  req.set_event_id(id);
  req.set_model(model);
  req.set_reward(reward);
  v1::RewardResponse resp;
  absl::Status st = ToAbsl(s.stub().Reward(MakeContext().get(), req, &resp));
  if (duplicate != nullptr) *duplicate = resp.duplicate();
  return st;
}

struct Decision {
  std::string id;
  Eigen::VectorXd x;  // [1, context]
  int arm = -1;
};

class TaskGroupsIntegrationTest : public ::testing::Test {
 protected:
  void SetUp() override {
    auto server = ServerHarness::Start(ServerOptions());
    if (!server.ok() && server.status().code() == absl::StatusCode::kFailedPrecondition) {
      GTEST_SKIP() << server.status().ToString();
    }
    ASSERT_THAT(server.status(), IsOk());
    server_ = std::move(*server);
  }

  // One Choose on behalf of tasks[i % 3], OWN on even i, POLICY_SHARING on odd i.
  Decision Choose(int i, bandit::Rng& rng) {
    v1::ChooseRequest req;
    req.set_model(kTasks[i % 3]);
    req.set_event_id("g-" + std::to_string(i));
    req.set_exploration(i % 2 == 0 ? v1::OWN : v1::POLICY_SHARING);
    Decision d;
    d.id = req.event_id();
    d.x.resize(kContextDim + 1);
    d.x(0) = 1.0;
    for (int j = 0; j < kContextDim; ++j) {
      d.x(j + 1) = rng.Normal();
      req.mutable_context()->add_dense(d.x(j + 1));
    }
    for (int k = 0; k < kArms; ++k) req.add_candidates()->set_arm_id(ArmId(k));
    v1::ChooseResponse resp;
    EXPECT_THAT(ToAbsl(server_->stub().Choose(MakeContext().get(), req, &resp)), IsOk()) << d.id;
    EXPECT_EQ(resp.event_id(), d.id);
    EXPECT_EQ(resp.group(), "shop");
    for (int k = 0; k < kArms; ++k) {
      if (resp.arm_id() == ArmId(k)) d.arm = k;
    }
    EXPECT_GE(d.arm, 0) << "unknown arm " << resp.arm_id();
    return d;
  }

  std::unique_ptr<ServerHarness> server_;
};

TEST_F(TaskGroupsIntegrationTest, EveryTaskMatchesRidgeOverTheGroupsDecisionsAcrossSigkill) {
  ServerHarness& s = *server_;
  for (int t = 0; t < 3; ++t) {
    ASSERT_THAT(CreateModel(s, kTasks[t], kContextDim, kPolicies[t], kDefaults[t]), IsOk());
  }
  ASSERT_THAT(CreateGroup(s, "shop", kTasks, {1, 2, 1}), IsOk());

  bandit::Rng rng(4242);
  std::vector<Decision> decisions;
  for (int i = 0; i < kPerPhase; ++i) decisions.push_back(Choose(i, rng));
  if (HasFailure()) return;

  struct Sent {
    int decision, task;
    double reward;
  };
  auto draw_rewards = [&](int begin, int end) {
    std::vector<Sent> out;
    for (int i = begin; i < end; ++i) {
      for (int t = 0; t < 3; ++t) {
        if (rng.Uniform() < 0.6) out.push_back({i, t, rng.Uniform()});
      }
    }
    for (size_t i = out.size(); i > 1; --i) std::swap(out[i - 1], out[rng.Below(i)]);
    return out;
  };
  std::map<std::pair<int, int>, double> accepted;
  std::vector<Sent> first = draw_rewards(0, kPerPhase);
  const size_t before_kill = first.size() * 2 / 5;
  for (size_t k = 0; k < before_kill; ++k) {
    const Sent& r = first[k];
    ASSERT_THAT(Reward(s, decisions[r.decision].id, kTasks[r.task], r.reward), IsOk());
    accepted[{r.decision, r.task}] = r.reward;
  }
  // No Drain: the learner may still be behind; the log tail must be applied after the restart.
  ASSERT_THAT(s.Kill(), IsOk());
  ASSERT_THAT(s.Restart(), IsOk());

  // The group is back, and new decisions write a row for every task again.
  v1::ListGroupsResponse groups;
  ASSERT_THAT(ToAbsl(s.stub().ListGroups(MakeContext().get(), v1::ListGroupsRequest(), &groups)),
              IsOk());
  ASSERT_EQ(groups.groups_size(), 1);
  EXPECT_THAT(groups.groups(0).tasks(), testing::ElementsAre("click", "cart", "buy"));
  for (int i = kPerPhase; i < 2 * kPerPhase; ++i) decisions.push_back(Choose(i, rng));
  if (HasFailure()) return;

  // Acknowledged rewards survived: resent with another value, they are duplicates.
  for (size_t k = 0; k < std::min<size_t>(before_kill, 20); ++k) {
    const Sent& r = first[k];
    bool duplicate = false;
    ASSERT_THAT(Reward(s, decisions[r.decision].id, kTasks[r.task], 1.0 - r.reward, &duplicate),
                IsOk());
    EXPECT_TRUE(duplicate) << decisions[r.decision].id << " " << kTasks[r.task];
  }
  std::vector<Sent> rest(first.begin() + before_kill, first.end());
  for (const Sent& r : draw_rewards(kPerPhase, 2 * kPerPhase)) rest.push_back(r);
  for (size_t i = rest.size(); i > 1; --i) std::swap(rest[i - 1], rest[rng.Below(i)]);
  for (const Sent& r : rest) {
    bool duplicate = true;
    ASSERT_THAT(Reward(s, decisions[r.decision].id, kTasks[r.task], r.reward, &duplicate), IsOk());
    EXPECT_FALSE(duplicate);
    accepted[{r.decision, r.task}] = r.reward;
  }
  std::cout << "[task groups] " << decisions.size() << " decisions, " << accepted.size()
            << " per-task rewards, " << before_kill << " acknowledged before SIGKILL" << std::endl;

  const int n = static_cast<int>(decisions.size());
  std::vector<std::string> arm_ids;
  for (int k = 0; k < kArms; ++k) arm_ids.push_back(ArmId(k));
  const int d = kContextDim + 1;
  for (int t = 0; t < 3; ++t) {
    SCOPED_TRACE(kTasks[t]);
    int64_t rewarded = 0;
    for (const auto& [key, r] : accepted) rewarded += key.second == t;
    // Every decision learned (at once, imputed) and every reward applied.
    ASSERT_THAT(WaitForRegret(s, kTasks[t], "every reward of the task applied",
                              [&](const v1::GetRegretResponse& r) {
                                return r.decisions() == n && r.rewards_received() == rewarded;
                              }),
                IsOk());
    absl::StatusOr<std::vector<v1::GetArmResponse>> arms =
        WaitForArms(s, kTasks[t], arm_ids, "every decision learned",
                    [&](const std::vector<v1::GetArmResponse>& a) { return TotalUpdates(a) >= n; });
    ASSERT_THAT(arms, IsOk());
    EXPECT_EQ(TotalUpdates(*arms), n);
    std::vector<Eigen::MatrixXd> a(kArms, Eigen::MatrixXd::Identity(d, d));
    std::vector<Eigen::VectorXd> b(kArms, Eigen::VectorXd::Zero(d));
    for (int i = 0; i < n; ++i) {
      auto it = accepted.find({i, t});
      a[decisions[i].arm] += decisions[i].x * decisions[i].x.transpose();
      b[decisions[i].arm] += (it != accepted.end() ? it->second : kDefaults[t]) * decisions[i].x;
    }
    for (int k = 0; k < kArms; ++k) {
      const v1::GetArmResponse& got = (*arms)[k];
      const Eigen::VectorXd want = a[k].llt().solve(b[k]);
      ASSERT_EQ(got.theta_size(), d);
      const Eigen::VectorXd theta = Eigen::Map<const Eigen::VectorXd>(got.theta().data(), d);
      EXPECT_LE((theta - want).cwiseAbs().maxCoeff(), kTol * std::max(1.0, want.norm()))
          << ArmId(k) << ": theta " << theta.transpose() << ", ridge " << want.transpose();
    }
  }

  // The report lists each task's regret; the export shows the client's event ids.
  v1::GetGroupRequest get;
  get.set_name("shop");
  v1::GetGroupResponse report;
  ASSERT_THAT(ToAbsl(s.stub().GetGroup(MakeContext().get(), get, &report)), IsOk());
  ASSERT_EQ(report.task_regret_size(), 3);
  EXPECT_EQ(report.task_regret(2).model(), "buy");
  EXPECT_EQ(report.task_regret(2).decisions(), n);
  EXPECT_EQ(report.diversity().decisions(), kPerPhase);  // in memory: since the restart
  v1::ExportDecisionsRequest exp;
  exp.set_model("cart");
  auto ctx = MakeContext();
  auto reader = s.stub().ExportDecisions(ctx.get(), exp);
  v1::DecisionRecord rec;
  int exported = 0;
  while (reader->Read(&rec)) {
    ++exported;
    EXPECT_EQ(rec.event_id().rfind("g-", 0), 0u) << rec.event_id();
    EXPECT_EQ(rec.event_id().find('\x1f'), std::string::npos);
  }
  EXPECT_THAT(ToAbsl(reader->Finish()), IsOk());
  EXPECT_GT(exported, 0);  // the rewarded decisions of "cart" are finalised
}

TEST_F(TaskGroupsIntegrationTest, BadInputNamesTheField) {
  ServerHarness& s = *server_;
  ASSERT_THAT(CreateModel(s, "a", 2, v1::LINUCB, 0), IsOk());
  ASSERT_THAT(CreateModel(s, "b", 2, v1::LINUCB, 0), IsOk());
  ASSERT_THAT(CreateModel(s, "c", 2, v1::LINUCB, 0), IsOk());
  ASSERT_THAT(CreateModel(s, "wide", 3, v1::LINUCB, 0), IsOk());
  EXPECT_THAT(CreateGroup(s, "g", {"a", "missing"}),
              StatusIs(absl::StatusCode::kNotFound, HasSubstr("group.tasks[1]")));
  EXPECT_THAT(CreateGroup(s, "g", {"a", "wide"}),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       AllOf(HasSubstr("group.tasks[1]"), HasSubstr("context_dim"))));
  ASSERT_THAT(CreateGroup(s, "g", {"a", "b"}), IsOk());
  EXPECT_THAT(CreateGroup(s, "h", {"c", "a"}),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       AllOf(HasSubstr("group.tasks[1]"), HasSubstr("\"a\""), HasSubstr("\"g\""))));
  v1::GetGroupRequest get;
  get.set_name("nope");
  v1::GetGroupResponse group;
  EXPECT_THAT(ToAbsl(s.stub().GetGroup(MakeContext().get(), get, &group)),
              StatusIs(absl::StatusCode::kNotFound, HasSubstr("name")));

  // Choose for an unknown task: NOT_FOUND naming model.
  v1::ChooseRequest choose;
  choose.set_model("nope");
  choose.mutable_context()->add_dense(1);
  choose.mutable_context()->add_dense(0);
  choose.add_candidates()->set_arm_id("x");
  v1::ChooseResponse resp;
  EXPECT_THAT(ToAbsl(s.stub().Choose(MakeContext().get(), choose, &resp)),
              StatusIs(absl::StatusCode::kNotFound, HasSubstr("model")));
  choose.set_model("a");
  choose.set_event_id("e");
  ASSERT_THAT(ToAbsl(s.stub().Choose(MakeContext().get(), choose, &resp)), IsOk());
  EXPECT_EQ(resp.acting_task(), "a");
  // A group decision's reward without the task: INVALID_ARGUMENT naming model and the group.
  EXPECT_THAT(Reward(s, "e", "", 1.0), StatusIs(absl::StatusCode::kInvalidArgument,
                                                AllOf(HasSubstr("model"), HasSubstr("\"g\""))));
  EXPECT_THAT(Reward(s, "e", "nope", 1.0),
              StatusIs(absl::StatusCode::kNotFound, HasSubstr("model")));
  EXPECT_THAT(Reward(s, "e", "b", 1.0), IsOk());
  // Deleting a task while its group exists names the group.
  v1::DeleteModelRequest del;
  del.set_name("b");
  v1::DeleteModelResponse del_resp;
  EXPECT_THAT(ToAbsl(s.stub().DeleteModel(MakeContext().get(), del, &del_resp)),
              StatusIs(absl::StatusCode::kFailedPrecondition, HasSubstr("\"g\"")));
}

}  // namespace
}  // namespace integration
