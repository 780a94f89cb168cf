#include "bandit/multitask_simulator.h"

#include <algorithm>
#include <cmath>
#include <memory>
#include <utility>

#include "absl/strings/str_cat.h"
#include "bandit/absl_compat.h"
#include "bandit/policy_sharing.h"

namespace bandit {
namespace {

// Stream salts: one seed, independent streams for the task set's parts and the run's parts.
constexpr uint64_t kSharedTaskSalt = 0x5DEECE66DULL;
constexpr uint64_t kOwnTaskSalt = 0xA0761D6478BD642FULL;
constexpr uint64_t kContextSalt = 0xE7037ED1A0B428DBULL;
constexpr uint64_t kRewardSalt = 0x8EBC6AF09C88C6E3ULL;
constexpr uint64_t kDecisionSalt = 0x589965CC75374CC3ULL;
constexpr uint64_t kFreshSalt = 0x1D8E4E27C47D124FULL;

uint64_t Mix(uint64_t seed, uint64_t salt, uint64_t index) {
  uint64_t state = seed ^ salt;
  SplitMix64(state);
  state ^= index * 0x9E3779B97F4A7C15ULL;
  return SplitMix64(state);
}

// Index of the largest posterior mean for context x (first on ties: only the final, learned
// policies are scored this way, where exact ties do not occur).
int GreedyArm(const std::vector<Posterior>& arms, const Eigen::VectorXd& x) {
  int best = 0;
  double best_mean = arms[0].Mean(x);
  for (int a = 1; a < static_cast<int>(arms.size()); ++a) {
    const double m = arms[a].Mean(x);
    if (m > best_mean) {
      best_mean = m;
      best = a;
    }
  }
  return best;
}

// Effective rank and covered-arm count of a block-diagonal matrix given by its blocks.
void BlockDiversity(const std::vector<Eigen::MatrixXd>& blocks, double* effective_rank,
                    int* covered) {
  std::vector<double> eigenvalues;
  *covered = 0;
  for (const Eigen::MatrixXd& block : blocks) {
    const Spectrum s = CovarianceSpectrum(block);
    if (s.trace > 0.0) ++*covered;
    eigenvalues.insert(eigenvalues.end(), s.eigenvalues.begin(), s.eigenvalues.end());
  }
  // The blocks' spectra together are the whole matrix's: exp(entropy of eigenvalue / trace).
  double trace = 0.0, entropy = 0.0;
  for (double e : eigenvalues) trace += e;
  for (double e : eigenvalues) {
    if (e > 0.0) entropy -= (e / trace) * std::log(e / trace);
  }
  *effective_rank = trace > 0.0 ? std::exp(entropy) : 0.0;
}

}  // namespace

absl::Status ValidateMultitaskEnvironmentOptions(const MultitaskEnvironmentOptions& o) {
  if (o.tasks < 1)
    return absl::InvalidArgumentError(absl::StrCat("tasks must be >= 1, got ", o.tasks));
  if (!(o.similarity >= 0.0 && o.similarity <= 1.0)) {
    return absl::InvalidArgumentError(
        absl::StrCat("similarity must be in [0, 1], got ", o.similarity));
  }
  if (o.base.arms < 1)
    return absl::InvalidArgumentError(absl::StrCat("arms must be >= 1, got ", o.base.arms));
  if (o.base.dim < 1)
    return absl::InvalidArgumentError(absl::StrCat("dim must be >= 1, got ", o.base.dim));
  return absl::OkStatus();
}

MultitaskEnvironment::MultitaskEnvironment(const MultitaskEnvironmentOptions& options)
    : options_(options) {
  EnvironmentOptions shared_options = options.base;
  shared_options.seed = Mix(options.base.seed, kSharedTaskSalt, 0);
  const Eigen::MatrixXd shared = Environment(shared_options).theta();
  // The prior mean the tasks are spread around (see the header).
  Eigen::MatrixXd mean = Eigen::MatrixXd::Zero(options.base.dim, options.base.arms);
  if (options.base.kind == EnvironmentKind::kLogisticBernoulli) {
    mean.row(0).setConstant(options.base.base_logit);
  }
  const double a = std::sqrt(options.similarity);
  const double b = std::sqrt(1.0 - options.similarity);
  tasks_.reserve(options.tasks);
  for (int i = 0; i < options.tasks; ++i) {
    EnvironmentOptions own_options = options.base;
    own_options.seed = Mix(options.base.seed, kOwnTaskSalt, static_cast<uint64_t>(i));
    const Eigen::MatrixXd own = Environment(own_options).theta();
    tasks_.emplace_back(own_options, mean + a * (shared - mean) + b * (own - mean));
  }
}

std::string MultitaskStrategyName(const MultitaskStrategy& s) {
  const char* prefix = s.policy_sharing ? "shared_" : "independent_";
  switch (s.policy.kind) {
    case PolicyKind::kEpsilonGreedy:
      return absl::StrCat(prefix, "egreedy");
    case PolicyKind::kLinUcb:
      return absl::StrCat(prefix, "linucb");
    default:
      return absl::StrCat(prefix, Sv(PolicyKindName(s.policy.kind)));
  }
}

absl::Status ValidateMultitaskSimulation(const MultitaskStrategy& strategy,
                                         const MultitaskSimulationOptions& o, int tasks) {
  if (absl::Status s = ValidatePolicyConfig(strategy.policy); !s.ok()) return s;
  if (o.rounds < 1)
    return absl::InvalidArgumentError(absl::StrCat("rounds must be >= 1, got ", o.rounds));
  if (o.cold_tasks < 0 || o.cold_tasks >= tasks) {
    return absl::InvalidArgumentError(
        absl::StrCat("cold_tasks must be in [0, tasks - 1 = ", tasks - 1, "], got ", o.cold_tasks));
  }
  if (o.cold_start_round < 0 || o.cold_start_round >= o.rounds) {
    return absl::InvalidArgumentError(
        absl::StrCat("cold_start_round must be in [0, rounds), got ", o.cold_start_round));
  }
  if (o.fresh_contexts < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("fresh_contexts must be >= 1, got ", o.fresh_contexts));
  }
  if (o.checkpoints < 1 || o.checkpoints > o.rounds) {
    return absl::InvalidArgumentError(
        absl::StrCat("checkpoints must be in [1, rounds], got ", o.checkpoints));
  }
  if (absl::Status s = Posterior::Validate(1, o.posterior); !s.ok()) return s;
  return absl::OkStatus();
}

