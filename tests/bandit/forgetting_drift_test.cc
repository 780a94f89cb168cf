// Forgetting after a change of the world: every arm's parameters are redrawn half-way.
//
// World: linear-Gaussian, K = 10, d = 8, noise sd 0.5 (lambda = 0.25 = noise_sd^2, the
// calibrated prior of simulator_test), 10,000 rounds, parameters of every arm redrawn at round
// 5,000, 20 seeds (environment, drift and run seeds all vary). Forgetting half-life 2,500
// decisions: half the post-change segment, the change scale here. Three runs per seed:
//   none        no forgetting
//   forget_old  forgetting, each arm scored as of its own last update (the old behaviour)
//   forget_now  forgetting, every arm scored as of the decision time (DiscountedTo on read)
// Measured (ratio of summed second-half true regret to `none`): LinUCB forget_now 0.51,
// forget_old 0.52; linear TS 0.55 and 0.55; every seed below 0.85 for both forgetting runs.
// Criterion: summed over seeds (the per-seed ratios spread 0.2-0.8, so the pooled ratio is the
// stable statistic), forget_now <= 0.85 x none, and in a majority (>= 11) of seeds individually.
// forget_old is recorded, not asserted: in this world it did as well as forget_now (arms that
// become best after the change are still re-tried as the exploited arms' means fall), so this
// test does not show that scoring as of now matters; it shows it does not cost.
#include <cstdio>
#include <string>

#include <gtest/gtest.h>

#include "bandit/simulator.h"

namespace bandit {
namespace {

struct DriftRuns {
  double none = 0.0, forget_old = 0.0, forget_now = 0.0;  // second-half regret, summed
  int now_wins = 0, old_wins = 0;                          // seeds with ratio <= 0.85
};

DriftRuns RunSeeds(PolicyKind kind) {
  DriftRuns out;
  constexpr int64_t kRounds = 10000;
  for (int s = 0; s < 20; ++s) {
    EnvironmentOptions e;
    e.kind = EnvironmentKind::kLinearGaussian;
    e.arms = 10;
    e.dim = 8;
    e.noise_sd = 0.5;
    e.seed = 200 + s;
    const Environment env(e);
    double second[3];
    for (int mode = 0; mode < 3; ++mode) {
      SimulationOptions o;
      o.rounds = kRounds;
      o.seed = 11 + s;
      o.checkpoints = 2;
      o.estimate_regret = false;
      o.posterior.ridge_lambda = 0.25;
      o.drift_round = kRounds / 2;
      o.drift_seed = 5000 + s;
      if (mode > 0) o.posterior.forgetting_half_life = 2500.0;
      o.score_as_of_decision = mode == 2;
      PolicyConfig p;
      p.kind = kind;
      p.alpha = 1.0;
      p.ts_scale = 0.5;
      const SimulationResult r = Simulate(env, p, o);
      second[mode] = r.true_regret[1] - r.true_regret[0];
    }
    out.none += second[0];
    out.forget_old += second[1];
    out.forget_now += second[2];
    out.old_wins += second[1] <= 0.85 * second[0];
    out.now_wins += second[2] <= 0.85 * second[0];
  }
  return out;
}

void Check(const char* name, const DriftRuns& r) {
  const double now = r.forget_now / r.none, old = r.forget_old / r.none;
  testing::Test::RecordProperty(std::string(name) + "_ratio_forget_now", std::to_string(now));
  testing::Test::RecordProperty(std::string(name) + "_ratio_forget_old", std::to_string(old));
  std::printf("%s: second-half regret ratio to no forgetting: as of now %.3f (%d/20 seeds <= 0.85),"
              " as of last update %.3f (%d/20)\n", name, now, r.now_wins, old, r.old_wins);
  EXPECT_LE(now, 0.85);
  EXPECT_GE(r.now_wins, 11);
}

TEST(ForgettingDriftTest, LinUcbScoredAsOfNowLowersRegretAfterTheChange) {
  Check("linucb", RunSeeds(PolicyKind::kLinUcb));
}

TEST(ForgettingDriftTest, LinearTsScoredAsOfNowLowersRegretAfterTheChange) {
  Check("linear_ts", RunSeeds(PolicyKind::kLinearTs));
}

}  // namespace
}  // namespace bandit
