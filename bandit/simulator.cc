#include "bandit/simulator.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <utility>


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

Environment::Environment(const EnvironmentOptions& options, Eigen::MatrixXd theta)
    : options_(options), theta_(std::move(theta)) {}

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

namespace {

// A decision whose reward has not been revealed yet.
struct PendingDecision {
  int64_t round = 0;
  int chosen = 0;
  Eigen::VectorXd context;
  double reward = 0.0;     // drawn at decision time, revealed at round + delay
  double imputed = 0.0;    // r0 learned at decision time (kDecisionImputed)
  RegretSample sample;     // kept until finalisation when !regret_at_decision
  int64_t estimator_index = -1;  // its RegretSample index, when observed at decision time
};

// Every arm's posterior aged to the decision time's quantum, recomputed only when the arm
// changed or the quantum moved (at most once per arm per quantum, plus once per update).
class AsOfNowCache {
 public:
  AsOfNowCache(const std::vector<Posterior>& posteriors, double half_life)
      : posteriors_(posteriors),
        quantum_(half_life / Posterior::kTimeQuantaPerHalfLife),
        aged_(posteriors),
        version_(posteriors.size(), 0),
        aged_version_(posteriors.size(), -1),
        aged_key_(posteriors.size(), -1.0) {}

  void Touched(int arm) { ++version_[arm]; }

  const Posterior* At(int arm, double time) {
    const double key = std::floor(time / quantum_);
    if (aged_version_[arm] != version_[arm] || aged_key_[arm] != key) {
      aged_[arm] = posteriors_[arm].DiscountedTo(time);
      aged_version_[arm] = version_[arm];
      aged_key_[arm] = key;
    }
    return &aged_[arm];
  }

 private:
  const std::vector<Posterior>& posteriors_;
  double quantum_;
  std::vector<Posterior> aged_;
  std::vector<int64_t> version_, aged_version_;
  std::vector<double> aged_key_;
};

}  // namespace

