// The simulation behind `banditctl simulate` (flags in client/cmd_simulate.cc): runs several
// policies on a synthetic environment with known parameters (bandit/simulator.h) and prints a
// regret table, the README's main demo. No server involved.
//
// Threading: pure functions (RunSimulation writes only to `out` and the plot file).
#ifndef REPLAY_SIMULATE_H_
#define REPLAY_SIMULATE_H_

#include <cstdint>
#include <ostream>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "bandit/policy.h"
#include "bandit/simulator.h"

namespace bandit::replay {

struct SimulateOptions {
  EnvironmentKind env = EnvironmentKind::kLinearGaussian;  // linear (default) or logistic
  int arms = 10;                                           // >= 1
  int dim = 16;                                            // in [1, 4096]
  int64_t rounds = 20000;                                  // >= 1
  uint64_t seed = 7;                                       // run seed; env seed = seed + 1
  int checkpoints = 4;                                     // regret columns, in [1, 20]
  // Also write an SVG of cumulative true regret vs rounds for every policy here
  // (replay/svg_plot.h); empty (default): no plot.
  std::string plot_path;
  // Run in this order; not empty. Default: all seven.
  std::vector<PolicyKind> policies = {PolicyKind::kLinUcb,          PolicyKind::kLinearTs,
                                      PolicyKind::kEpsilonGreedy,   PolicyKind::kDecayingEpsilon,
                                      PolicyKind::kUcb1,            PolicyKind::kBetaTs,
                                      PolicyKind::kSoftmax};
};

// InvalidArgument naming the first option out of its range above.
absl::Status ValidateSimulateOptions(const SimulateOptions& options);

// The demo's hyperparameters for `kind` on `env` (documented in simulate.cc).
PolicyConfig DemoPolicyConfig(PolicyKind kind, EnvironmentKind env);

// Runs every policy and writes the table to `out`. InvalidArgument for invalid options,
// Internal when the plot cannot be written.
absl::Status RunSimulation(const SimulateOptions& options, std::ostream& out);

}  // namespace bandit::replay

#endif  // REPLAY_SIMULATE_H_
