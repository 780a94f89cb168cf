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

namespace {

// The sampled scores' laws N(AdjustedMean_j, (ts_scale sd_j)^2) of every candidate, into
// thread-local buffers (no allocation once warmed up).
struct ScoreLaws {
  std::vector<double> means;
  std::vector<double> sds;
};

}  // namespace

double LinearTsPolicy::BaseProbability(const Candidates& candidates,
                                       std::span<const ArmScore> scored, int k) const {
  thread_local ScoreLaws laws;
  FillScoreLaws(candidates, scored, &laws.means, &laws.sds);
  return ProbabilityOfMax(laws.means, laws.sds, k);
}

void LinearTsPolicy::BaseProbabilities(const Candidates& candidates,
                                       std::span<const ArmScore> scored,
                                       std::span<double> out) const {
  thread_local ScoreLaws laws;
  FillScoreLaws(candidates, scored, &laws.means, &laws.sds);
  ProbabilitiesOfMax(laws.means, laws.sds, out);
}

void LinearTsPolicy::FillScoreLaws(const Candidates& candidates, std::span<const ArmScore> scored,
                                   std::vector<double>* means, std::vector<double>* sds) const {
  means->resize(scored.size());
  sds->resize(scored.size());
  for (size_t j = 0; j < scored.size(); ++j) {
    (*means)[j] = AdjustedMean(*candidates.posteriors[j], scored[j].mean);
    (*sds)[j] = config_.ts_scale * scored[j].sd;
  }
}

std::unique_ptr<Policy> MakeLinearTs(const PolicyConfig& config) {
  return std::make_unique<LinearTsPolicy>(config);
}

}  // namespace bandit
