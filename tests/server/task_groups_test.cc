// Task groups (issue 11) through a real BanditCore with a ManualClock:
//   - group administration and its bad input (unknown task, a model in two groups, mismatched
//     layouts, bad weights), durability across a restart, and model deletion while grouped;
//   - data sharing: each task of a group learns from every decision of the group with its own
//     rewards (arriving separately, out of order, some late) and its own default, and its
//     posterior equals a direct ridge solve over exactly that (1e-9);
//   - policy sharing: the propensity returned is the exact mixture probability
//     sum_i w_i pi_i(a), and the empirical frequencies of the arms match it within 4 sigma;
//   - the diversity report.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <algorithm>
#include <cmath>
#include <map>
#include <string>
#include <vector>

#include "bandit/random.h"
#include "bandit/v1/bandit.pb.h"
#include "server/bandit_core.h"
#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testing::AllOf;
using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;
namespace v1 = ::bandit::v1;

v1::CreateGroupRequest GroupRequest(const std::string& name, std::vector<std::string> tasks,
                                    std::vector<double> weights = {},
                                    v1::ExplorationMode mode = v1::EXPLORATION_MODE_UNSPECIFIED) {
  v1::CreateGroupRequest req;
  req.mutable_group()->set_name(name);
  for (const auto& t : tasks) req.mutable_group()->add_tasks(t);
  for (double w : weights) req.mutable_group()->add_weights(w);
  req.mutable_group()->set_default_exploration(mode);
  return req;
}

class TaskGroupsTest : public ::testing::Test {
 protected:
  void SetUp() override { ASSERT_THAT(h_.Open(), IsOk()); }

  void CreateModel(v1::ModelSpec spec) {
    v1::CreateModelRequest req;
    *req.mutable_spec() = std::move(spec);
    ASSERT_THAT(h_->admin().CreateModel(req), IsOk());
  }

  RewardVerdict Reward(const std::string& event_id, double reward, const std::string& model) {
    v1::RewardRequest req;
    req.set_event_id(event_id);
    req.set_reward(reward);
    req.set_model(model);
    absl::StatusOr<RewardVerdict> v = h_->rewards().Reward(req);
    EXPECT_THAT(v, IsOk());
    return v.ok() ? *std::move(v) : RewardVerdict{};
  }

  v1::GetArmResponse Arm(const std::string& model, const std::string& arm,
                         std::vector<double> context = {}) {
    v1::GetArmRequest req;
    req.set_model(model);
    req.set_arm_id(arm);
    for (double c : context) req.mutable_context()->add_dense(c);
    absl::StatusOr<v1::GetArmResponse> got = h_->reports().GetArm(req);
    EXPECT_THAT(got, IsOk());
    return got.ok() ? *std::move(got) : v1::GetArmResponse();
  }

  testutil::CoreHarness h_;
};

