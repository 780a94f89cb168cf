// The learner against a reference model (STYLE.md, "Test against a reference model"): a random
// but seeded stream of decisions over several arms, rewards out of order, duplicates, invalid
// and late rewards, unknown events, and expiries driven by a ManualClock is run against a real
// BanditCore and, beside it, against a trivially correct reference that tracks each decision's
// fate and solves each arm's ridge regression directly over every decision: the server learns
// each one at once with the imputed default reward and replaces it by the real reward when that
// arrives, so a pending decision counts with the default reward and a finalised one with its
// final reward.
// After Drain every arm's stored posterior and the model's counters must match the reference,
// also after destroying the core and opening it again on the same directory.
#include "server/learner.h"

#include <chrono>
#include <cmath>
#include <future>
#include <cstdint>
#include <map>
#include <optional>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "absl/strings/str_cat.h"
#include "bandit/v1/bandit.pb.h"
#include "server/bandit_core.h"
#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testutil::IsOk;

constexpr char kModel[] = "learn";
constexpr int kContextDim = 3;
constexpr int kDim = 1 + kContextDim;  // bias, no arm features
constexpr int kArms = 5;
constexpr double kRidgeLambda = 2.0;
constexpr double kDefaultReward = 0.1;
constexpr int64_t kWindowUs = 10'000'000;
constexpr double kTolerance = 1e-9;

// What the server should have done with each decision, decided from the requests alone.
class ReferenceLearner {
 public:
  struct Decision {
    std::string arm;
    Eigen::VectorXd x;  // [1 | context]
    int64_t deadline_us = 0;
    std::optional<double> reward;  // an accepted reward
    bool expired = false;          // an EXPIRE was logged (no reward before the deadline)
    bool finalised() const { return reward.has_value() || expired; }
  };

  void Decide(const std::string& id, const std::string& arm, const Eigen::VectorXd& x,
              int64_t deadline_us) {
    decisions_[id] = Decision{arm, x, deadline_us, std::nullopt, false};
  }

  // The verdict a reward must get at now_us, recorded.
  RewardVerdictKind Reward(const std::string& id, double reward, int64_t now_us) {
    auto it = decisions_.find(id);
    if (it == decisions_.end()) return Count(RewardVerdictKind::kUnknown);
    Decision& d = it->second;
    if (reward < 0.0 || reward > 1.0) return Count(RewardVerdictKind::kInvalid);
    if (d.reward.has_value()) return Count(RewardVerdictKind::kDuplicate);
    if (d.expired || now_us > d.deadline_us) return Count(RewardVerdictKind::kLate);
    d.reward = reward;
    return Count(RewardVerdictKind::kAccepted);
  }

  // The expiry scan at now_us: every unrewarded decision whose deadline is before now_us.
  void ExpireDue(int64_t now_us) {
    for (auto& [id, d] : decisions_) {
      if (!d.finalised() && d.deadline_us < now_us) d.expired = true;
    }
  }

  // The ridge posterior of `arm` solved directly: A = lambda I + sum x x^T, b = sum r x.
  struct ArmFit {
    Eigen::VectorXd theta = Eigen::VectorXd::Zero(kDim);
    int64_t updates = 0;
    double reward_sum = 0.0;
  };
  ArmFit Fit(const std::string& arm) const {
    Eigen::MatrixXd a = kRidgeLambda * Eigen::MatrixXd::Identity(kDim, kDim);
    Eigen::VectorXd b = Eigen::VectorXd::Zero(kDim);
    ArmFit fit;
    for (const auto& [id, d] : decisions_) {
      if (d.arm != arm) continue;
      const double r = d.reward.value_or(kDefaultReward);  // pending: the imputed default
      a += d.x * d.x.transpose();
      b += r * d.x;
      ++fit.updates;
      fit.reward_sum += r;
    }
    fit.theta = a.ldlt().solve(b);
    return fit;
  }

  const std::map<std::string, Decision>& decisions() const { return decisions_; }
  int64_t count(RewardVerdictKind kind) const {
    auto it = verdicts_.find(kind);
    return it == verdicts_.end() ? 0 : it->second;
  }
  int64_t rewarded() const {
    int64_t n = 0;
    for (const auto& [id, d] : decisions_) n += d.reward.has_value();
    return n;
  }
  int64_t defaulted() const {
    int64_t n = 0;
    for (const auto& [id, d] : decisions_) n += d.expired;
    return n;
  }

