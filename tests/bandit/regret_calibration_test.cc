// Calibration of the regret estimate in a misspecified world with delayed rewards.
//
// World: K = 10 arms, d = 8, logistic clicks (base logit -1.5, ~18% click rate, logit_scale 1)
// learned by the linear (ridge) model, so the model is wrong by construction. Rewards arrive
// 200 decisions late; the chosen arm learns at once with r0 = its predicted mean clipped to
// [0, 1] and is corrected (Posterior::Correct) on arrival; the regret sample is observed at
// decision time (pending decisions count) and finalised on arrival. 10,000 rounds, 20 seeds
// (environment, run and reservoir seeds all vary), LinUCB (alpha 0.5 ~ 1.25 residual sds) and
// linear TS (ts_scale 0.4 ~ the residual sd of an 18%-rate click). Sizes are modest so that
// 40 runs take ~25 s in Release on 2 cores.
//
// Targets (from the issue): the 95% interval covers the true cumulative regret at the end in
// >= 17 of 20 seeds (a calibrated interval misses Binomial(20, 0.05): P(> 3 misses) = 1.6%), and
// the median absolute error of the point estimate is <= 10%.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "bandit/simulator.h"

namespace bandit {
namespace {

struct Calibration {
  int covered_end = 0;
  int covered_half = 0;
  double median_abs_error = 0.0;
  int seeds = 0;
};

Calibration RunSeeds(PolicyKind kind) {
  Calibration out;
  std::vector<double> errors;
  constexpr int kSeeds = 20;
  for (int s = 0; s < kSeeds; ++s) {
    EnvironmentOptions e;
    e.kind = EnvironmentKind::kLogisticBernoulli;
    e.arms = 10;
    e.dim = 8;
    e.base_logit = -1.5;
    e.logit_scale = 1.0;
    e.seed = 100 + s;
    const Environment env(e);
    SimulationOptions o;
    o.rounds = 10000;
    o.seed = 7 + s;
    o.checkpoints = 2;
    o.estimate_at_checkpoints = true;
    o.posterior.ridge_lambda = 1.0;
    o.regret.seed = 3 + s;
    o.feedback.delay = 200;
    o.feedback.learn_at = LearnAt::kDecisionImputed;
    o.feedback.imputation = Imputation::kPredictedMean;
    o.feedback.regret_at_decision = true;
    PolicyConfig p;
    p.kind = kind;
    p.alpha = 0.5;
    p.ts_scale = 0.4;
    const SimulationResult r = Simulate(env, p, o);
    for (int c = 0; c < 2; ++c) {
      const RegretEstimate& est = r.checkpoint_estimates[c];
      const double truth = r.true_regret[c];
      const bool covered = est.cumulative_lo <= truth && truth <= est.cumulative_hi;
      (c == 0 ? out.covered_half : out.covered_end) += covered;
      if (c == 1) errors.push_back(std::abs(est.cumulative / truth - 1.0));
      EXPECT_EQ(est.decisions, r.rounds_at[c]);  // pending decisions are counted
    }
  }
  std::sort(errors.begin(), errors.end());
  out.median_abs_error = 0.5 * (errors[kSeeds / 2 - 1] + errors[kSeeds / 2]);
  out.seeds = kSeeds;
  return out;
}

void Check(const char* name, const Calibration& c) {
  testing::Test::RecordProperty(std::string(name) + "_covered_end", c.covered_end);
  testing::Test::RecordProperty(std::string(name) + "_covered_half", c.covered_half);
  testing::Test::RecordProperty(std::string(name) + "_median_abs_error_pct",
                                std::to_string(100 * c.median_abs_error));
  std::printf("%s: covered %d/20 at the end, %d/20 half-way; median |error| %.1f%%\n", name,
              c.covered_end, c.covered_half, 100 * c.median_abs_error);
  EXPECT_GE(c.covered_end, 17);
  EXPECT_LE(c.median_abs_error, 0.10);
}

TEST(RegretCalibrationTest, LinUcbIntervalCoversTheTruthInAMisspecifiedDelayedWorld) {
  Check("linucb", RunSeeds(PolicyKind::kLinUcb));
}

TEST(RegretCalibrationTest, LinearTsIntervalCoversTheTruthInAMisspecifiedDelayedWorld) {
  Check("linear_ts", RunSeeds(PolicyKind::kLinearTs));
}

}  // namespace
}  // namespace bandit
