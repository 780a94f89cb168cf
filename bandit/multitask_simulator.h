// Task groups in simulation: T tasks over the same K arms and context distribution, each with its
// own true parameters, served together; measures when policy sharing (bandit/policy_sharing.h)
// and data sharing pay (the study behind README "Task groups: when to share").
//
// Task sets (MultitaskEnvironmentOptions::similarity = s in [0, 1]): every task's parameters
// have the marginal law of one Environment (bandit/simulator.h); with m the prior mean (the
// logistic intercept base_logit in row 0, else 0),
//   theta_i = m + sqrt(s) (theta_shared - m) + sqrt(1 - s) (theta_own_i - m),
// theta_shared and theta_own_i independent Environment draws. So s is the correlation of any two
// tasks' parameters: 0 = `diverse` (independent tasks), 1 = identical tasks; `similar` is a
// shared parameter plus a small per-task perturbation (s = 0.9: perturbation sd 0.32 of the
// parameters' sd). The context x (first feature 1) is the same for every task.
//
// Protocol. Each round, every active task in turn (round-robin, not a random task: every task
// gets the same traffic, as sites or reward signals of one group do, with less variance than
// random arrivals, and T = 1 is the plain single-task run) receives a fresh context, and the
// strategy chooses one arm on its behalf (the *served* task):
//   policy sharing off: the served task's own policy on its own posteriors;
//   policy sharing on:  ChooseShared over the active tasks, uniform weights: a task i is drawn
//                       and its policy acts on its own posteriors; the propensity is the exact
//                       mixture probability.
// Rewards: by default every task's reward for the decision is observed (RewardObservation::
// kEveryTask, the ad server's case: one impression, a click and a purchase signal); with
// kServedTaskOnly only the served task's.
// Learning (immediate, one ridge update of the chosen arm per learning task):
//   data sharing off: only the served task learns, from its own reward;
//   data sharing on:  every active task learns from every decision, with its own reward if
//                     observed, else (kServedTaskOnly) with the served task's reward: pooling,
//                     biased unless the tasks are alike.
// No importance weights are needed: a ridge posterior fitted on data collected by another policy
// is still the ridge solve on that data.
// Cold tasks: the last `cold_tasks` tasks join at round `cold_start_round` with prior posteriors
// (they neither act nor learn before; the warm tasks have learned meanwhile).
//
// Metrics (true parameters known): online regret = sum over decisions of
// max_a E[r_served | x, a] - E[r_served | x, chosen]; final suboptimality = mean over tasks and
// `fresh_contexts` fresh contexts of max_a E[r_i | x, a] - E[r_i | x, greedy_i(x)], greedy_i the
// argmax of task i's posterior means at the end.
//
// Randomness: one seed drives three streams (contexts, rewards, decisions) drawn in a fixed
// order per slot whatever the strategy, so every strategy of one seed sees the same contexts and
// reward noise (common random numbers: paired comparisons across strategies are sharp).
//
// Threading: pure functions; MultitaskEnvironment is immutable after construction.
#ifndef BANDIT_MULTITASK_SIMULATOR_H_
#define BANDIT_MULTITASK_SIMULATOR_H_

#include <Eigen/Core>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "bandit/policy.h"
#include "bandit/posterior.h"
#include "bandit/random.h"
#include "bandit/simulator.h"

namespace bandit {

struct MultitaskEnvironmentOptions {
  // Reward model, arms, dim, noise, logit scales of every task (bandit/simulator.h); its seed
  // fixes the whole task set. Default here: logistic-Bernoulli, 30 arms, d = 6.
  EnvironmentOptions base = {.kind = EnvironmentKind::kLogisticBernoulli, .arms = 30, .dim = 6};
  int tasks = 5;            // T >= 1
  double similarity = 0.0;  // s in [0, 1], see the file comment; 0: diverse
};

// InvalidArgument naming the field (tasks, similarity, arms, dim).
absl::Status ValidateMultitaskEnvironmentOptions(const MultitaskEnvironmentOptions& options);

class MultitaskEnvironment {
 public:
  // REQUIRES: ValidateMultitaskEnvironmentOptions(options).ok().
  explicit MultitaskEnvironment(const MultitaskEnvironmentOptions& options);

  const MultitaskEnvironmentOptions& options() const { return options_; }
  int tasks() const { return static_cast<int>(tasks_.size()); }
  int arms() const { return options_.base.arms; }
  int dim() const { return options_.base.dim; }
  // Task i's reward model. REQUIRES: 0 <= i < tasks().
  const Environment& task(int i) const { return tasks_[i]; }

