// Poison events (server/learner.h): an event the learner cannot apply is quarantined, recorded
// in the store with its reason, and learning goes on for everything else, exactly once, also
// across a restart.
//
// The poison: an arm whose stored posterior carries a prior precision of 1e-300 (A^-1 = 1e300 I;
// the door now refuses such a ridge_lambda and such statistics, so the test writes the row into
// the store itself, as an older server or a damaged import would have left it). A decision on
// it with a context of 1e12 makes the Sherman-Morrison step overflow (A^-1 x = 1e312), so
// applying that one event fails with INVALID_ARGUMENT every time. Before quarantine the learner
// retried that batch forever and nothing else was learned again.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <memory>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "bandit/posterior.h"
#include "bandit/v1/bandit.pb.h"
#include "server/bandit_core.h"
#include "server/counters.h"
#include "storage/store.h"
#include "tests/testutil/core_harness.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using ::testing::HasSubstr;
using ::testutil::IsOk;

constexpr int kGood = 12;  // decisions on the healthy arm, each rewarded
constexpr int kPoisonAt = 5;  // the poison decision is logged after this many good ones

class LearnerPoisonTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_THAT(h_.Open(), IsOk());
    bandit::v1::CreateModelRequest req;
    *req.mutable_spec() = testutil::BasicSpec("m", /*context_dim=*/2, /*reward_window_s=*/600);
    req.mutable_spec()->set_policy(bandit::v1::EPSILON_GREEDY);
    ASSERT_THAT(h_->admin().CreateModel(req), IsOk());
    std::shared_ptr<const ModelState> m;
    for (const auto& s : h_->models()) {
      if (s->name() == "m") m = s;
    }
    ASSERT_NE(m, nullptr);
    model_id_ = m->id();
    dim_ = m->layout.dim();
    h_.Close();
    // The poisoned arm row, written behind the server's back (it is not running).
    storage::StoreOptions so;
    so.path = h_.config().data_dir();
    absl::StatusOr<std::unique_ptr<storage::Store>> store = storage::Store::Open(so);
    ASSERT_THAT(store, IsOk());
    storage::Batch batch = (*store)->NewBatch();
    batch.PutArm(model_id_, "bad", bandit::Posterior(dim_, {.ridge_lambda = 1e-300}));
    ASSERT_THAT((*store)->Commit(batch), IsOk());
    store->reset();
    ASSERT_THAT(h_.Open(), IsOk());
  }

  // One decision on `arm` alone, with context (c0, 1); its event id.
  std::string Choose(const std::string& id, const char* arm, double c0) {
    bandit::v1::ChooseResponse resp;
    EXPECT_THAT(h_->decisions().Choose(testutil::MakeChoose("m", {c0, 1.0}, {arm}, id), &resp),
                IsOk());
    return resp.event_id();
  }
  void Reward(const std::string& id, double r) {
    bandit::v1::RewardRequest req;
    req.set_event_id(id);
    req.set_reward(r);
    EXPECT_THAT(h_->rewards().Reward(req), IsOk());
  }
  bandit::v1::GetArmResponse Arm(const std::string& arm) {
    bandit::v1::GetArmRequest req;
    req.set_model("m");
    req.set_arm_id(arm);
    absl::StatusOr<bandit::v1::GetArmResponse> r = h_->reports().GetArm(req);
    EXPECT_THAT(r, IsOk());
    return r.value_or(bandit::v1::GetArmResponse());
  }
  bandit::v1::GetRegretResponse Regret() {
    bandit::v1::GetRegretRequest req;
    req.set_model("m");
    absl::StatusOr<bandit::v1::GetRegretResponse> r = h_->reports().GetRegret(req);
    EXPECT_THAT(r, IsOk());
    return r.value_or(bandit::v1::GetRegretResponse());
  }
  std::vector<storage::QuarantinedEvent> StoredQuarantine() {
    h_.Close();
    storage::StoreOptions so;
    so.path = h_.config().data_dir();
    absl::StatusOr<std::unique_ptr<storage::Store>> store = storage::Store::Open(so);
    EXPECT_THAT(store, IsOk());
    std::vector<storage::QuarantinedEvent> out;
    if (store.ok()) {
      EXPECT_THAT((*store)->ScanQuarantined([&](const storage::QuarantinedEvent& q) {
        out.push_back(q);
        return true;
      }),
                  IsOk());
    }
    return out;
  }

  // The healthy arm as a reference learner sees the good decisions: (bias, 0.1 i, 1), r = i % 2.
  bandit::Posterior Reference(int n) const {
    bandit::Posterior p(dim_, bandit::PosteriorOptions{});
    for (int i = 0; i < n; ++i) {
      Eigen::VectorXd x(dim_);
      x << 1.0, 0.1 * i, 1.0;
      p.Update(x, 0.0, 1.0, 0.0);  // learned at once with the imputed (default) reward 0 ...
      p.Correct(x, 0.0, i % 2, 1.0, 0.0);  // ... then corrected to the real one
    }
    return p;
  }

  testutil::CoreHarness h_;
  uint64_t model_id_ = 0;
  int dim_ = 0;
};

