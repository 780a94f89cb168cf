// UCB1 (Auer, Cesa-Bianchi & Fischer 2002), context-free, on the posterior's (possibly
// discounted) observation counters.
#include <algorithm>
#include <cmath>
#include <limits>
#include <memory>

#include "bandit/policies_internal.h"

namespace bandit {

void Ucb1Policy::ScoreAndPick(const Candidates& candidates, Rng& rng, Decision* out) const {
  const int n = candidates.size();
  double total = 0.0;
  for (int k = 0; k < n; ++k) total += candidates.posteriors[k]->weight_sum();
  const double log_total = std::log(std::max(total, 1.0));
  out->ranking.resize(n);
  for (int k = 0; k < n; ++k) {
    const Posterior& p = *candidates.posteriors[k];
    const double count = p.weight_sum();
    const double mean = count > 0.0 ? p.reward_sum() / count : 0.0;
    // Unplayed arms come first (ties among them uniform).
    const double score = count > 0.0
                             ? AdjustedMean(p, mean) + config_.ucb_c * std::sqrt(log_total / count)
                             : std::numeric_limits<double>::infinity();
    out->ranking[k] = ArmScore{k, mean, 0.0, score};
  }
  out->chosen = internal::ArgmaxUniformTies(out->ranking, rng);
}

double Ucb1Policy::BaseProbability(const Candidates& /*candidates*/,
                                   std::span<const ArmScore> scored, int k) const {
  return internal::ArgmaxProbability(scored, k);
}

std::unique_ptr<Policy> MakeUcb1(const PolicyConfig& config) {
  return std::make_unique<Ucb1Policy>(config);
}

}  // namespace bandit