TEST_F(TaskGroupsTest, BadGroupsAreRejectedNamingTheFieldAndTheModel) {
  CreateModel(testutil::BasicSpec("a", 2));
  CreateModel(testutil::BasicSpec("b", 2));
  CreateModel(testutil::BasicSpec("c", 2));
  CreateModel(testutil::BasicSpec("wide", 3));
  v1::ModelSpec armed = testutil::BasicSpec("armed", 2);
  armed.set_arm_feature_dim(1);
  CreateModel(armed);
  GroupAdmin& g = h_->groups();

  EXPECT_THAT(g.CreateGroup(GroupRequest("g", {"a", "nope"})),
              StatusIs(absl::StatusCode::kNotFound,
                       AllOf(HasSubstr("group.tasks[1]"), HasSubstr("\"nope\""))));
  EXPECT_THAT(g.CreateGroup(GroupRequest("g", {"a", "wide"})),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       AllOf(HasSubstr("group.tasks[1]"), HasSubstr("\"wide\""),
                             HasSubstr("context_dim 3"), HasSubstr("\"a\" has 2"))));
  EXPECT_THAT(g.CreateGroup(GroupRequest("g", {"a", "armed"})),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       AllOf(HasSubstr("group.tasks[1]"), HasSubstr("arm_feature_dim"))));
  EXPECT_THAT(g.CreateGroup(GroupRequest("g", {"a", "a"})),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       AllOf(HasSubstr("group.tasks[1]"), HasSubstr("twice"))));
  EXPECT_THAT(g.CreateGroup(GroupRequest("g", {})),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("group.tasks")));
  EXPECT_THAT(g.CreateGroup(GroupRequest("G!", {"a"})),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("group.name")));
  EXPECT_THAT(g.CreateGroup(GroupRequest("g", {"a", "b"}, {1.0})),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("group.weights")));
  EXPECT_THAT(g.CreateGroup(GroupRequest("g", {"a", "b"}, {1.0, -1.0})),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("group.weights")));
  EXPECT_THAT(g.CreateGroup(GroupRequest("g", {"a", "b"}, {0.0, 0.0})),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("group.weights")));

  ASSERT_THAT(g.CreateGroup(GroupRequest("g", {"a", "b"})), IsOk());
  EXPECT_THAT(g.CreateGroup(GroupRequest("g", {"c"})),
              StatusIs(absl::StatusCode::kAlreadyExists, HasSubstr("group.name")));
  // A model is a task of one group at most.
  EXPECT_THAT(g.CreateGroup(GroupRequest("h", {"c", "b"})),
              StatusIs(absl::StatusCode::kInvalidArgument,
                       AllOf(HasSubstr("group.tasks[1]"), HasSubstr("\"b\""),
                             HasSubstr("task group \"g\""))));
  v1::GetGroupRequest get;
  get.set_name("nope");
  EXPECT_THAT(g.GetGroup(get), StatusIs(absl::StatusCode::kNotFound, HasSubstr("name")));
  v1::DeleteGroupRequest del;
  del.set_name("nope");
  EXPECT_THAT(g.DeleteGroup(del), StatusIs(absl::StatusCode::kNotFound, HasSubstr("name")));

  // A task cannot be deleted while its group exists.
  v1::DeleteModelRequest delete_b;
  delete_b.set_name("b");
  EXPECT_THAT(h_->admin().DeleteModel(delete_b),
              StatusIs(absl::StatusCode::kFailedPrecondition, HasSubstr("task group \"g\"")));

  // Policy sharing needs a group.
  v1::ChooseRequest choose = testutil::MakeChoose("c", {1, 0}, {"x", "y"});
  choose.set_exploration(v1::POLICY_SHARING);
  v1::ChooseResponse resp;
  EXPECT_THAT(h_->decisions().Choose(choose, &resp),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("exploration")));
  choose.set_exploration(static_cast<v1::ExplorationMode>(9));
  EXPECT_THAT(h_->decisions().Choose(choose, &resp),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("exploration")));

  // A group decision's reward must name its task.
  ASSERT_THAT(h_->decisions().Choose(testutil::MakeChoose("a", {1, 0}, {"x", "y"}, "e1"), &resp),
              IsOk());
  EXPECT_EQ(resp.group(), "g");
  EXPECT_EQ(resp.acting_task(), "a");
  RewardVerdict v = Reward("e1", 1.0, "");
  EXPECT_EQ(v.kind, RewardVerdictKind::kInvalid);
  EXPECT_THAT(v.message, AllOf(HasSubstr("model"), HasSubstr("task group \"g\"")));
  EXPECT_THAT(VerdictStatus(v), StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("model")));
  // An unknown task name is NOT_FOUND naming `model`; a model outside the group knows no such
  // event.
  v = Reward("e1", 1.0, "nope");
  EXPECT_EQ(v.kind, RewardVerdictKind::kUnknown);
  EXPECT_THAT(v.message, HasSubstr("model"));
  EXPECT_EQ(Reward("e1", 1.0, "c").kind, RewardVerdictKind::kUnknown);
  // A reused client event id is ALREADY_EXISTS for the group too.
  EXPECT_THAT(h_->decisions().Choose(testutil::MakeChoose("b", {1, 0}, {"x"}, "e1"), &resp),
              StatusIs(absl::StatusCode::kAlreadyExists, HasSubstr("event_id")));

  // Groups survive a restart; after DeleteGroup the tasks are plain models again.
  ASSERT_THAT(h_.Restart(), IsOk());
  v1::ListGroupsResponse list = h_->groups().ListGroups();
  ASSERT_EQ(list.groups_size(), 1);
  EXPECT_EQ(list.groups(0).name(), "g");
  EXPECT_THAT(list.groups(0).tasks(), testing::ElementsAre("a", "b"));
  EXPECT_EQ(list.groups(0).default_exploration(), v1::OWN);
  del.set_name("g");
  ASSERT_THAT(h_->groups().DeleteGroup(del), IsOk());
  EXPECT_EQ(h_->groups().ListGroups().groups_size(), 0);
  // Its pending rows still take their per-task rewards.
  EXPECT_EQ(Reward("e1", 1.0, "b").kind, RewardVerdictKind::kAccepted);
  EXPECT_THAT(h_->admin().DeleteModel(delete_b), IsOk());
  ASSERT_THAT(h_.Restart(), IsOk());
  EXPECT_EQ(h_->groups().ListGroups().groups_size(), 0);
}