MultitaskResult SimulateMultitask(const MultitaskEnvironment& env,
                                  const MultitaskStrategy& strategy,
                                  const MultitaskSimulationOptions& options) {
  const int num_tasks = env.tasks();
  const int k_arms = env.arms();
  const int dim = env.dim();
  const bool logistic = env.options().base.kind == EnvironmentKind::kLogisticBernoulli;
  const double noise_sd = env.options().base.noise_sd;
  const std::unique_ptr<Policy> policy = MakePolicy(strategy.policy);
  const int first_cold = num_tasks - options.cold_tasks;
  auto joined = [&](int task, int64_t round) {
    return task < first_cold || round >= options.cold_start_round;
  };

  std::vector<std::vector<Posterior>> posteriors(
      num_tasks, std::vector<Posterior>(k_arms, Posterior(dim, options.posterior)));
  std::vector<std::vector<const Posterior*>> pointers(num_tasks);
  for (int i = 0; i < num_tasks; ++i) {
    for (int a = 0; a < k_arms; ++a) pointers[i].push_back(&posteriors[i][a]);
  }

  MultitaskResult result;
  result.task_regret.assign(num_tasks, 0.0);
  for (int c = 0; c < options.checkpoints; ++c) {
    result.rounds_at.push_back(options.rounds * (c + 1) / options.checkpoints);
  }
  size_t next_checkpoint = 0;

  Rng context_rng(Mix(options.seed, kContextSalt, 0));
  Rng reward_rng(Mix(options.seed, kRewardSalt, 0));
  const uint64_t decision_seed = Mix(options.seed, kDecisionSalt, 0);
  Eigen::MatrixXd x(dim, 1);
  Eigen::VectorXd context(dim);
  Eigen::VectorXd noise(num_tasks);  // per task: a uniform (logistic) or a normal (linear)
  Eigen::VectorXd rewards(num_tasks);
  std::vector<int> active;
  std::vector<TaskCandidates> group;
  Decision own;
  SharedDecision shared;
  int64_t slot = 0;
  for (int64_t round = 0; round < options.rounds; ++round) {
    active.clear();
    for (int i = 0; i < num_tasks; ++i) {
      if (joined(i, round)) active.push_back(i);
    }
    for (int served = 0; served < num_tasks; ++served, ++slot) {
      // Every slot draws its context and noise, served or not, so the streams stay aligned
      // across strategies and cold-start settings.
      env.task(0).SampleContext(context_rng, &context);
      for (int i = 0; i < num_tasks; ++i)
        noise(i) = logistic ? reward_rng.Uniform() : reward_rng.Normal();
      if (!joined(served, round)) continue;
      x.col(0) = context;
      Rng decision_rng(decision_seed ^ (static_cast<uint64_t>(slot) * 0x9E3779B97F4A7C15ULL));
      int acting = served;
      int chosen = 0;
      double propensity = 0.0;
      if (strategy.policy_sharing) {
        group.clear();
        for (int i : active) group.push_back({policy.get(), Candidates{x, pointers[i], round}});
        ChooseShared(group, {}, decision_rng, &shared);
        acting = active[shared.task];
        chosen = shared.chosen;
        propensity = shared.propensity;
      } else {
        policy->Choose(Candidates{x, pointers[served], round}, decision_rng, &own);
        chosen = own.chosen;
        propensity = own.propensity;
      }

      const Environment& truth = env.task(served);
      const double regret =
          truth.BestExpectedReward(context) - truth.ExpectedReward(context, chosen);
      result.task_regret[served] += regret;
      result.regret += regret;
      if (served >= first_cold) result.cold_regret += regret;
      ++result.decisions;

      rewards.setZero();
      for (int i : active) {
        const double mean = env.task(i).ExpectedReward(context, chosen);
        rewards(i) = logistic ? (noise(i) < mean ? 1.0 : 0.0) : mean + noise_sd * noise(i);
      }
      const double t = static_cast<double>(round);
      if (strategy.data_sharing) {
        const bool every = options.observation == RewardObservation::kEveryTask;
        for (int i : active) {
          posteriors[i][chosen].Update(context, every ? rewards(i) : rewards(served), 1.0, t);
        }
      } else {
        posteriors[served][chosen].Update(context, rewards(served), 1.0, t);
      }
      if (options.record_decisions) {
        result.log.push_back({round, served, acting, chosen, propensity, context, rewards});
      }
    }
    while (next_checkpoint < result.rounds_at.size() &&
           result.rounds_at[next_checkpoint] == round + 1) {
      result.regret_at.push_back(result.regret);
      ++next_checkpoint;
    }
  }

  // The final greedy policies on fresh contexts (one stream, the same for every strategy).
  Rng fresh_rng(Mix(options.seed, kFreshSalt, 0));
  result.task_suboptimality.assign(num_tasks, 0.0);
  std::vector<Eigen::MatrixXd> greedy_moment(k_arms, Eigen::MatrixXd::Zero(dim, dim));
  std::vector<Eigen::MatrixXd> optimal_moment(k_arms, Eigen::MatrixXd::Zero(dim, dim));
  const double share = 1.0 / (static_cast<double>(num_tasks) * options.fresh_contexts);
  Eigen::VectorXd scores(k_arms);
  for (int n = 0; n < options.fresh_contexts; ++n) {
    env.task(0).SampleContext(fresh_rng, &context);
    const Eigen::MatrixXd xx = share * context * context.transpose();
    for (int i = 0; i < num_tasks; ++i) {
      const Environment& truth = env.task(i);
      const int greedy = GreedyArm(posteriors[i], context);
      result.task_suboptimality[i] +=
          truth.BestExpectedReward(context) - truth.ExpectedReward(context, greedy);
      int optimal = 0;
      scores.noalias() = truth.theta().transpose() * context;
      scores.maxCoeff(&optimal);
      greedy_moment[greedy] += xx;
      optimal_moment[optimal] += xx;
    }
  }
  BlockDiversity(greedy_moment, &result.greedy_effective_rank, &result.greedy_arms_covered);
  BlockDiversity(optimal_moment, &result.optimal_effective_rank, &result.optimal_arms_covered);
  for (int i = 0; i < num_tasks; ++i) {
    result.task_suboptimality[i] /= options.fresh_contexts;
    result.final_suboptimality += result.task_suboptimality[i] / num_tasks;
    if (i >= first_cold) {
      result.cold_final_suboptimality += result.task_suboptimality[i] / options.cold_tasks;
    }
  }
  return result;
}

