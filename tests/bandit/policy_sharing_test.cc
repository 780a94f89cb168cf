#include "bandit/policy_sharing.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <memory>
#include <span>
#include <vector>

#include "bandit/posterior.h"
#include "bandit/random.h"
#include "tests/testutil/status_matchers.h"

namespace bandit {
namespace {

using ::testutil::StatusIs;

// Three tasks over K = 4 arms with shared context x = [1]: task i's posterior mean of arm a is
// set by one observation, so each task has a known greedy arm.
class PolicySharingTest : public ::testing::Test {
 protected:
  static constexpr int kArms = 4;
  static constexpr int kTasks = 3;

  void SetUp() override {
    features_ = Eigen::MatrixXd::Ones(1, 1);
    const int greedy[kTasks] = {0, 2, 2};
    for (int i = 0; i < kTasks; ++i) {
      for (int a = 0; a < kArms; ++a) {
        posteriors_[i].emplace_back(1, PosteriorOptions{});
        const double reward = a == greedy[i] ? 10.0 : 1.0;
        posteriors_[i].back().Update(features_.col(0), reward);
      }
      for (auto& p : posteriors_[i]) pointers_[i].push_back(&p);
    }
    PolicyConfig config;
    config.kind = PolicyKind::kEpsilonGreedy;
    config.epsilon = 0.2;
    policy_ = MakePolicy(config);
    for (int i = 0; i < kTasks; ++i) {
      tasks_.push_back({policy_.get(), Candidates{features_, pointers_[i], 0}});
    }
  }

  Eigen::MatrixXd features_;
  std::vector<Posterior> posteriors_[kTasks];
  std::vector<const Posterior*> pointers_[kTasks];
  std::unique_ptr<Policy> policy_;
  std::vector<TaskCandidates> tasks_;
};

TEST_F(PolicySharingTest, MixtureIsTheWeightedSumOfEpsilonGreedyDistributions) {
  const std::vector<double> weights = {1.0, 2.0, 1.0};  // normalised 1/4, 1/2, 1/4
  std::vector<double> p;
  MixtureScratch scratch;
  MixtureProbabilities(tasks_, weights, &p, &scratch);
  // Task 0 puts 0.8 + 0.05 on arm 0, tasks 1 and 2 put it on arm 2; every arm gets 0.05 from each.
  EXPECT_NEAR(p[0], 0.25 * 0.85 + 0.75 * 0.05, 1e-12);
  EXPECT_NEAR(p[1], 0.05, 1e-12);
  EXPECT_NEAR(p[2], 0.75 * 0.85 + 0.25 * 0.05, 1e-12);
  EXPECT_NEAR(p[3], 0.05, 1e-12);
}

TEST_F(PolicySharingTest, PropensityIsTheMixtureProbabilityAndMatchesFrequencies) {
  const std::vector<double> weights = {1.0, 2.0, 1.0};
  std::vector<double> p;
  MixtureScratch scratch;
  MixtureProbabilities(tasks_, weights, &p, &scratch);
  constexpr int kDraws = 40000;
  std::vector<int> counts(kArms, 0), task_counts(kTasks, 0);
  Rng rng(7);
  SharedDecision d;
  for (int t = 0; t < kDraws; ++t) {
    ChooseShared(tasks_, weights, rng, &d);
    ASSERT_NEAR(d.propensity, p[d.chosen], 1e-12);
    ++counts[d.chosen];
    ++task_counts[d.task];
  }
  for (int a = 0; a < kArms; ++a) {
    const double sigma = std::sqrt(kDraws * p[a] * (1 - p[a]));
    EXPECT_NEAR(counts[a], kDraws * p[a], 4 * sigma) << "arm " << a;
  }
  EXPECT_NEAR(task_counts[1], kDraws * 0.5, 4 * std::sqrt(kDraws * 0.25));
}

TEST_F(PolicySharingTest, ZeroWeightTaskNeverActs) {
  const std::vector<double> weights = {0.0, 1.0, 0.0};
  Rng rng(3);
  SharedDecision d;
  for (int t = 0; t < 2000; ++t) {
    ChooseShared(tasks_, weights, rng, &d);
    ASSERT_EQ(d.task, 1);
    ASSERT_NEAR(d.propensity, d.decision.propensity, 1e-12);
  }
}

TEST_F(PolicySharingTest, GroupOfOneDecidesAsItsTaskAlone) {
  // Same rng state in, same decision and same rng state out: nothing is drawn for the task.
  const std::span<const TaskCandidates> one(tasks_.data(), 1);
  Rng shared_rng(11), own_rng(11);
  SharedDecision shared;
  Decision own;
  for (int t = 0; t < 500; ++t) {
    ChooseShared(one, {}, shared_rng, &shared);
    policy_->Choose(tasks_[0].candidates, own_rng, &own);
    ASSERT_EQ(shared.task, 0);
    ASSERT_EQ(shared.chosen, own.chosen);
    ASSERT_EQ(shared.propensity, own.propensity);
  }
  EXPECT_EQ(shared_rng(), own_rng());
}

TEST(TaskWeightsTest, RejectsBadWeightsNamingTheIndex) {
  EXPECT_THAT(ValidateTaskWeights({}, 3), testutil::IsOk());
  const std::vector<double> negative = {1.0, -1.0};
  EXPECT_THAT(ValidateTaskWeights(negative, 2),
              StatusIs(absl::StatusCode::kInvalidArgument, ::testing::HasSubstr("weights[1]")));
  const std::vector<double> zeros = {0.0, 0.0};
  EXPECT_THAT(ValidateTaskWeights(zeros, 2), StatusIs(absl::StatusCode::kInvalidArgument, ::testing::_));
  const std::vector<double> short_list = {1.0};
  EXPECT_THAT(ValidateTaskWeights(short_list, 2), StatusIs(absl::StatusCode::kInvalidArgument, ::testing::_));
}

TEST(CovarianceSpectrumTest, IsotropicHasFullEffectiveRankRankOneHasOne) {
  const Spectrum iso = CovarianceSpectrum(Eigen::MatrixXd::Identity(5, 5) * 2.0);
  EXPECT_NEAR(iso.effective_rank, 5.0, 1e-9);
  EXPECT_NEAR(iso.min_eigenvalue, 2.0, 1e-12);
  EXPECT_NEAR(iso.trace, 10.0, 1e-12);
  Eigen::VectorXd v(3);
  v << 1.0, 2.0, 2.0;
  const Spectrum one = CovarianceSpectrum(v * v.transpose());
  EXPECT_NEAR(one.effective_rank, 1.0, 1e-9);
  EXPECT_NEAR(one.min_eigenvalue, 0.0, 1e-12);
  EXPECT_NEAR(one.eigenvalues.back(), 9.0, 1e-9);
  EXPECT_EQ(CovarianceSpectrum(Eigen::MatrixXd::Zero(2, 2)).effective_rank, 0.0);
}

}  // namespace
}  // namespace bandit