 private:
  RewardVerdictKind Count(RewardVerdictKind kind) {
    ++verdicts_[kind];
    return kind;
  }
  std::map<std::string, Decision> decisions_;
  std::map<RewardVerdictKind, int64_t> verdicts_;
};

class LearnerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    h_.config().set_learner_batch_size(7);  // many batches, split at arbitrary points
    ASSERT_THAT(h_.Open(), IsOk());
    bandit::v1::CreateModelRequest req;
    *req.mutable_spec() = testutil::BasicSpec(kModel, kContextDim, kWindowUs / 1'000'000);
    req.mutable_spec()->set_policy(bandit::v1::LINEAR_TS);  // spreads decisions over the arms
    req.mutable_spec()->set_seed(11);
    req.mutable_spec()->set_ridge_lambda(kRidgeLambda);
    req.mutable_spec()->set_default_reward(kDefaultReward);
    ASSERT_THAT(h_->admin().CreateModel(req), IsOk());
    // A second model whose decisions make Drain() run a batch (see Settle).
    bandit::v1::CreateModelRequest flush;
    *flush.mutable_spec() = testutil::BasicSpec("flush", 1);
    ASSERT_THAT(h_->admin().CreateModel(flush), IsOk());
  }

  // Drain() with a batch that folds the in-memory rejection counts into the stored counters,
  // so GetRegret reads them exactly (rewards_test: RejectionCountsInGetRegretNeverDrop).
  void Settle() {
    bandit::v1::ChooseResponse resp;
    ASSERT_THAT(h_->decisions().Choose(testutil::MakeChoose("flush", {0}, {"x"}), &resp), IsOk());
    ASSERT_THAT(h_->Drain(), IsOk());
  }

  double Uniform() { return static_cast<double>(rng_() >> 11) * 0x1.0p-53; }
  int Below(int n) { return static_cast<int>(rng_() % static_cast<uint64_t>(n)); }

  void Choose() {
    bandit::v1::ChooseRequest req;
    req.set_model(kModel);
    const std::string id = absl::StrCat("d-", next_decision_++);
    req.set_event_id(id);  // client ids: the whole run is reproducible
    Eigen::VectorXd x(kDim);
    x(0) = 1.0;
    for (int i = 0; i < kContextDim; ++i) {
      x(1 + i) = 2.0 * Uniform() - 1.0;
      req.mutable_context()->add_dense(x(1 + i));
    }
    // A random subset of at least two arms, in a random order.
    std::vector<int> arms(kArms);
    for (int i = 0; i < kArms; ++i) arms[i] = i;
    for (int i = kArms - 1; i > 0; --i) std::swap(arms[i], arms[Below(i + 1)]);
    const int k = 2 + Below(kArms - 1);
    for (int i = 0; i < k; ++i) req.add_candidates()->set_arm_id(absl::StrCat("arm", arms[i]));
    bandit::v1::ChooseResponse resp;
    ASSERT_THAT(h_->decisions().Choose(req, &resp), IsOk());
    ref_.Decide(id, resp.arm_id(), x, h_.clock().Now() + kWindowUs);
    ids_.push_back(id);
  }

  void Reward(const std::string& id, double reward) {
    bandit::v1::RewardRequest req;
    req.set_event_id(id);
    req.set_reward(reward);
    req.set_model(kModel);
    absl::StatusOr<RewardVerdict> v = h_->rewards().Reward(req);
    ASSERT_THAT(v, IsOk());
    const RewardVerdictKind expected = ref_.Reward(id, reward, h_.clock().Now());
    ASSERT_EQ(static_cast<int>(v->kind), static_cast<int>(expected))
        << "reward " << reward << " for " << id << ": " << v->message;
  }

  // One random operation of the stream.
  void Step() {
    const int op = Below(100);
    if (op < 40 || ids_.empty()) {
      Choose();
    } else if (op < 67) {
      // Out of order: any earlier decision, recent ones more often.
      const int n = static_cast<int>(ids_.size());
      const int back = Below(100) < 70 ? Below(std::min(n, 12)) : Below(n);
      const double reward = Below(100) < 4 ? 1.5 : Below(1001) / 1000.0;
      Reward(ids_[n - 1 - back], reward);
    } else if (op < 70) {
      Reward(absl::StrCat("ghost-", op, "-", ids_.size()), 1.0);
    } else if (op < 85) {
      h_.clock().Advance(static_cast<int64_t>(Uniform() * 4'000'000));
    } else if (op < 95) {
      ASSERT_THAT(h_->ExpireDue(), IsOk());
      ref_.ExpireDue(h_.clock().Now());
    } else {
      ASSERT_THAT(h_->Drain(), IsOk());
    }
  }

  void Run(int steps) {
    for (int i = 0; i < steps && !HasFatalFailure(); ++i) Step();
  }

  // Every arm's stored posterior and the model's counters equal the reference's.
  void ExpectMatchesReference() {
    // Every overdue decision expired on both sides (the background scan may already have logged
    // some of these expiries; see core_harness.h).
    ASSERT_THAT(h_->ExpireDue(), IsOk());
    ref_.ExpireDue(h_.clock().Now());
    Settle();
    for (int a = 0; a < kArms; ++a) {
      const std::string arm = absl::StrCat("arm", a);
      SCOPED_TRACE(arm);
      bandit::v1::GetArmRequest req;
      req.set_model(kModel);
      req.set_arm_id(arm);
      absl::StatusOr<bandit::v1::GetArmResponse> got = h_->reports().GetArm(req);
      ASSERT_THAT(got, IsOk());
      const ReferenceLearner::ArmFit fit = ref_.Fit(arm);
      EXPECT_EQ(got->update_count(), fit.updates);
      EXPECT_EQ(got->at_prior(), fit.updates == 0);
      EXPECT_NEAR(got->weight_sum(), static_cast<double>(fit.updates), kTolerance * (1 + fit.updates));
      EXPECT_NEAR(got->reward_sum(), fit.reward_sum, kTolerance * (1 + std::abs(fit.reward_sum)));
      ASSERT_EQ(got->theta_size(), kDim);
      const Eigen::VectorXd theta = Eigen::Map<const Eigen::VectorXd>(got->theta().data(), kDim);
      EXPECT_LE((theta - fit.theta).norm(), kTolerance * std::max(fit.theta.norm(), 1e-12))
          << "theta " << theta.transpose() << "\nreference " << fit.theta.transpose();
    }
    bandit::v1::GetRegretRequest req;
    req.set_model(kModel);
    absl::StatusOr<bandit::v1::GetRegretResponse> r = h_->reports().GetRegret(req);
    ASSERT_THAT(r, IsOk());
    const int64_t decisions = static_cast<int64_t>(ref_.decisions().size());
    EXPECT_EQ(r->decisions(), decisions);
    EXPECT_EQ(r->rewards_received(), ref_.rewarded());
    EXPECT_EQ(r->defaulted(), ref_.defaulted());
    EXPECT_EQ(r->pending(), decisions - ref_.rewarded() - ref_.defaulted());
    EXPECT_EQ(r->duplicate_rewards(), ref_.count(RewardVerdictKind::kDuplicate));
    EXPECT_EQ(r->late_rewards(), ref_.count(RewardVerdictKind::kLate));
    EXPECT_EQ(r->unknown_rewards(), ref_.count(RewardVerdictKind::kUnknown));
  }

  // Server-wide verdict counters (in memory: they start from zero with each core).
  void ExpectServerCountersSince(const std::map<RewardVerdictKind, int64_t>& at_open) {
    const ServerCounters& c = h_->counters();
    auto since = [&](RewardVerdictKind k) {
      auto it = at_open.find(k);
      return ref_.count(k) - (it == at_open.end() ? 0 : it->second);
    };
    EXPECT_EQ(c.rewards_accepted.load(), since(RewardVerdictKind::kAccepted));
    EXPECT_EQ(c.rewards_duplicate.load(), since(RewardVerdictKind::kDuplicate));
    EXPECT_EQ(c.rewards_unknown.load(), since(RewardVerdictKind::kUnknown));
    EXPECT_EQ(c.rewards_late.load(), since(RewardVerdictKind::kLate));
    EXPECT_EQ(c.rewards_invalid.load(), since(RewardVerdictKind::kInvalid));
  }

  std::map<RewardVerdictKind, int64_t> VerdictCounts() const {
    std::map<RewardVerdictKind, int64_t> m;
    for (auto k : {RewardVerdictKind::kAccepted, RewardVerdictKind::kDuplicate,
                   RewardVerdictKind::kUnknown, RewardVerdictKind::kLate, RewardVerdictKind::kInvalid}) {
      m[k] = ref_.count(k);
    }
    return m;
  }

  testutil::CoreHarness h_;
  ReferenceLearner ref_;
  std::mt19937_64 rng_{20240611};
  int next_decision_ = 0;
  std::vector<std::string> ids_;
};

