// Epsilon-greedy whose exploration rate decays as 1 / t: epsilon_t = epsilon * decay / (decay + t)
// halves after `decay` rounds.
#include <algorithm>
#include <memory>

#include "bandit/policies_internal.h"

namespace bandit {

double DecayingEpsilonPolicy::Epsilon(int64_t round) const {
  const double t = static_cast<double>(std::max<int64_t>(round, 0));
  return std::min(1.0, config_.epsilon * config_.decay / (config_.decay + t));
}

std::unique_ptr<Policy> MakeDecayingEpsilon(const PolicyConfig& config) {
  return std::make_unique<DecayingEpsilonPolicy>(config);
}

}  // namespace bandit
