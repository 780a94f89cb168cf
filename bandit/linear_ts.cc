// Linear Thompson sampling (Agrawal & Goyal 2013). Each arm has its own posterior, so the
// sampled scores are independent 1-D Gaussians N(mean_k, (v sd_k)^2): sampling the score
// directly costs one normal per arm instead of a d-dimensional draw (and a Cholesky factor).
#include <memory>
#include <vector>

#include "bandit/gaussian_max.h"
#include "bandit/policies_internal.h"

namespace bandit {

void LinearTsPolicy::ScoreAndPick(const Candidates& candidates, Rng& rng, Decision* out) const {
  internal::FillLinearScores(candidates, &out->ranking);
  for (ArmScore& s : out->ranking) {
    s.score = AdjustedMean(*candidates.posteriors[s.index], s.mean) +
              config_.ts_scale * s.sd * rng.Normal();
  }
  // Ties have probability 0 except between point masses (sd == 0), which ProbabilityOfMax
  // also splits equally.
  out->chosen = internal::ArgmaxUniformTies(out->ranking, rng);
}

double LinearTsPolicy::BaseProbability(const Candidates& candidates,
                                       std::span<const ArmScore> scored, int k) const {
  thread_local std::vector<double> means;
  thread_local std::vector<double> sds;
  means.resize(scored.size());
  sds.resize(scored.size());
  for (size_t j = 0; j < scored.size(); ++j) {
    means[j] = AdjustedMean(*candidates.posteriors[j], scored[j].mean);
    sds[j] = config_.ts_scale * scored[j].sd;
  }
  return ProbabilityOfMax(means, sds, k);
}

std::unique_ptr<Policy> MakeLinearTs(const PolicyConfig& config) {
  return std::make_unique<LinearTsPolicy>(config);
}

}  // namespace bandit