 private:
  MultitaskEnvironmentOptions options_;
  std::vector<Environment> tasks_;
};

enum class RewardObservation {
  kEveryTask,      // every task's reward of each decision (default)
  kServedTaskOnly  // only the served task's
};

struct MultitaskStrategy {
  // Every task's own exploration policy (the paper's: epsilon-greedy; also LinUCB).
  PolicyConfig policy = {.kind = PolicyKind::kEpsilonGreedy};
  bool policy_sharing = false;  // act with the mixture of the active tasks' policies
  bool data_sharing = false;    // every active task learns from every decision
};

// "independent_egreedy", "shared_egreedy", "independent_linucb", "shared_linucb" (other policy
// kinds: "independent_" / "shared_" + PolicyKindName). Data sharing is not part of the name.
std::string MultitaskStrategyName(const MultitaskStrategy& strategy);

struct MultitaskSimulationOptions {
  int64_t rounds = 5000;       // each round every active task is served once; >= 1
  uint64_t seed = 7;           // contexts, rewards and decisions (not the task set: its own seed)
  PosteriorOptions posterior;  // every task's per-arm ridge prior (default lambda 1)
  RewardObservation observation = RewardObservation::kEveryTask;
  int cold_tasks = 0;            // the last cold_tasks tasks join late; in [0, T)
  int64_t cold_start_round = 0;  // the round they join (0: all tasks from the start)
  int fresh_contexts = 1000;     // contexts per task of the final suboptimality; >= 1
  int checkpoints = 20;          // points of the regret curve, in [1, rounds]
  // Keep every decision in MultitaskResult::log (tests). Default false.
  bool record_decisions = false;
};

// InvalidArgument naming the field (rounds, cold_tasks, cold_start_round, fresh_contexts,
// checkpoints, and the policy's own fields) for `tasks` tasks.
absl::Status ValidateMultitaskSimulation(const MultitaskStrategy& strategy,
                                         const MultitaskSimulationOptions& options, int tasks);

struct MultitaskDecisionRecord {
  int64_t round = 0;
  int served = 0;           // the task the decision was made for
  int acting = 0;           // the task whose policy chose (== served without policy sharing)
  int chosen = 0;           // arm
  double propensity = 0.0;  // of `chosen` under the distribution that acted
  Eigen::VectorXd context;
  // Every task's reward draw for this decision (observed or not: the unobserved ones let a test
  // check that they were not learned); 0 for tasks not active yet.
  Eigen::VectorXd rewards;
};

struct MultitaskResult {
  std::vector<int64_t> rounds_at;    // checkpoint rounds (cumulative regret after that round)
  std::vector<double> regret_at;     // regret summed over tasks at rounds_at[i]
  double regret = 0.0;               // total online regret summed over tasks
  std::vector<double> task_regret;   // per task (served task's regret)
  double cold_regret = 0.0;          // of the cold tasks only (0 without cold tasks)
  double final_suboptimality = 0.0;  // mean over tasks and fresh contexts
  std::vector<double> task_suboptimality;
  double cold_final_suboptimality = 0.0;  // mean over the cold tasks (0 without)
  int64_t decisions = 0;
  // Diversity (the paper's condition, in this model's features phi(x, a) = e_a (x) x of
  // dimension K d): the pooled second moment (1 / (T N)) sum_i sum_x phi(x, pi_i(x)) phi^T over
  // the fresh contexts, for the tasks' final greedy policies and for their true optimal ones.
  // It is block-diagonal (one d x d block per arm); reported: its effective rank (of K d, see
  // Spectrum in bandit/policy_sharing.h) and the number of arms some policy picks (a block
  // that is not 0). Its smallest eigenvalue is 0 unless every arm is some task's choice.
  double greedy_effective_rank = 0.0;
  double optimal_effective_rank = 0.0;
  int greedy_arms_covered = 0;
  int optimal_arms_covered = 0;
  std::vector<MultitaskDecisionRecord> log;  // if record_decisions
};

// Runs one strategy on `env` (protocol and metrics in the file comment).
// REQUIRES: ValidateMultitaskSimulation(strategy, options, env.tasks()).ok().
// Deterministic: same env, strategy and options give the same result bit for bit.
// Cost: O(rounds T K d^2) without policy sharing, O(rounds T^2 K d^2) with it (every task's
// probability of the chosen arm), plus O(T fresh_contexts K d).
MultitaskResult SimulateMultitask(const MultitaskEnvironment& env,
                                  const MultitaskStrategy& strategy,
                                  const MultitaskSimulationOptions& options);

// Mean and two-sided 95% Student-t interval of per-seed values (mean +- t_{0.975, n-1} sd /
// sqrt(n)). n = 1: lo = hi = mean. n = 0: all 0.
struct SeedInterval {
  double mean = 0.0;
  double lo = 0.0;
  double hi = 0.0;
  double sd = 0.0;  // sample sd over seeds
  int n = 0;
};
SeedInterval MeanInterval(std::span<const double> values);
// Of the paired differences a[s] - b[s]. REQUIRES: a.size() == b.size().
SeedInterval PairedDifference(std::span<const double> a, std::span<const double> b);
// t_{0.975, df}, df >= 1 (exact table to df = 30, Cornish-Fisher expansion beyond: error < 1e-4).
double StudentT975(int df);

}  // namespace bandit

#endif  // BANDIT_MULTITASK_SIMULATOR_H_
