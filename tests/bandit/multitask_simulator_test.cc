// The task-group simulator: exact mechanics (propensity = mixture probability against a reference
// learner, T = 1 shared == independent, determinism, common random numbers, cold tasks, task-set
// construction) and the study's claims that hold over 20 seeds.
//
// The statistical tests run a smaller study than README "Task groups: when to share" (T = 5,
// K = 10, d = 4, 1,000 rounds instead of K = 30, d = 6, 5,000 rounds) to stay within a few
// seconds; each asserts a paired 95% Student-t bound over 20 seeds on the side the README's
// tables show, and the margins quoted are from the spread measured at this size.
#include "bandit/multitask_simulator.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <vector>

#include "bandit/posterior.h"
#include "tests/testutil/status_matchers.h"

namespace bandit {
namespace {

using ::testing::HasSubstr;
using ::testutil::StatusIs;

MultitaskEnvironmentOptions SmallSet(double similarity, uint64_t seed, int tasks = 5) {
  MultitaskEnvironmentOptions e;
  e.base.kind = EnvironmentKind::kLogisticBernoulli;
  e.base.arms = 10;
  e.base.dim = 4;
  e.base.seed = seed;
  e.tasks = tasks;
  e.similarity = similarity;
  return e;
}

MultitaskStrategy Strategy(PolicyKind kind, bool policy_sharing, bool data_sharing) {
  MultitaskStrategy s;
  s.policy.kind = kind;
  s.policy.epsilon = 0.1;
  s.policy.alpha = 0.5;
  s.policy_sharing = policy_sharing;
  s.data_sharing = data_sharing;
  return s;
}

MultitaskSimulationOptions SmallRun(uint64_t seed, int64_t rounds = 1000) {
  MultitaskSimulationOptions o;
  o.rounds = rounds;
  o.seed = seed;
  o.fresh_contexts = 500;
  o.checkpoints = 4;
  return o;
}

struct PerSeed {
  std::vector<double> regret, suboptimality, cold_regret;
};

PerSeed Study(double similarity, const MultitaskStrategy& strategy, int seeds = 20,
              const MultitaskSimulationOptions& base = SmallRun(0)) {
  PerSeed out;
  for (int k = 0; k < seeds; ++k) {
    const uint64_t seed = 100 + k;
    const MultitaskEnvironment env(SmallSet(similarity, seed));
    MultitaskSimulationOptions o = base;
    o.seed = seed;
    const MultitaskResult r = SimulateMultitask(env, strategy, o);
    out.regret.push_back(r.regret);
    out.suboptimality.push_back(r.final_suboptimality);
    out.cold_regret.push_back(r.cold_regret);
  }
  return out;
}

// ---- task sets ---------------------------------------------------------------------------

TEST(MultitaskEnvironmentTest, SimilarityOneGivesIdenticalTasksZeroIndependentOnes) {
  const MultitaskEnvironment same(SmallSet(1.0, 3));
  const MultitaskEnvironment diverse(SmallSet(0.0, 3));
  for (int i = 1; i < same.tasks(); ++i) {
    EXPECT_EQ(same.task(i).theta(), same.task(0).theta());
    EXPECT_GT((diverse.task(i).theta() - diverse.task(0).theta()).norm(), 1.0);
  }
}

TEST(MultitaskEnvironmentTest, SimilarityIsTheCorrelationOfTwoTasksParameters) {
  // Over 2 tasks x 400 arms x 7 feature weights (intercepts excluded: they are spread around
  // base_logit), the sample correlation of the tasks' weights estimates s; sd ~ (1 - s^2) /
  // sqrt(2800) < 0.02, so 0.06 is 3 sd.
  for (double s : {0.0, 0.5, 0.9}) {
    MultitaskEnvironmentOptions o = SmallSet(s, 11, 2);
    o.base.arms = 400;
    o.base.dim = 8;
    const MultitaskEnvironment env(o);
    const Eigen::MatrixXd a = env.task(0).theta().bottomRows(7);
    const Eigen::MatrixXd b = env.task(1).theta().bottomRows(7);
    const double n = static_cast<double>(a.size());
    const double ma = a.sum() / n, mb = b.sum() / n;
    const double cov = ((a.array() - ma) * (b.array() - mb)).sum();
    const double corr =
        cov / std::sqrt((a.array() - ma).square().sum() * (b.array() - mb).square().sum());
    EXPECT_NEAR(corr, s, 0.06) << "similarity " << s;
  }
}

TEST(MultitaskEnvironmentTest, RejectsOutOfRangeOptionsNamingTheField) {
  MultitaskEnvironmentOptions o = SmallSet(0.5, 1);
  o.similarity = 1.5;
  EXPECT_THAT(ValidateMultitaskEnvironmentOptions(o),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("similarity")));
  o = SmallSet(0.5, 1, 0);
  EXPECT_THAT(ValidateMultitaskEnvironmentOptions(o),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("tasks")));
  MultitaskSimulationOptions run = SmallRun(1);
  run.cold_tasks = 5;
  EXPECT_THAT(ValidateMultitaskSimulation(Strategy(PolicyKind::kEpsilonGreedy, true, true), run, 5),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("cold_tasks")));
  run = SmallRun(1);
  run.cold_start_round = run.rounds;
  EXPECT_THAT(ValidateMultitaskSimulation(Strategy(PolicyKind::kEpsilonGreedy, true, true), run, 5),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("cold_start_round")));
  MultitaskStrategy bad = Strategy(PolicyKind::kEpsilonGreedy, true, true);
  bad.policy.epsilon = 2.0;
  EXPECT_THAT(ValidateMultitaskSimulation(bad, SmallRun(1), 5),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("epsilon")));
}

