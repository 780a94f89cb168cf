// `banditctl simulate`: runs several policies on a synthetic environment with known parameters
// (bandit/simulator.h) and prints a regret table, the README's main demo. No server involved.
//
// Called from banditctl's main thread only.
#ifndef CLIENT_SIMULATE_H_
#define CLIENT_SIMULATE_H_

#include <cstdint>
#include <ostream>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "bandit/policy.h"
#include "bandit/simulator.h"

namespace bandit::client {

struct SimulateOptions {
  EnvironmentKind env = EnvironmentKind::kLinearGaussian;  // --env linear|logistic
  int arms = 10;                                           // --arms, >= 1
  int dim = 16;                                            // --dim, >= 1
  int64_t rounds = 20000;                                  // --rounds, >= 1
  uint64_t seed = 7;                                       // --seed: run seed; env seed = seed + 1
  int checkpoints = 4;                                     // --checkpoints, regret columns
  // --plot: also write an SVG of cumulative true regret vs rounds for every policy here
  // (client/svg_plot.h); empty (default): no plot.
  std::string plot_path;
  // --policies: comma-separated PolicyKindName()s, run in this order.
  std::vector<PolicyKind> policies = {PolicyKind::kLinUcb,          PolicyKind::kLinearTs,
                                      PolicyKind::kEpsilonGreedy,   PolicyKind::kDecayingEpsilon,
                                      PolicyKind::kUcb1,            PolicyKind::kBetaTs,
                                      PolicyKind::kSoftmax};
};

// Parses the flags after `simulate` (--name=value or --name value). InvalidArgument on an
// unknown flag or a bad value; the message names it.
absl::StatusOr<SimulateOptions> ParseSimulateFlags(absl::Span<const std::string> args);

// The demo's hyperparameters for `kind` on `env` (documented in simulate.cc).
PolicyConfig DemoPolicyConfig(PolicyKind kind, EnvironmentKind env);

// Runs every policy and writes the table to `out`.
absl::Status RunSimulation(const SimulateOptions& options, std::ostream& out);

// The subcommand: exit code 0 on success, 2 on a usage error (usage printed to stderr).
int RunSimulateCommand(absl::Span<const std::string> args);

}  // namespace bandit::client

#endif  // CLIENT_SIMULATE_H_
