// banditctl simulate: the synthetic-environment regret table, or with --data the multiclass
// bake-off. Flags are parsed here and copied into the replay/ library's options.
#include <iostream>
#include <string_view>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "bandit/absl_compat.h"
#include "client/flags.h"
#include "client/offline_commands.h"
#include "client/output.h"
#include "replay/simulate.h"
#include "replay/simulate_multiclass.h"

namespace bandit::client {
namespace {

using replay::MulticlassOptions;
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

}  // namespace

int RunSimulateCommand(absl::Span<const std::string> args) {
  // --data switches to the multiclass (bake-off) protocol, which has its own flags.
  for (const std::string& a : args) {
    if (a == "--data" || a.rfind("--data=", 0) == 0) return RunMulticlass(args);
  }
  SimulateOptions o;
  std::string env = "linear";
  std::string policies;
  for (PolicyKind kind : o.policies) {
    absl::StrAppend(&policies, policies.empty() ? "" : ",", Sv(PolicyKindName(kind)));
  }
  cli::FlagSet flags(
      "banditctl simulate [flags]\n"
      "       banditctl simulate --data=FILE.csv ...   (multiclass bake-off; --data --help)");
  flags.String("env", &env, "environment: linear (Gaussian rewards) or logistic (0/1 clicks)");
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
