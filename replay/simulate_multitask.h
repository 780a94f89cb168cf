// The study behind `banditctl simulate --env=multitask` (flags in client/cmd_simulate.cc): runs
// the task-group strategies of bandit/multitask_simulator.h over many seeds (each seed a new task
// set and a new run) and reports, per strategy, the online regret summed over tasks and the final
// greedy policies' mean suboptimality, with 95% Student-t intervals over seeds, plus the paired
// effect of each mechanism (data sharing, policy sharing) on the same seeds. README "Task
// groups: when to share" is made of its output.
//
// Threading: pure functions (RunMultitaskSimulation writes only to `out` and the plot file);
// with threads > 1 seeds run on that many std::threads, results identical to threads = 1.
#ifndef REPLAY_SIMULATE_MULTITASK_H_
#define REPLAY_SIMULATE_MULTITASK_H_

#include <cstdint>
#include <ostream>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/multitask_simulator.h"
#include "bandit/simulator.h"

namespace bandit::replay {

enum class TaskSet { kDiverse, kSimilar };

struct MultitaskSimulateOptions {
  EnvironmentKind env = EnvironmentKind::kLogisticBernoulli;  // or linear-Gaussian (noise 0.5)
  int tasks = 5;                                              // T >= 1
  TaskSet task_set = TaskSet::kDiverse;
  double similarity = 0.9;  // of `similar` task sets, in [0, 1]; diverse is 0
  int arms = 30;            // >= 1
  int dim = 6;              // in [1, 4096]
  int64_t rounds = 5000;    // each round every task is served once; >= 1
  int seeds = 20;           // >= 1; seed k uses seed + k for task set and run
  uint64_t seed = 1;
  double epsilon = 0.1;       // epsilon-greedy rate, in [0, 1]
  double alpha = 0.5;         // LinUCB width (in unscaled posterior sds), >= 0
  double ridge_lambda = 1.0;  // every arm's prior precision, > 0
  RewardObservation observation = RewardObservation::kEveryTask;
  int cold_tasks = 0;            // the last cold_tasks tasks join late, in [0, T)
  int64_t cold_start_round = 0;  // when they join, in [0, rounds)
  int fresh_contexts = 1000;     // per task, for the final suboptimality; >= 1
  // Strategy names (independent_egreedy, shared_egreedy, independent_linucb, shared_linucb), in
  // order; each runs with data sharing off, then on (as `data_sharing` lists). Not empty.
  std::vector<std::string> strategies = {"independent_egreedy", "shared_egreedy",
                                         "independent_linucb", "shared_linucb"};
  std::vector<bool> data_sharing = {false, true};  // not empty
  bool json = false;                               // one JSON object instead of the tables
  std::string plot_path;  // also write an SVG of the mean regret curves here; empty: none
  int threads = 1;        // seeds in parallel, in [1, 64]
};

// InvalidArgument naming the first option out of range (e.g. "strategies: unknown name x").
absl::Status ValidateMultitaskSimulateOptions(const MultitaskSimulateOptions& options);

// One strategy with one data-sharing setting, over all seeds (index s = seed + s).
struct StrategyOutcome {
  std::string name;  // MultitaskStrategyName
  MultitaskStrategy strategy;
  std::vector<double> regret;               // per seed
  std::vector<double> final_suboptimality;  // per seed
  std::vector<double> cold_regret;          // per seed (0 without cold tasks)
  std::vector<double> cold_final_suboptimality;
  std::vector<double> greedy_effective_rank, optimal_effective_rank;  // per seed (of K d)
  std::vector<double> greedy_arms_covered, optimal_arms_covered;      // per seed
  std::vector<int64_t> rounds_at;                                     // the regret curve's rounds
  std::vector<double> mean_regret_at;  // mean over seeds at rounds_at
};

// Every (strategy, data sharing) pair in the order of options.strategies x options.data_sharing.
// InvalidArgument for invalid options.
absl::StatusOr<std::vector<StrategyOutcome>> RunMultitaskStudy(
    const MultitaskSimulateOptions& options);

// The effect of one mechanism on one strategy, paired over seeds: reduction = without - with
// (positive: the mechanism lowers regret / suboptimality).
struct MechanismEffect {
  std::string mechanism;      // "data_sharing" or "policy_sharing"
  std::string without, with;  // labels of the two runs, e.g. "independent_egreedy"
  SeedInterval regret_reduction;
  SeedInterval suboptimality_reduction;
  SeedInterval cold_regret_reduction;
};
// Data sharing on vs off for each strategy that ran both; policy sharing vs independent for each
// policy kind and data-sharing setting that ran both.
std::vector<MechanismEffect> MechanismEffects(const std::vector<StrategyOutcome>& outcomes);

// Runs the study and writes the tables (or with options.json one JSON object: settings,
// `strategies` [{name, task_set, data_sharing, policy_sharing, policy, regret_mean, regret_lo,
// regret_hi, regret_sd, final_suboptimality_mean, _lo, _hi, cold_regret_mean, _lo, _hi (with cold
// tasks), greedy_ / optimal_effective_rank_mean, greedy_ / optimal_arms_covered_mean,
// regret_per_seed}] and
// `effects` [{mechanism, without, with, regret_reduction_mean, _lo, _hi, ...}]) to `out`, and the
// plot if asked. InvalidArgument for invalid options, Internal when the plot cannot be written.
absl::Status RunMultitaskSimulation(const MultitaskSimulateOptions& options, std::ostream& out);

}  // namespace bandit::replay

#endif  // REPLAY_SIMULATE_MULTITASK_H_