TEST_F(LearnerPoisonTest, APoisonEventIsQuarantinedAndEveryOtherEventIsAppliedOnce) {
  ASSERT_EQ(dim_, 3) << "the reference assumes context (c0, 1) plus a bias";
  std::vector<std::string> good;
  for (int i = 0; i < kGood; ++i) {
    if (i == kPoisonAt) Choose("poison", "bad", 1e12);
    good.push_back(Choose("good-" + std::to_string(i), "ok", 0.1 * i));
  }
  for (int i = 0; i < kGood; ++i) Reward(good[i], i % 2);
  // One batch holds all of them: it fails, is bisected, and only the poison is left out.
  ASSERT_THAT(h_->Drain(), IsOk());
  EXPECT_EQ(h_->learner_lag(), 0u) << "the learner is not stuck behind the poison";
  EXPECT_EQ(h_->counters().error_count(ErrorKind::kLearnerPoison), 1);

  const bandit::Posterior want = Reference(kGood);
  auto expect_healthy = [&](const char* when) {
    const bandit::v1::GetArmResponse ok = Arm("ok");
    EXPECT_EQ(ok.update_count(), kGood) << when << ": each good decision learned exactly once";
    EXPECT_DOUBLE_EQ(ok.weight_sum(), kGood) << when;
    EXPECT_NEAR(ok.reward_sum(), kGood / 2, 1e-12) << when;
    ASSERT_EQ(ok.theta_size(), dim_) << when;
    for (int j = 0; j < dim_; ++j) EXPECT_NEAR(ok.theta(j), want.theta()(j), 1e-9) << when;
    const bandit::v1::GetArmResponse bad = Arm("bad");
    EXPECT_EQ(bad.update_count(), 0) << when << ": the poison never reached its arm";
    const bandit::v1::GetRegretResponse regret = Regret();
    EXPECT_EQ(regret.decisions(), kGood + 1) << when;
    EXPECT_EQ(regret.rewards_received(), kGood) << when;
    // The poison's decision is dropped with it, so nothing is left to apply it later.
    EXPECT_EQ(regret.dropped(), 1) << when;
    EXPECT_EQ(regret.pending(), 0) << when;
  };
  expect_healthy("after the quarantine");

  // A restart replays nothing: the quarantined event is behind the cursor, and nothing else is
  // applied twice.
  ASSERT_THAT(h_.Restart(), IsOk());
  ASSERT_THAT(h_->Drain(), IsOk());
  EXPECT_EQ(h_->counters().error_count(ErrorKind::kLearnerPoison), 0);
  expect_healthy("after a restart");
  // And learning goes on.
  Reward(Choose("after", "ok", 0.5), 1.0);
  ASSERT_THAT(h_->Drain(), IsOk());
  EXPECT_EQ(Arm("ok").update_count(), kGood + 1);
  // The poison's window ends: nothing is pending, so no expiry is logged for it, and a late
  // reward for it finds no decision.
  ASSERT_THAT(h_.AdvanceAndExpire(601LL * 1000000), IsOk());
  EXPECT_EQ(h_->counters().error_count(ErrorKind::kLearnerPoison), 0);
  EXPECT_EQ(Arm("bad").update_count(), 0);

  // The store keeps the quarantined event with its reason.
  const std::vector<storage::QuarantinedEvent> q = StoredQuarantine();
  ASSERT_EQ(q.size(), 1u);
  EXPECT_EQ(q[0].event().event_id(), "poison");
  EXPECT_EQ(q[0].event().type(), bandit::storage::v1::DECISION);
  EXPECT_EQ(q[0].event().model_id(), model_id_);
  EXPECT_THAT(q[0].reason(), HasSubstr("INVALID_ARGUMENT"));
  EXPECT_THAT(q[0].reason(), HasSubstr("arm \"bad\" of model \"m\""));
}

// A store error is not the events' fault: nothing is quarantined for it (the store-fault tests,
// learner_faults_test.cc, pin the retry); here: without a poison, nothing is quarantined at all.
TEST_F(LearnerPoisonTest, HealthyEventsAreNeverQuarantined) {
  std::vector<std::string> good;
  for (int i = 0; i < kGood; ++i) good.push_back(Choose("g-" + std::to_string(i), "ok", 0.1 * i));
  for (int i = 0; i < kGood; ++i) Reward(good[i], i % 2);
  ASSERT_THAT(h_->Drain(), IsOk());
  EXPECT_EQ(h_->counters().error_count(ErrorKind::kLearnerPoison), 0);
  EXPECT_EQ(Arm("ok").update_count(), kGood);
  EXPECT_TRUE(StoredQuarantine().empty());
}

}  // namespace
}  // namespace server