TEST(MultitaskStrategyTest, NamesAreTheIssuesStrategyNames) {
  EXPECT_EQ(MultitaskStrategyName(Strategy(PolicyKind::kEpsilonGreedy, false, true)),
            "independent_egreedy");
  EXPECT_EQ(MultitaskStrategyName(Strategy(PolicyKind::kEpsilonGreedy, true, false)),
            "shared_egreedy");
  EXPECT_EQ(MultitaskStrategyName(Strategy(PolicyKind::kLinUcb, false, false)),
            "independent_linucb");
  EXPECT_EQ(MultitaskStrategyName(Strategy(PolicyKind::kLinUcb, true, true)), "shared_linucb");
}

// ---- mechanics -----------------------------------------------------------------------------

// A reference learner over the decision log: per task and arm a ridge posterior fed by the
// protocol's learning rule, and the epsilon-greedy mixture written out by hand:
// P(a) = mean over active tasks of (1 - eps) [a greedy for i] / #ties + eps / K.
void ExpectPropensitiesAreMixtureProbabilities(bool data_sharing, RewardObservation observation,
                                               int cold_tasks) {
  const MultitaskEnvironment env(SmallSet(0.5, 21));
  const MultitaskStrategy strategy = Strategy(PolicyKind::kEpsilonGreedy, true, data_sharing);
  MultitaskSimulationOptions o = SmallRun(21, 300);
  o.observation = observation;
  o.record_decisions = true;
  o.cold_tasks = cold_tasks;
  o.cold_start_round = cold_tasks > 0 ? 100 : 0;
  const MultitaskResult r = SimulateMultitask(env, strategy, o);
  const int num_tasks = env.tasks(), k_arms = env.arms();
  ASSERT_EQ(r.log.size(), static_cast<size_t>(r.decisions));
  std::vector<std::vector<Posterior>> ref(
      num_tasks, std::vector<Posterior>(k_arms, Posterior(env.dim(), o.posterior)));
  const double eps = strategy.policy.epsilon;
  for (const MultitaskDecisionRecord& d : r.log) {
    std::vector<int> active;
    for (int i = 0; i < num_tasks; ++i) {
      if (i < num_tasks - cold_tasks || d.round >= o.cold_start_round) active.push_back(i);
    }
    ASSERT_TRUE(std::find(active.begin(), active.end(), d.served) != active.end());
    double p = 0.0;
    for (int i : active) {
      double best = -1e300;
      int ties = 0;
      for (int a = 0; a < k_arms; ++a) {
        const double m = ref[i][a].Mean(d.context);
        if (m > best) {
          best = m;
          ties = 1;
        } else if (m == best) {
          ++ties;
        }
      }
      const bool greedy = ref[i][d.chosen].Mean(d.context) == best;
      p += ((1.0 - eps) * (greedy ? 1.0 / ties : 0.0) + eps / k_arms) / active.size();
    }
    ASSERT_NEAR(d.propensity, p, 1e-12) << "round " << d.round << " served " << d.served;
    const double t = static_cast<double>(d.round);
    if (data_sharing) {
      for (int i : active) {
        const double reward =
            observation == RewardObservation::kEveryTask ? d.rewards(i) : d.rewards(d.served);
        ref[i][d.chosen].Update(d.context, reward, 1.0, t);
      }
    } else {
      ref[d.served][d.chosen].Update(d.context, d.rewards(d.served), 1.0, t);
    }
  }
}