SimulationResult Simulate(const Environment& initial_env, const PolicyConfig& policy_config,
                          const SimulationOptions& options) {
  const int k_arms = initial_env.arms();
  const int dim = initial_env.dim();
  const std::unique_ptr<Policy> policy = MakePolicy(policy_config);
  std::optional<Environment> drifted;
  if (options.drift_round > 0) {
    EnvironmentOptions eopts = initial_env.options();
    eopts.seed = options.drift_seed;
    drifted.emplace(eopts);
  }
  const FeedbackOptions& feedback = options.feedback;
  const int64_t delay = std::max<int64_t>(0, feedback.delay);
  const bool impute = feedback.learn_at == LearnAt::kDecisionImputed;
  const bool as_of_now =
      options.score_as_of_decision && options.posterior.forgetting_half_life > 0.0;

  std::vector<Posterior> posteriors(k_arms, Posterior(dim, options.posterior));
  std::vector<const Posterior*> posterior_ptrs(k_arms);
  for (int a = 0; a < k_arms; ++a) posterior_ptrs[a] = &posteriors[a];
  std::optional<AsOfNowCache> aged;
  if (as_of_now) aged.emplace(posteriors, options.posterior.forgetting_half_life);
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
  const Posterior prior(dim, options.posterior);
  // The estimator re-scores with today's posteriors; scoring as of now, every arm aged to the
  // latest decision time.
  double latest = 0.0;
  auto lookup = [&posteriors, &aged, &latest](std::string_view arm) -> const Posterior* {
    int a = -1;
    const auto [end, ec] = std::from_chars(arm.data(), arm.data() + arm.size(), a);
    if (ec != std::errc() || end != arm.data() + arm.size() || a < 0 ||
        a >= static_cast<int>(posteriors.size())) {
      return nullptr;
    }
    return aged.has_value() ? aged->At(a, latest) : &posteriors[a];
  };
  auto observe = [&](RegretSample sample) {
    if (!estimator.has_value()) return;
    sample.index = estimator->decisions();
    // In order by construction, so Observe cannot refuse it.
    const absl::Status observed = estimator->Observe(std::move(sample));
    static_cast<void>(observed);
  };

  // Contexts and rewards come from one run stream; each decision draws from its own stream
  // keyed by the round, as the server keys decisions by event id, so a decision can be replayed.
  Rng run_rng(options.seed);
  const uint64_t decision_seed = options.seed ^ kDecisionStreamSalt;
  Eigen::MatrixXd x(dim, 1);
  Eigen::VectorXd context(dim);
  Decision decision;
  double regret = 0.0;
  size_t next_checkpoint = 0;
  std::deque<PendingDecision> pending;
  for (int64_t round = 0; round < options.rounds; ++round) {
    const Environment& env =
        drifted.has_value() && round >= options.drift_round ? *drifted : initial_env;
    const double now = static_cast<double>(round);
    latest = now;
    env.SampleContext(run_rng, &context);
    x.col(0) = context;
    if (aged.has_value()) {
      for (int a = 0; a < k_arms; ++a) posterior_ptrs[a] = aged->At(a, now);
    }
    const Candidates candidates{x, posterior_ptrs, round};
    Rng decision_rng(decision_seed, std::to_string(round));
    policy->Choose(candidates, decision_rng, &decision);
    const int chosen = decision.chosen;
    const double reward = env.SampleReward(context, chosen, run_rng);
    regret += env.BestExpectedReward(context) - env.ExpectedReward(context, chosen);
    result.total_reward += reward;

    PendingDecision p;
    p.round = round;
    p.chosen = chosen;
    p.context = context;
    p.reward = reward;
    if (impute) {
      p.imputed = feedback.imputation == Imputation::kDefaultReward
                      ? feedback.default_reward
                      : std::clamp(posterior_ptrs[chosen]->Mean(context), feedback.reward_min,
                                   feedback.reward_max);
      posteriors[chosen].Update(context, p.imputed, 1.0, now);
      if (aged.has_value()) aged->Touched(chosen);
    }
    RegretSample sample;
    sample.time = now;
    sample.arms = arm_ids;
    sample.features = x;
    sample.chosen = chosen;
    sample.propensity = decision.propensity;
    sample.reward = delay == 0 ? reward : p.imputed;
    if (feedback.regret_at_decision || delay == 0) {
      sample.reward_final = delay == 0;
      p.estimator_index = estimator.has_value() ? estimator->decisions() : -1;
      observe(std::move(sample));
    } else {
      sample.reward = reward;
      p.sample = std::move(sample);
    }
    pending.push_back(std::move(p));

    // Reveal every reward that is due: decision t's after decision t + delay.
    while (!pending.empty() && pending.front().round + delay <= round) {
      PendingDecision& done = pending.front();
      const double t = static_cast<double>(done.round);
      if (impute) {
        posteriors[done.chosen].Correct(done.context, done.imputed, done.reward, 1.0, t);
      } else {
        posteriors[done.chosen].Update(done.context, done.reward, 1.0, t);
      }
      if (aged.has_value()) aged->Touched(done.chosen);
      if (delay > 0 && estimator.has_value()) {
        if (feedback.regret_at_decision) {
          estimator->Finalise(done.estimator_index, done.imputed, done.reward);
        } else {
          observe(std::move(done.sample));
        }
      }
      pending.pop_front();
    }

    while (next_checkpoint < result.rounds_at.size() &&
           result.rounds_at[next_checkpoint] == round + 1) {
      result.true_regret.push_back(regret);
      if (estimator.has_value() && options.estimate_at_checkpoints) {
        result.checkpoint_estimates.push_back(estimator->Estimate(lookup, prior));
      }
      ++next_checkpoint;
    }
  }
  result.final_true_regret = regret;

  if (estimator.has_value()) {
    result.estimate = options.estimate_at_checkpoints && !result.checkpoint_estimates.empty()
                          ? result.checkpoint_estimates.back()
                          : estimator->Estimate(lookup, prior);
  }
  return result;
}

}  // namespace bandit
