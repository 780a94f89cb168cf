// Boltzmann (softmax) exploration over the optimism-adjusted posterior means.
#include <algorithm>
#include <cmath>
#include <memory>

#include "bandit/policies_internal.h"

namespace bandit {
namespace {

// max_j score_j: subtracting it keeps exp() in range (the largest term is exactly 1).
double MaxScore(std::span<const ArmScore> scored) {
  double m = scored[0].score;
  for (const ArmScore& s : scored) m = std::max(m, s.score);
  return m;
}

}  // namespace

void SoftmaxPolicy::ScoreAndPick(const Candidates& candidates, Rng& rng, Decision* out) const {
  internal::FillLinearScores(candidates, &out->ranking);
  for (ArmScore& s : out->ranking) {
    s.score = AdjustedMean(*candidates.posteriors[s.index], s.mean);
  }
  const double max_score = MaxScore(out->ranking);
  const double inv_t = 1.0 / config_.temperature;
  double total = 0.0;
  for (const ArmScore& s : out->ranking) total += std::exp((s.score - max_score) * inv_t);
  // Inverse CDF; the last candidate absorbs rounding at the top end.
  const double u = rng.Uniform() * total;
  double cumulative = 0.0;
  const int n = candidates.size();
  out->chosen = n - 1;
  for (int k = 0; k < n; ++k) {
    cumulative += std::exp((out->ranking[k].score - max_score) * inv_t);
    if (u < cumulative) {
      out->chosen = k;
      break;
    }
  }
}

double SoftmaxPolicy::BaseProbability(const Candidates& /*candidates*/,
                                      std::span<const ArmScore> scored, int k) const {
  const double max_score = MaxScore(scored);
  const double inv_t = 1.0 / config_.temperature;
  double total = 0.0;
  for (const ArmScore& s : scored) total += std::exp((s.score - max_score) * inv_t);
  return std::exp((scored[k].score - max_score) * inv_t) / total;
}

std::unique_ptr<Policy> MakeSoftmax(const PolicyConfig& config) {
  return std::make_unique<SoftmaxPolicy>(config);
}

}  // namespace bandit
