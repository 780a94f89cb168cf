// banditctl simulate: the synthetic-environment regret table, or with --data the multiclass
// bake-off. Flags are parsed here and copied into the replay/ library's options.
#include <iostream>
#include <string_view>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "bandit/absl_compat.h"
#include "client/flags.h"
#include "client/offline_commands.h"
#include "client/output.h"
#include "replay/simulate.h"
#include "replay/simulate_multiclass.h"
#include "replay/simulate_multitask.h"

namespace bandit::client {
namespace {

using replay::MulticlassOptions;
using replay::MultitaskSimulateOptions;
using replay::SimulateOptions;

constexpr char kMulticlassHelp[] =
    "Bake-off protocol on a multiclass CSV (label first, then features, one header line): one\n"
    "pass in file order, context = the row, arm = a class, reward 1 if arm == label; prints the\n"
    "progressive accuracy (mean reward so far) of each policy. greedy = linucb with alpha 0.\n"
    "Linear policies want comparable feature scales: use --standardize (or --scale). On\n"
    "digits.csv and wine.csv, --standardize --ridge_lambda=5 --alpha=0.1 --ts_scale=0.05 (0.02\n"
    "for wine) gives LinUCB 0.87 / 0.96 and LinTS 0.86 / 0.95 (seed 7).\n";

absl::StatusOr<std::vector<PolicyKind>> ParsePolicies(const std::string& text) {
  std::vector<PolicyKind> out;
  for (const std::string& name : cli::SplitList(text)) {
    absl::StatusOr<PolicyKind> kind = ParsePolicyKind(name);
    if (!kind.ok()) return kind.status();
    out.push_back(*kind);
  }
  return out;
}

int RunMulticlass(absl::Span<const std::string> args) {
  MulticlassOptions o;
  std::string policies = absl::StrJoin(o.policies, ",");
  cli::FlagSet flags("banditctl simulate --data=FILE.csv [--standardize] [flags]", kMulticlassHelp);
  flags.String("data", &o.data, "multiclass CSV: label, then features; one header line");
  flags.Bool("standardize", &o.standardize, "z-score each feature with the file's mean and sd");
  flags.Double("scale", &o.scale, "divide every feature by this (after --standardize)");
  flags.Double("alpha", &o.alpha, "LinUCB width");
  flags.Double("ts_scale", &o.ts_scale, "linear TS posterior scale v");
  flags.Double("ridge_lambda", &o.ridge_lambda, "ridge prior precision of every arm's posterior");
  flags.Double("epsilon", &o.epsilon, "epsilon-greedy rate (decaying epsilon starts at 1)");
  flags.Double("epsilon_decay", &o.epsilon_decay, "decaying epsilon half-life in rounds");
  flags.Double("temperature", &o.temperature, "softmax temperature");
  flags.Double("ucb_c", &o.ucb_c, "UCB1 width");
  flags.Uint64("seed", &o.seed, "seed of the decision streams");
  flags.Int("checkpoints", &o.checkpoints, "accuracy columns over the pass");
  flags.String("policies", &policies, "policy names, and greedy (linucb with alpha 0)");
  int exit_code = cli::kExitOk;
  if (!cli::ParseCommandLine(flags, args, nullptr, &exit_code)) return exit_code;
  o.policies = cli::SplitList(policies);
  if (absl::Status s = replay::ValidateMulticlassOptions(o); !s.ok()) {
    return cli::PrintUsageError(std::string(s.message()), flags);
  }
  if (absl::Status s = replay::RunMulticlass(o, std::cout); !s.ok()) return cli::PrintError(s);
  return cli::kExitOk;
}

constexpr char kMultitaskHelp[] =
    "Task groups (README \"Task groups: when to share\"): T tasks over the same arms and\n"
    "contexts, each with its own true parameters (diverse: independent; similar: correlation\n"
    "--similarity), served round-robin. Strategies act with each task's own policy\n"
    "(independent_*) or the mixture of all tasks' policies (shared_*), each with data sharing\n"
    "off (a task learns from its own decisions) and on (every task learns from every decision).\n"
    "Prints per strategy the regret summed over tasks and the final greedy policies' mean\n"
    "suboptimality with 95% Student-t intervals over seeds, and each mechanism's paired effect.\n";

bool ParseBoolList(const std::string& text, std::vector<bool>* out) {
  out->clear();
  for (const std::string& v : cli::SplitList(text)) {
    if (v == "off" || v == "false") {
      out->push_back(false);
    } else if (v == "on" || v == "true") {
      out->push_back(true);
    } else {
      return false;
    }
  }
  return true;
}

int RunMultitask(absl::Span<const std::string> args) {
  MultitaskSimulateOptions o;
  std::string env = "multitask";
  std::string reward = "logistic";
  std::string task_set = "diverse";
  std::string observation = "every_task";
  std::string strategies = absl::StrJoin(o.strategies, ",");
  std::string data_sharing = "off,on";
  cli::FlagSet flags("banditctl simulate --env=multitask [flags]", kMultitaskHelp);
  flags.String("env", &env, "multitask");
  flags.String("reward", &reward, "logistic (0/1, the default) or linear (Gaussian noise 0.5)");
  flags.Int("tasks", &o.tasks, "number of tasks T");
  flags.String("task_set", &task_set, "diverse (independent tasks) or similar");
  flags.Double("similarity", &o.similarity,
               "similar tasks: correlation of two tasks' parameters, in [0, 1]");
  flags.Int("arms", &o.arms, "number of arms K, shared by every task");
  flags.Int("dim", &o.dim, "context dimension d (first feature constant)");
  flags.Int64("rounds", &o.rounds, "rounds; each round serves every task once");
  flags.Int("seeds", &o.seeds, "seeds (each a new task set and run)");
  flags.Uint64("seed", &o.seed, "first seed");
  flags.Double("epsilon", &o.epsilon, "epsilon-greedy rate");
  flags.Double("alpha", &o.alpha, "LinUCB width");
  flags.Double("ridge_lambda", &o.ridge_lambda, "prior precision of every arm's posterior");
  flags.String("observe", &observation,
               "every_task (each decision yields every task's reward) or served_task");
  flags.Int("cold_tasks", &o.cold_tasks, "the last N tasks join late");
  flags.Int64("cold_start_round", &o.cold_start_round, "the round the cold tasks join");
  flags.Int("fresh_contexts", &o.fresh_contexts, "contexts per task scoring the final policies");
  flags.String("strategies", &strategies, "strategies to run, in order");
  flags.String("data_sharing", &data_sharing, "off, on, or off,on");
  flags.Int("threads", &o.threads, "seeds in parallel (same results as 1)");
  flags.Bool("json", &o.json, "print one JSON object");
  flags.String("plot", &o.plot_path, "also write an SVG of the mean regret curves here");
  int exit_code = cli::kExitOk;
  if (!cli::ParseCommandLine(flags, args, nullptr, &exit_code)) return exit_code;
  if (reward == "logistic") {
    o.env = EnvironmentKind::kLogisticBernoulli;
  } else if (reward == "linear") {
    o.env = EnvironmentKind::kLinearGaussian;
  } else {
    return cli::PrintUsageError(absl::StrCat("--reward must be logistic or linear, got ", reward),
                                flags);
  }
  if (task_set == "diverse") {
    o.task_set = replay::TaskSet::kDiverse;
  } else if (task_set == "similar") {
    o.task_set = replay::TaskSet::kSimilar;
  } else {
    return cli::PrintUsageError(
        absl::StrCat("--task_set must be diverse or similar, got ", task_set), flags);
  }
  if (flags.IsSet("similarity") && o.task_set != replay::TaskSet::kSimilar) {
    return cli::PrintUsageError("--similarity needs --task_set=similar", flags);
  }
  if (observation == "every_task") {
    o.observation = RewardObservation::kEveryTask;
  } else if (observation == "served_task") {
    o.observation = RewardObservation::kServedTaskOnly;
  } else {
    return cli::PrintUsageError(
        absl::StrCat("--observe must be every_task or served_task, got ", observation), flags);
  }
  o.strategies = cli::SplitList(strategies);
  if (!ParseBoolList(data_sharing, &o.data_sharing)) {
    return cli::PrintUsageError(
        absl::StrCat("--data_sharing must list off and/or on, got ", data_sharing), flags);
  }
  if (flags.IsSet("plot") && o.plot_path.empty()) {
    return cli::PrintUsageError("--plot needs a file name", flags);
  }
  if (absl::Status s = replay::ValidateMultitaskSimulateOptions(o); !s.ok()) {
    return cli::PrintUsageError(std::string(s.message()), flags);
  }
  if (absl::Status s = replay::RunMultitaskSimulation(o, std::cout); !s.ok()) {
    return cli::PrintError(s);
  }
  return cli::kExitOk;
}

}  // namespace

int RunSimulateCommand(absl::Span<const std::string> args) {
  // --data switches to the multiclass (bake-off) protocol, which has its own flags.
  for (const std::string& a : args) {
    if (a == "--data" || a.rfind("--data=", 0) == 0) return RunMulticlass(args);
  }
  // --env=multitask: the task-group study, with its own flags.
  for (size_t i = 0; i < args.size(); ++i) {
    if (args[i] == "--env=multitask" ||
        (args[i] == "--env" && i + 1 < args.size() && args[i + 1] == "multitask")) {
      return RunMultitask(args);
    }
  }
  SimulateOptions o;
  std::string env = "linear";
  std::string policies;
  for (PolicyKind kind : o.policies) {
    absl::StrAppend(&policies, policies.empty() ? "" : ",", Sv(PolicyKindName(kind)));
  }
  cli::FlagSet flags(
      "banditctl simulate [flags]\n"
      "       banditctl simulate --data=FILE.csv ...   (multiclass bake-off; --data --help)\n"
      "       banditctl simulate --env=multitask ...   (task groups; --env=multitask --help)");
  flags.String("env", &env,
               "environment: linear (Gaussian rewards), logistic (0/1 clicks), or multitask "
               "(task groups; --env=multitask --help)");
  flags.Int("arms", &o.arms, "number of arms");
  flags.Int("dim", &o.dim, "context dimension");
  flags.Int64("rounds", &o.rounds, "rounds per policy");
  flags.Uint64("seed", &o.seed, "run seed (the environment uses seed + 1)");
  flags.Int("checkpoints", &o.checkpoints, "regret columns");
  flags.String("plot", &o.plot_path, "also write an SVG of cumulative regret here");
  flags.String("policies", &policies, "policies to run, in order");
  int exit_code = cli::kExitOk;
  if (!cli::ParseCommandLine(flags, args, nullptr, &exit_code)) return exit_code;
  if (env == "linear") {
    o.env = EnvironmentKind::kLinearGaussian;
  } else if (env == "logistic") {
    o.env = EnvironmentKind::kLogisticBernoulli;
  } else {
    return cli::PrintUsageError(absl::StrCat("--env must be linear or logistic, got ", env),
                                flags);
  }
  absl::StatusOr<std::vector<PolicyKind>> kinds = ParsePolicies(policies);
  if (!kinds.ok()) return cli::PrintUsageError(std::string(kinds.status().message()), flags);
  o.policies = *std::move(kinds);
  if (flags.IsSet("plot") && o.plot_path.empty()) {
    return cli::PrintUsageError("--plot needs a file name", flags);
  }
  if (absl::Status s = replay::ValidateSimulateOptions(o); !s.ok()) {
    return cli::PrintUsageError(std::string(s.message()), flags);
  }
  if (absl::Status s = replay::RunSimulation(o, std::cout); !s.ok()) return cli::PrintError(s);
  return cli::kExitOk;
}

}  // namespace bandit::client