TEST(MultitaskSimulatorTest, SharedPropensityIsTheMixtureProbabilityWithDataSharing) {
  ExpectPropensitiesAreMixtureProbabilities(true, RewardObservation::kEveryTask, 0);
}

TEST(MultitaskSimulatorTest, SharedPropensityIsTheMixtureProbabilityWithoutDataSharing) {
  ExpectPropensitiesAreMixtureProbabilities(false, RewardObservation::kEveryTask, 0);
}

TEST(MultitaskSimulatorTest, ServedTaskOnlyPoolsTheServedRewardIntoEveryTask) {
  ExpectPropensitiesAreMixtureProbabilities(true, RewardObservation::kServedTaskOnly, 0);
}

TEST(MultitaskSimulatorTest, ColdTasksNeitherActNorEnterTheMixtureBeforeTheyJoin) {
  ExpectPropensitiesAreMixtureProbabilities(true, RewardObservation::kEveryTask, 2);
}

TEST(MultitaskSimulatorTest, WithOneTaskSharedAndIndependentAreTheSameRun) {
  for (PolicyKind kind : {PolicyKind::kEpsilonGreedy, PolicyKind::kLinUcb}) {
    const MultitaskEnvironment env(SmallSet(0.0, 5, 1));
    MultitaskSimulationOptions o = SmallRun(5, 500);
    o.record_decisions = true;
    const MultitaskResult a = SimulateMultitask(env, Strategy(kind, false, false), o);
    const MultitaskResult b = SimulateMultitask(env, Strategy(kind, true, true), o);
    EXPECT_EQ(a.regret, b.regret);
    EXPECT_EQ(a.final_suboptimality, b.final_suboptimality);
    ASSERT_EQ(a.log.size(), b.log.size());
    for (size_t n = 0; n < a.log.size(); ++n) {
      ASSERT_EQ(a.log[n].chosen, b.log[n].chosen) << n;
      ASSERT_EQ(a.log[n].propensity, b.log[n].propensity) << n;
    }
  }
}

TEST(MultitaskSimulatorTest, SameSeedSameResultAndEveryStrategySeesTheSameContexts) {
  const MultitaskEnvironment env(SmallSet(0.5, 8));
  MultitaskSimulationOptions o = SmallRun(8, 200);
  o.record_decisions = true;
  const MultitaskResult a = SimulateMultitask(env, Strategy(PolicyKind::kLinUcb, true, true), o);
  const MultitaskResult b = SimulateMultitask(env, Strategy(PolicyKind::kLinUcb, true, true), o);
  EXPECT_EQ(a.regret, b.regret);
  EXPECT_EQ(a.regret_at, b.regret_at);
  EXPECT_EQ(a.task_suboptimality, b.task_suboptimality);
  const MultitaskResult c =
      SimulateMultitask(env, Strategy(PolicyKind::kEpsilonGreedy, false, false), o);
  EXPECT_NE(a.regret, c.regret);
  ASSERT_EQ(a.log.size(), c.log.size());
  for (size_t n = 0; n < a.log.size(); ++n) ASSERT_EQ(a.log[n].context, c.log[n].context) << n;
  o.seed = 9;
  EXPECT_NE(SimulateMultitask(env, Strategy(PolicyKind::kLinUcb, true, true), o).regret, a.regret);
}

TEST(MultitaskSimulatorTest, RegretIsTheSumOverTasksAndTheCurveEndsAtTheTotal) {
  const MultitaskEnvironment env(SmallSet(0.5, 4));
  MultitaskSimulationOptions o = SmallRun(4, 400);
  o.cold_tasks = 1;
  o.cold_start_round = 200;
  const MultitaskResult r =
      SimulateMultitask(env, Strategy(PolicyKind::kEpsilonGreedy, true, true), o);
  double sum = 0.0;
  for (double v : r.task_regret) sum += v;
  EXPECT_NEAR(r.regret, sum, 1e-9 * r.regret);
  EXPECT_EQ(r.cold_regret, r.task_regret.back());
  EXPECT_EQ(r.regret_at.back(), r.regret);
  EXPECT_EQ(r.decisions, 4 * 400 + 200);
  EXPECT_GT(r.final_suboptimality, 0.0);
}

