// Epsilon-greedy on the (optimism-adjusted) posterior mean.
#include <memory>

#include "bandit/policies_internal.h"

namespace bandit {

double EpsilonGreedyPolicy::Epsilon(int64_t /*round*/) const { return config_.epsilon; }

void EpsilonGreedyPolicy::ScoreAndPick(const Candidates& candidates, Rng& rng,
                                       Decision* out) const {
  internal::FillLinearScores(candidates, &out->ranking);
  for (ArmScore& s : out->ranking) {
    s.score = AdjustedMean(*candidates.posteriors[s.index], s.mean);
  }
  const double epsilon = Epsilon(candidates.round);
  if (epsilon > 0.0 && rng.Uniform() < epsilon) {
    out->chosen = static_cast<int>(rng.Below(static_cast<uint64_t>(candidates.size())));
  } else {
    out->chosen = internal::ArgmaxUniformTies(out->ranking, rng);
  }
}

double EpsilonGreedyPolicy::BaseProbability(const Candidates& candidates,
                                            std::span<const ArmScore> scored, int k) const {
  const double epsilon = Epsilon(candidates.round);
  return (1.0 - epsilon) * internal::ArgmaxProbability(scored, k) +
         epsilon / static_cast<double>(scored.size());
}

std::unique_ptr<Policy> MakeEpsilonGreedy(const PolicyConfig& config) {
  return std::make_unique<EpsilonGreedyPolicy>(config);
}

}  // namespace bandit