TEST_F(LearnerTest, PosteriorsEqualADirectRidgeSolveOverTheFinalisedDecisions) {
  Run(500);
  ExpectMatchesReference();
  ExpectServerCountersSince({});
  // The stream exercised every fate.
  EXPECT_GT(ref_.rewarded(), 20);
  EXPECT_GT(ref_.defaulted(), 20);
  EXPECT_GT(ref_.count(RewardVerdictKind::kDuplicate), 0);
  EXPECT_GT(ref_.count(RewardVerdictKind::kLate), 0);
  EXPECT_GT(ref_.count(RewardVerdictKind::kInvalid), 0);
  EXPECT_LT(ref_.rewarded() + ref_.defaulted(), static_cast<int64_t>(ref_.decisions().size()))
      << "some decisions are still pending (learned with the imputed default reward)";

  // Finalise everything: every decision is learned from exactly once.
  ASSERT_THAT(h_.AdvanceAndExpire(kWindowUs + 1), IsOk());
  ref_.ExpireDue(h_.clock().Now());
  ExpectMatchesReference();
  EXPECT_EQ(ref_.rewarded() + ref_.defaulted(), static_cast<int64_t>(ref_.decisions().size()));
}

TEST_F(LearnerTest, StateSurvivesARestartAndLearningContinues) {
  Run(300);
  Choose();  // leave a decision pending across the restart
  ExpectMatchesReference();
  ASSERT_FALSE(HasFatalFailure());

  ASSERT_THAT(h_.Restart(), IsOk());
  ExpectMatchesReference();
  // Pending decisions survived too: the stream continues against the same reference.
  const std::map<RewardVerdictKind, int64_t> at_open = VerdictCounts();
  Run(300);
  ExpectMatchesReference();
  ExpectServerCountersSince(at_open);

  // And once more, after finalising everything.
  ASSERT_THAT(h_.AdvanceAndExpire(kWindowUs + 1), IsOk());
  ref_.ExpireDue(h_.clock().Now());
  Choose();
  ASSERT_THAT(h_.Restart(), IsOk());
  ExpectMatchesReference();
}

// Learner::Stop (so BanditCore::Shutdown and ~BanditCore) must not wait out the expiry scan's
// interval. DISABLED: ExpiryLoop sleeps expiry_interval_ms before it looks at stop_, so with a
// one-hour interval destroying the core blocks for up to an hour (and with the default 100 ms,
// every shutdown waits up to 100 ms). This test uses wall time only to bound that wait.
TEST(LearnerShutdownTest, ShutdownDoesNotWaitForTheExpiryInterval) {
  // Leaked on purpose if the shutdown hangs: the detached thread still uses it.
  auto* h = new testutil::CoreHarness();
  h->config().set_expiry_interval_ms(3'600'000);
  ASSERT_THAT(h->Open(), IsOk());
  std::promise<void> closed;
  std::future<void> done = closed.get_future();
  std::thread([h, closed = std::move(closed)]() mutable {
    h->Close();
    closed.set_value();
  }).detach();
  ASSERT_EQ(done.wait_for(std::chrono::seconds(10)), std::future_status::ready)
      << "~BanditCore is still waiting for the expiry thread's one-hour sleep";
  delete h;
}

}  // namespace
}  // namespace server