TEST(MultitaskSimulatorTest, DiversityOfIdenticalTasksIsOneTasksAndDiverseTasksSpreadMore) {
  const MultitaskSimulationOptions o = SmallRun(6, 50);
  const MultitaskStrategy strategy = Strategy(PolicyKind::kEpsilonGreedy, false, false);
  const MultitaskResult one =
      SimulateMultitask(MultitaskEnvironment(SmallSet(1.0, 6, 1)), strategy, o);
  const MultitaskResult same =
      SimulateMultitask(MultitaskEnvironment(SmallSet(1.0, 6)), strategy, o);
  EXPECT_NEAR(same.optimal_effective_rank, one.optimal_effective_rank, 1e-9);
  EXPECT_EQ(same.optimal_arms_covered, one.optimal_arms_covered);
  EXPECT_LE(one.optimal_effective_rank, 4.0 * one.optimal_arms_covered + 1e-9);
  // Five independent tasks' best arms cover more of the K = 10 arms than one task's, on
  // average over seeds (each is a mean over 500 contexts).
  double diverse_rank = 0.0, same_rank = 0.0;
  for (uint64_t seed = 30; seed < 40; ++seed) {
    diverse_rank += SimulateMultitask(MultitaskEnvironment(SmallSet(0.0, seed)), strategy, o)
                        .optimal_effective_rank;
    same_rank += SimulateMultitask(MultitaskEnvironment(SmallSet(1.0, seed)), strategy, o)
                     .optimal_effective_rank;
  }
  EXPECT_GT(diverse_rank, same_rank);
}

TEST(SeedIntervalTest, StudentTIntervalOfKnownValues) {
  EXPECT_NEAR(StudentT975(19), 2.09302, 1e-5);
  EXPECT_NEAR(StudentT975(60), 2.00030, 1e-4);  // expansion branch
  const std::vector<double> v = {1, 2, 3, 4, 5};
  const SeedInterval i = MeanInterval(v);
  EXPECT_DOUBLE_EQ(i.mean, 3.0);
  EXPECT_NEAR(i.sd, std::sqrt(2.5), 1e-12);
  EXPECT_NEAR(i.hi - i.mean, 2.77645 * std::sqrt(2.5 / 5), 1e-5);
  const std::vector<double> w = {0, 1, 2, 3, 4};
  EXPECT_NEAR(PairedDifference(v, w).mean, 1.0, 1e-12);
  EXPECT_NEAR(PairedDifference(v, w).sd, 0.0, 1e-12);
}

// ---- the study's claims over 20 seeds ------------------------------------------------------

// Each claim: the paired 95% bound over seeds 100..119 is on the side the README shows; the
// comment gives the mean [lo, hi] measured at this size (T = 5, K = 10, d = 4, 1,000 rounds).

TEST(MultitaskStudyTest, DataSharingLowersRegretAndFinalSuboptimalityOfIndependentPolicies) {
  // Measured regret reduction: egreedy 259 [230, 289] diverse, 299 [264, 335] similar; linucb
  // 222 [192, 252], 225 [196, 253]. Suboptimality: 0.026 [0.021, 0.030] ... 0.019 [0.015, 0.022].
  for (double s : {0.0, 0.9}) {
    for (PolicyKind kind : {PolicyKind::kEpsilonGreedy, PolicyKind::kLinUcb}) {
      const PerSeed off = Study(s, Strategy(kind, false, false));
      const PerSeed on = Study(s, Strategy(kind, false, true));
      EXPECT_GT(PairedDifference(off.regret, on.regret).lo, 0.0) << s << " " << int(kind);
      EXPECT_GT(PairedDifference(off.suboptimality, on.suboptimality).lo, 0.0)
          << s << " " << int(kind);
    }
  }
}

TEST(MultitaskStudyTest, PolicySharingRaisesRegretOnDiverseTasksWithOrWithoutDataSharing) {
  // Measured reduction: egreedy -765 [-815, -716] off, -985 [-1022, -948] on; linucb -947
  // [-996, -899], -1105 [-1148, -1061]: acting with another task's policy picks its arms.
  for (PolicyKind kind : {PolicyKind::kEpsilonGreedy, PolicyKind::kLinUcb}) {
    for (bool data : {false, true}) {
      const PerSeed own = Study(0.0, Strategy(kind, false, data));
      const PerSeed mixture = Study(0.0, Strategy(kind, true, data));
      EXPECT_LT(PairedDifference(own.regret, mixture.regret).hi, 0.0) << int(kind) << data;
    }
  }
}