// Three tasks with their own default rewards, reward windows and policies; decisions on behalf
// of each, in both modes; each task's rewards arrive separately and shuffled, some after its
// window. Every task's posterior must equal ridge over all the group's decisions with that
// task's accepted rewards (default otherwise).
TEST_F(TaskGroupsTest, EveryTaskLearnsEveryDecisionWithItsOwnRewards) {
  constexpr int kContextDim = 3, kArms = 4, kDecisions = 120;
  const std::vector<std::string> tasks = {"click", "cart", "buy"};
  const double defaults[] = {0.0, 0.1, 0.2};
  const int64_t windows_s[] = {60, 120, 30};
  const v1::Policy policies[] = {v1::LINUCB, v1::EPSILON_GREEDY, v1::LINEAR_TS};
  for (int t = 0; t < 3; ++t) {
    v1::ModelSpec spec = testutil::BasicSpec(tasks[t], kContextDim, windows_s[t]);
    spec.set_default_reward(defaults[t]);
    spec.set_policy(policies[t]);
    spec.set_seed(11 + t);
    CreateModel(spec);
  }
  ASSERT_THAT(h_->groups().CreateGroup(GroupRequest("shop", tasks, {1, 2, 1})), IsOk());

  struct Decision {
    std::string id;
    Eigen::VectorXd x;  // [1, context]
    int arm = 0;
  };
  std::vector<Decision> decisions;
  bandit::Rng rng(777);
  const std::vector<const char*> arms = {"a0", "a1", "a2", "a3"};
  for (int i = 0; i < kDecisions; ++i) {
    v1::ChooseRequest req;
    req.set_model(tasks[i % 3]);
    req.set_exploration(i % 2 == 0 ? v1::OWN : v1::POLICY_SHARING);
    Decision d;
    d.x.resize(kContextDim + 1);
    d.x(0) = 1.0;
    for (int j = 0; j < kContextDim; ++j) {
      d.x(j + 1) = rng.Normal();
      req.mutable_context()->add_dense(d.x(j + 1));
    }
    for (const char* a : arms) req.add_candidates()->set_arm_id(a);
    v1::ChooseResponse resp;
    ASSERT_THAT(h_->decisions().Choose(req, &resp), IsOk());
    d.id = resp.event_id();
    d.arm = static_cast<int>(std::find(arms.begin(), arms.end(), resp.arm_id()) - arms.begin());
    ASSERT_LT(d.arm, kArms);
    decisions.push_back(d);
    h_.clock().Advance(100'000);  // 0.1 s between decisions
  }
  // (decision, task, reward) triples for ~60% of the pairs, shuffled across tasks and events.
  struct Pending {
    int decision, task;
    double reward;
  };
  std::vector<Pending> rewards;
  for (int i = 0; i < kDecisions; ++i) {
    for (int t = 0; t < 3; ++t) {
      if (rng.Uniform() < 0.6) rewards.push_back({i, t, rng.Uniform()});
    }
  }
  for (size_t i = rewards.size(); i > 1; --i) std::swap(rewards[i - 1], rewards[rng.Below(i)]);
  std::map<std::pair<int, int>, double> accepted;
  // Deliver half, then move the clock past the 30 s window of "buy": decisions span [0, 12 s),
  // so at 52 s every "buy" decision is late and no "click" (60 s) or "cart" (120 s) one is.
  const size_t half = rewards.size() / 2;
  for (size_t i = 0; i < rewards.size(); ++i) {
    if (i == half) ASSERT_THAT(h_.AdvanceAndExpire(40'000'000), IsOk());
    const Pending& r = rewards[i];
    const RewardVerdict v = Reward(decisions[r.decision].id, r.reward, tasks[r.task]);
    const bool late = i >= half && r.task == 2;
    EXPECT_EQ(v.kind, late ? RewardVerdictKind::kLate : RewardVerdictKind::kAccepted) << v.message;
    if (v.kind == RewardVerdictKind::kAccepted) accepted[{r.decision, r.task}] = r.reward;
    if (v.kind == RewardVerdictKind::kLate) {
      EXPECT_THAT(v.message, HasSubstr(decisions[r.decision].id + "\" of task \"buy\""));
    }
  }
  // A second reward for a task is a duplicate; another task's first reward is not.
  ASSERT_FALSE(rewards.empty());
  const Pending& some = rewards[0];
  EXPECT_EQ(Reward(decisions[some.decision].id, 0.5, tasks[some.task]).kind,
            RewardVerdictKind::kDuplicate);

  const int d = kContextDim + 1;
  auto expect_reference_posteriors = [&](const std::string& when) {
    SCOPED_TRACE(when);
    for (int t = 0; t < 3; ++t) {
      SCOPED_TRACE(tasks[t]);
      std::vector<Eigen::MatrixXd> a(kArms, Eigen::MatrixXd::Identity(d, d));
      std::vector<Eigen::VectorXd> b(kArms, Eigen::VectorXd::Zero(d));
      std::vector<int> n(kArms, 0);
      for (int i = 0; i < kDecisions; ++i) {
        const Decision& dec = decisions[i];
        auto it = accepted.find({i, t});
        const double r = it != accepted.end() ? it->second : defaults[t];
        a[dec.arm] += dec.x * dec.x.transpose();
        b[dec.arm] += r * dec.x;
        ++n[dec.arm];
      }
      for (int k = 0; k < kArms; ++k) {
        const v1::GetArmResponse got = Arm(tasks[t], arms[k]);
        EXPECT_EQ(got.update_count(), n[k]) << arms[k];
        const Eigen::VectorXd want = a[k].llt().solve(b[k]);
        ASSERT_EQ(got.theta_size(), d);
        const Eigen::VectorXd theta = Eigen::Map<const Eigen::VectorXd>(got.theta().data(), d);
        EXPECT_LE((theta - want).cwiseAbs().maxCoeff(), 1e-9 * std::max(1.0, want.norm()))
            << arms[k] << " theta " << theta.transpose() << " want " << want.transpose();
      }
      v1::GetRegretRequest rr;
      rr.set_model(tasks[t]);
      absl::StatusOr<v1::GetRegretResponse> regret = h_->reports().GetRegret(rr);
      ASSERT_THAT(regret, IsOk());
      EXPECT_EQ(regret->decisions(), kDecisions);
      int64_t rewarded = 0;
      for (const auto& [key, r] : accepted) rewarded += key.second == t;
      EXPECT_EQ(regret->rewards_received(), rewarded);
    }
  };
  // Before the windows of "click" and "cart" end, their rows are learned with the imputed
  // default (so the posteriors are already the reference); after, with the final rewards.
  ASSERT_THAT(h_->Drain(), IsOk());
  expect_reference_posteriors("while click and cart rows are pending");
  ASSERT_THAT(h_.AdvanceAndExpire(200'000'000), IsOk());  // every window over
  expect_reference_posteriors("after every window");
  for (const auto& t : tasks) {
    v1::GetRegretRequest rr;
    rr.set_model(t);
    absl::StatusOr<v1::GetRegretResponse> regret = h_->reports().GetRegret(rr);
    ASSERT_THAT(regret, IsOk());
    EXPECT_EQ(regret->pending(), 0) << t;
    EXPECT_EQ(regret->finalized(), kDecisions) << t;
  }

  // The report: each task's regret beside the spectrum of e_a (x) x under the greedy policies.
  v1::GetGroupRequest get;
  get.set_name("shop");
  absl::StatusOr<v1::GetGroupResponse> report = h_->groups().GetGroup(get);
  ASSERT_THAT(report, IsOk());
  ASSERT_EQ(report->task_regret_size(), 3);
  EXPECT_EQ(report->task_regret(1).model(), "cart");
  const v1::GroupDiversity& div = report->diversity();
  EXPECT_EQ(div.decisions(), kDecisions);
  EXPECT_EQ(div.dimension(), kArms * d);
  EXPECT_EQ(div.eigenvalues_size(), kArms * d);
  int64_t picks = 0;
  for (const auto& [arm, count] : div.greedy_picks()) picks += count;
  EXPECT_EQ(picks, 3 * kDecisions);
  EXPECT_GE(div.effective_rank(), 1.0);
  EXPECT_LE(div.effective_rank(), kArms * d + 1e-9);
  EXPECT_EQ(div.min_eigenvalue(), div.eigenvalues(0));
  double trace = 0;
  for (double e : div.eigenvalues()) trace += e;
  // trace of (1/n) sum phi phi^T = mean of |x|^2 over the (task, decision) pairs.
  double mean_sq = 0;
  for (const Decision& dec : decisions) mean_sq += dec.x.squaredNorm();
  EXPECT_NEAR(trace, mean_sq / kDecisions, 1e-9 * mean_sq);
}

// Policy sharing: with the posteriors held fixed (deferred decisions are not learned), the
// propensity of every Choose is the mixture sum_i w_i pi_i(a) of epsilon-greedy tasks whose
// greedy arms differ, and the arms' frequencies over many decisions match it within 4 sigma.
TEST_F(TaskGroupsTest, PolicySharingPropensityIsTheMixtureAndMatchesFrequencies) {
  constexpr double kEpsilon = 0.3;
  constexpr int kArms = 4, kCalls = 3000;
  const std::vector<std::string> tasks = {"t0", "t1", "t2"};
  const std::vector<double> weights = {1.0, 2.0, 1.0};
  const int greedy[] = {0, 2, 3};
  const std::vector<const char*> arms = {"a0", "a1", "a2", "a3"};
  for (int t = 0; t < 3; ++t) {
    v1::ModelSpec spec = testutil::BasicSpec(tasks[t], 1);
    spec.set_policy(v1::EPSILON_GREEDY);
    spec.set_epsilon(kEpsilon);
    spec.set_seed(100 + t);
    CreateModel(spec);
  }
  ASSERT_THAT(h_->groups().CreateGroup(GroupRequest("mix", tasks, weights, v1::POLICY_SHARING)),
              IsOk());
  // Warm-up: every arm chosen (as the only candidate) twice; task t rewards only its greedy arm.
  for (int rep = 0; rep < 2; ++rep) {
    for (int k = 0; k < kArms; ++k) {
      v1::ChooseResponse resp;
      ASSERT_THAT(h_->decisions().Choose(testutil::MakeChoose("t0", {1.0}, {arms[k]}), &resp),
                  IsOk());
      for (int t = 0; t < 3; ++t) {
        if (greedy[t] == k) {
          ASSERT_EQ(Reward(resp.event_id(), 1.0, tasks[t]).kind, RewardVerdictKind::kAccepted);
        }
      }
    }
  }
  ASSERT_THAT(h_->Drain(), IsOk());
  // Each task's greedy arm, as its posterior means say.
  for (int t = 0; t < 3; ++t) {
    int best = -1;
    double best_mean = -1e9;
    for (int k = 0; k < kArms; ++k) {
      const double mean = Arm(tasks[t], arms[k], {1.0}).mean();
      if (mean > best_mean) best_mean = mean, best = k;
    }
    ASSERT_EQ(best, greedy[t]) << tasks[t];
  }
  std::vector<double> mixture(kArms, 0.0);
  for (int t = 0; t < 3; ++t) {
    for (int k = 0; k < kArms; ++k) {
      mixture[k] += weights[t] / 4.0 * (kEpsilon / kArms + (k == greedy[t] ? 1 - kEpsilon : 0));
    }
  }
  std::vector<int> counts(kArms, 0);
  std::map<std::string, int> acting;
  for (int i = 0; i < kCalls; ++i) {
    v1::ChooseRequest req = testutil::MakeChoose(tasks[i % 3], {1.0}, {"a0", "a1", "a2", "a3"});
    req.set_defer_learning(true);  // never activated: the posteriors stay as they are
    v1::ChooseResponse resp;
    ASSERT_THAT(h_->decisions().Choose(req, &resp), IsOk());
    const int k = resp.arm_id()[1] - '0';
    ++counts[k];
    ++acting[resp.acting_task()];
    ASSERT_NEAR(resp.propensity(), mixture[k], 1e-12) << "arm " << k;
  }
  for (int k = 0; k < kArms; ++k) {
    const double p = mixture[k];
    const double sigma = std::sqrt(p * (1 - p) / kCalls);
    EXPECT_NEAR(counts[k] / static_cast<double>(kCalls), p, 4 * sigma) << "arm " << k;
  }
  // The acting task is drawn by weight (1/4, 1/2, 1/4), whoever asked.
  const double sigma_half = std::sqrt(0.25 / kCalls);
  EXPECT_NEAR(acting["t1"] / static_cast<double>(kCalls), 0.5, 4 * sigma_half);

  // OWN overrides the group's default: the requester's own epsilon-greedy distribution.
  v1::ChooseRequest own = testutil::MakeChoose("t1", {1.0}, {"a0", "a1", "a2", "a3"});
  own.set_exploration(v1::OWN);
  own.set_defer_learning(true);
  v1::ChooseResponse resp;
  ASSERT_THAT(h_->decisions().Choose(own, &resp), IsOk());
  EXPECT_EQ(resp.acting_task(), "t1");
  const int k = resp.arm_id()[1] - '0';
  EXPECT_NEAR(resp.propensity(), kEpsilon / kArms + (k == greedy[1] ? 1 - kEpsilon : 0), 1e-12);
}

// Activating a deferred group decision activates it for every task.
TEST_F(TaskGroupsTest, ActivateReachesEveryTask) {
  const std::vector<std::string> tasks = {"p", "q"};
  for (const auto& t : tasks) CreateModel(testutil::BasicSpec(t, 2));
  ASSERT_THAT(h_->groups().CreateGroup(GroupRequest("pq", tasks)), IsOk());
  v1::ChooseRequest req = testutil::MakeChoose("p", {1, 2}, {"x"}, "shown");
  req.set_defer_learning(true);
  v1::ChooseResponse resp;
  ASSERT_THAT(h_->decisions().Choose(req, &resp), IsOk());
  ASSERT_THAT(h_->Drain(), IsOk());
  EXPECT_EQ(Arm("q", "x").update_count(), 0);
  v1::ActivateRequest activate;
  activate.set_event_id("shown");
  absl::StatusOr<RewardVerdict> v = h_->rewards().Activate(activate);
  ASSERT_THAT(v, IsOk());
  EXPECT_EQ(v->kind, RewardVerdictKind::kAccepted);
  ASSERT_THAT(h_->Drain(), IsOk());
  for (const auto& t : tasks) EXPECT_EQ(Arm(t, "x").update_count(), 1) << t;
  v = h_->rewards().Activate(activate);
  ASSERT_THAT(v, IsOk());
  EXPECT_EQ(v->kind, RewardVerdictKind::kDuplicate);

  // After the group is deleted, naming a task activates that task's row only.
  req.set_event_id("later");
  req.mutable_candidates(0)->set_arm_id("y");
  ASSERT_THAT(h_->decisions().Choose(req, &resp), IsOk());
  v1::DeleteGroupRequest del;
  del.set_name("pq");
  ASSERT_THAT(h_->groups().DeleteGroup(del), IsOk());
  activate.set_event_id("later");
  activate.set_model("q");
  v = h_->rewards().Activate(activate);
  ASSERT_THAT(v, IsOk());
  EXPECT_EQ(v->kind, RewardVerdictKind::kAccepted) << v->message;
  ASSERT_THAT(h_->Drain(), IsOk());
  EXPECT_EQ(Arm("q", "y").update_count(), 1);
  EXPECT_EQ(Arm("p", "y").update_count(), 0);
}

}  // namespace
}  // namespace server
