#include "bandit/simulator.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <memory>
#include <optional>
#include <string>
#include <string_view>


namespace bandit {
namespace {

double Sigmoid(double z) { return 1.0 / (1.0 + std::exp(-z)); }

// Separates the run's decision streams from its context/reward stream (both come from the run
// seed).
constexpr uint64_t kDecisionStreamSalt = 0xD1B54A32D192ED03ULL;

}  // namespace

Environment::Environment(const EnvironmentOptions& options)
    : options_(options), theta_(options.dim, options.arms) {
  Rng rng(options.seed);
  for (int a = 0; a < options.arms; ++a) {
    for (int i = 0; i < options.dim; ++i) {
      const double z = rng.Normal();
      if (options.kind == EnvironmentKind::kLinearGaussian) {
        theta_(i, a) = z;
      } else if (i == 0) {
        theta_(i, a) = options.base_logit + 0.5 * z;
      } else {
        theta_(i, a) = options.logit_scale * z;
      }
    }
  }
}

void Environment::SampleContext(Rng& rng, Eigen::VectorXd* x) const {
  const int d = options_.dim;
  x->resize(d);
  (*x)(0) = 1.0;
  // Scaled so the non-constant part has unit expected squared norm whatever d is.
  const double scale = d > 1 ? 1.0 / std::sqrt(static_cast<double>(d - 1)) : 0.0;
  for (int i = 1; i < d; ++i) (*x)(i) = rng.Normal() * scale;
}

double Environment::ExpectedReward(const Eigen::Ref<const Eigen::VectorXd>& x, int arm) const {
  const double z = theta_.col(arm).dot(x);
  return options_.kind == EnvironmentKind::kLinearGaussian ? z : Sigmoid(z);
}

double Environment::SampleReward(const Eigen::Ref<const Eigen::VectorXd>& x, int arm,
                                 Rng& rng) const {
  const double mean = ExpectedReward(x, arm);
  if (options_.kind == EnvironmentKind::kLinearGaussian) {
    return mean + options_.noise_sd * rng.Normal();
  }
  return rng.Uniform() < mean ? 1.0 : 0.0;
}

double Environment::BestExpectedReward(const Eigen::Ref<const Eigen::VectorXd>& x) const {
  // The link is monotone, so the best arm is the one with the largest linear score.
  return options_.kind == EnvironmentKind::kLinearGaussian
             ? (theta_.transpose() * x).maxCoeff()
             : Sigmoid((theta_.transpose() * x).maxCoeff());
}

SimulationResult Simulate(const Environment& env, const PolicyConfig& policy_config,
                          const SimulationOptions& options) {
  const int k_arms = env.arms();
  const int dim = env.dim();
  const std::unique_ptr<Policy> policy = MakePolicy(policy_config);

  std::vector<Posterior> posteriors(k_arms, Posterior(dim, options.posterior));
  std::vector<const Posterior*> posterior_ptrs(k_arms);
  for (int a = 0; a < k_arms; ++a) posterior_ptrs[a] = &posteriors[a];
  std::vector<std::string> arm_ids(k_arms);
  for (int a = 0; a < k_arms; ++a) arm_ids[a] = std::to_string(a);

  SimulationResult result;
  const int checkpoints = static_cast<int>(
      std::clamp<int64_t>(options.checkpoints, options.rounds > 0 ? 1 : 0, options.rounds));
  for (int c = 0; c < checkpoints; ++c) {
    result.rounds_at.push_back(options.rounds * (c + 1) / checkpoints);
  }
  result.true_regret.reserve(result.rounds_at.size());

  std::optional<RegretEstimator> estimator;
  if (options.estimate_regret) estimator.emplace(options.regret);

  // Contexts and rewards come from one run stream; each decision draws from its own stream
  // keyed by the round, as the server keys decisions by event id, so a decision can be replayed.
  Rng run_rng(options.seed);
  const uint64_t decision_seed = options.seed ^ kDecisionStreamSalt;
  Eigen::MatrixXd x(dim, 1);
  Eigen::VectorXd context(dim);
  Decision decision;
  double regret = 0.0;
  size_t next_checkpoint = 0;
  for (int64_t round = 0; round < options.rounds; ++round) {
    env.SampleContext(run_rng, &context);
    x.col(0) = context;
    const Candidates candidates{x, posterior_ptrs, round};
    Rng decision_rng(decision_seed, std::to_string(round));
    policy->Choose(candidates, decision_rng, &decision);
    const int chosen = decision.chosen;
    const double reward = env.SampleReward(context, chosen, run_rng);
    posteriors[chosen].Update(context, reward, 1.0, static_cast<double>(round));
    regret += env.BestExpectedReward(context) - env.ExpectedReward(context, chosen);
    result.total_reward += reward;

    if (estimator.has_value()) {
      RegretSample sample;
      sample.index = round;
      sample.time = static_cast<double>(round);
      sample.arms = arm_ids;
      sample.features = x;
      sample.chosen = chosen;
      sample.propensity = decision.propensity;
      sample.reward = reward;
      // In order by construction (index == round), so Observe cannot refuse it.
      const absl::Status observed = estimator->Observe(std::move(sample));
      static_cast<void>(observed);
    }
    while (next_checkpoint < result.rounds_at.size() &&
           result.rounds_at[next_checkpoint] == round + 1) {
      result.true_regret.push_back(regret);
      ++next_checkpoint;
    }
  }
  result.final_true_regret = regret;

  if (estimator.has_value()) {
    const Posterior prior(dim, options.posterior);
    auto lookup = [&posteriors](std::string_view arm) -> const Posterior* {
      int a = -1;
      const auto [end, ec] = std::from_chars(arm.data(), arm.data() + arm.size(), a);
      if (ec != std::errc() || end != arm.data() + arm.size() || a < 0 ||
          a >= static_cast<int>(posteriors.size())) {
        return nullptr;
      }
      return &posteriors[a];
    };
    result.estimate = estimator->Estimate(lookup, prior);
  }
  return result;
}

}  // namespace bandit