double StudentT975(int df) {
  static constexpr double kTable[30] = {
      12.7062, 4.30265, 3.18245, 2.77645, 2.57058, 2.44691, 2.36462, 2.30600, 2.26216, 2.22814,
      2.20099, 2.17881, 2.16037, 2.14479, 2.13145, 2.11991, 2.10982, 2.10092, 2.09302, 2.08596,
      2.07961, 2.07387, 2.06866, 2.06390, 2.05954, 2.05553, 2.05183, 2.04841, 2.04523, 2.04227};
  if (df < 1) df = 1;
  if (df <= 30) return kTable[df - 1];
  // Cornish-Fisher expansion of the t quantile around the normal one (Abramowitz & Stegun
  // 26.7.5), to 1 / df^3.
  const double z = 1.959963984540054;
  const double z3 = z * z * z, z5 = z3 * z * z, z7 = z5 * z * z;
  const double v = static_cast<double>(df);
  return z + (z3 + z) / (4 * v) + (5 * z5 + 16 * z3 + 3 * z) / (96 * v * v) +
         (3 * z7 + 19 * z5 + 17 * z3 - 15 * z) / (384 * v * v * v);
}

SeedInterval MeanInterval(std::span<const double> values) {
  SeedInterval out;
  out.n = static_cast<int>(values.size());
  if (out.n == 0) return out;
  for (double v : values) out.mean += v;
  out.mean /= out.n;
  out.lo = out.hi = out.mean;
  if (out.n == 1) return out;
  double ss = 0.0;
  for (double v : values) ss += (v - out.mean) * (v - out.mean);
  out.sd = std::sqrt(ss / (out.n - 1));
  const double half = StudentT975(out.n - 1) * out.sd / std::sqrt(static_cast<double>(out.n));
  out.lo = out.mean - half;
  out.hi = out.mean + half;
  return out;
}

SeedInterval PairedDifference(std::span<const double> a, std::span<const double> b) {
  std::vector<double> diff(a.size());
  for (size_t s = 0; s < a.size(); ++s) diff[s] = a[s] - b[s];
  return MeanInterval(diff);
}

}  // namespace bandit
