// LinUCB (Li et al. 2010, disjoint model): optimism in the face of uncertainty.
#include <memory>

#include "bandit/policies_internal.h"

namespace bandit {

void LinUcbPolicy::ScoreAndPick(const Candidates& candidates, Rng& rng, Decision* out) const {
  internal::FillLinearScores(candidates, &out->ranking);
  for (ArmScore& s : out->ranking) {
    s.score = AdjustedMean(*candidates.posteriors[s.index], s.mean) + config_.alpha * s.sd;
  }
  out->chosen = internal::ArgmaxUniformTies(out->ranking, rng);
}

double LinUcbPolicy::BaseProbability(const Candidates& /*candidates*/,
                                     std::span<const ArmScore> scored, int k) const {
  return internal::ArgmaxProbability(scored, k);
}

std::unique_ptr<Policy> MakeLinUcb(const PolicyConfig& config) {
  return std::make_unique<LinUcbPolicy>(config);
}

}  // namespace bandit