TEST(MultitaskStudyTest, WithDataSharingTheMixtureOnlyAddsRegretOnSimilarTasks) {
  // Measured at s = 0.9: egreedy -123 [-143, -104], linucb -159 [-182, -136].
  for (PolicyKind kind : {PolicyKind::kEpsilonGreedy, PolicyKind::kLinUcb}) {
    const PerSeed own = Study(0.9, Strategy(kind, false, true));
    const PerSeed mixture = Study(0.9, Strategy(kind, true, true));
    EXPECT_LT(PairedDifference(own.regret, mixture.regret).hi, 0.0) << int(kind);
  }
}

TEST(MultitaskStudyTest, WithoutDataSharingTheEpsilonGreedyMixtureTransfersBetweenSimilarTasks) {
  // Measured: regret reduction at s = 0.98 101 [64, 138] (at 0.9 it is 20 [-23, 63]: no claim);
  // final suboptimality reduction at s = 0.9 0.014 [0.007, 0.020].
  const PerSeed own98 = Study(0.98, Strategy(PolicyKind::kEpsilonGreedy, false, false));
  const PerSeed mix98 = Study(0.98, Strategy(PolicyKind::kEpsilonGreedy, true, false));
  EXPECT_GT(PairedDifference(own98.regret, mix98.regret).lo, 0.0);
  const PerSeed own90 = Study(0.9, Strategy(PolicyKind::kEpsilonGreedy, false, false));
  const PerSeed mix90 = Study(0.9, Strategy(PolicyKind::kEpsilonGreedy, true, false));
  EXPECT_GT(PairedDifference(own90.suboptimality, mix90.suboptimality).lo, 0.0);
}

TEST(MultitaskStudyTest, TheLinUcbMixtureRaisesRegretEvenOnNearlyIdenticalTasks) {
  // Measured at s = 0.98 without data sharing: -87 [-111, -63]. Task j's optimism explores on
  // task i's behalf, but without data sharing j never learns from it.
  const PerSeed own = Study(0.98, Strategy(PolicyKind::kLinUcb, false, false));
  const PerSeed mixture = Study(0.98, Strategy(PolicyKind::kLinUcb, true, false));
  EXPECT_LT(PairedDifference(own.regret, mixture.regret).hi, 0.0);
}

TEST(MultitaskStudyTest, PoolingTheServedRewardHurtsDiverseTasksAndHelpsSimilarOnes) {
  // Served-task-only rewards, data sharing = every task learns the served task's reward.
  // Measured reduction (egreedy): -577 [-638, -516] diverse, 168 [126, 210] similar (0.9).
  MultitaskSimulationOptions served = SmallRun(0);
  served.observation = RewardObservation::kServedTaskOnly;
  for (double s : {0.0, 0.9}) {
    const PerSeed own = Study(s, Strategy(PolicyKind::kEpsilonGreedy, false, false));
    const PerSeed pooled = Study(s, Strategy(PolicyKind::kEpsilonGreedy, false, true), 20, served);
    const SeedInterval reduction = PairedDifference(own.regret, pooled.regret);
    if (s == 0.0) {
      EXPECT_LT(reduction.hi, 0.0);
    } else {
      EXPECT_GT(reduction.lo, 0.0);
    }
  }
}

TEST(MultitaskStudyTest, ColdTasksJoiningAWarmGroup) {
  // Two of five tasks join at round 500 of 1,000. Measured cold tasks' regret reduction:
  // data sharing egreedy 65 [52, 77] diverse, 72 [56, 88] similar; the egreedy mixture without
  // data sharing 31 [12, 49] similar but -130 [-149, -111] diverse.
  MultitaskSimulationOptions cold = SmallRun(0);
  cold.cold_tasks = 2;
  cold.cold_start_round = 500;
  for (double s : {0.0, 0.9}) {
    const PerSeed own = Study(s, Strategy(PolicyKind::kEpsilonGreedy, false, false), 20, cold);
    const PerSeed data = Study(s, Strategy(PolicyKind::kEpsilonGreedy, false, true), 20, cold);
    const PerSeed mixture = Study(s, Strategy(PolicyKind::kEpsilonGreedy, true, false), 20, cold);
    EXPECT_GT(PairedDifference(own.cold_regret, data.cold_regret).lo, 0.0) << s;
    const SeedInterval policy = PairedDifference(own.cold_regret, mixture.cold_regret);
    if (s == 0.0) {
      EXPECT_LT(policy.hi, 0.0);
    } else {
      EXPECT_GT(policy.lo, 0.0);
    }
  }
}

}  // namespace
}  // namespace bandit
