#include "replay/simulate.h"

#include <algorithm>
#include <cstdio>
#include <fstream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "bandit/absl_compat.h"
#include "replay/svg_plot.h"

namespace bandit::replay {
namespace {

// Linear-Gaussian reward noise of the demo environment; the policies' scale v matches it.
constexpr double kNoiseSd = 0.5;

}  // namespace

absl::Status ValidateSimulateOptions(const SimulateOptions& o) {
  if (o.arms < 1) return absl::InvalidArgumentError("arms must be >= 1");
  if (o.dim < 1 || o.dim > 4096) return absl::InvalidArgumentError("dim must be in [1, 4096]");
  if (o.rounds < 1) return absl::InvalidArgumentError("rounds must be >= 1");
  if (o.checkpoints < 1 || o.checkpoints > 20) {
    return absl::InvalidArgumentError("checkpoints must be in [1, 20]");
  }
  if (o.policies.empty()) return absl::InvalidArgumentError("policies: empty list");
  return absl::OkStatus();
}

// The scale v of the reward noise is 0.5 in both environments (the linear noise sd; for 0/1
// clicks at rates of ~0.2 the Bernoulli sd is ~0.4). Policies read the unscaled posterior sd, so
// widths are in units of v:
//   linucb alpha = 1 (2 v, two predictive sds), linear_ts ts_scale = v (sample the posterior),
//   epsilon_greedy 0.1 (the textbook fixed rate), decaying_epsilon from 1 halving after 200
//   rounds, ucb1 c = 1 (rewards of order-one range), softmax temperature 0.1 (0.2 v: near
//   greedy once means separate).
PolicyConfig DemoPolicyConfig(PolicyKind kind, EnvironmentKind env) {
  (void)env;  // one set serves both: the scales above hold in either environment
  PolicyConfig c;
  c.kind = kind;
  c.alpha = 1.0;
  c.ts_scale = kNoiseSd;
  c.epsilon = kind == PolicyKind::kDecayingEpsilon ? 1.0 : 0.1;
  c.decay = 200.0;
  c.ucb_c = 1.0;
  c.temperature = 0.1;
  return c;
}

absl::Status RunSimulation(const SimulateOptions& options, std::ostream& out) {
  if (absl::Status s = ValidateSimulateOptions(options); !s.ok()) return s;
  EnvironmentOptions eopts;
  eopts.kind = options.env;
  eopts.arms = options.arms;
  eopts.dim = options.dim;
  eopts.noise_sd = kNoiseSd;
  eopts.seed = options.seed + 1;
  const Environment env(eopts);

  SimulationOptions sopts;
  sopts.rounds = options.rounds;
  sopts.seed = options.seed;
  sopts.checkpoints = options.checkpoints;
  // A plot needs a finer curve: a multiple of the table's checkpoints, so that every table
  // column is one of its points (n * c * m / (C * m) = n * c / C), or every round when rounds
  // are fewer.
  if (!options.plot_path.empty()) {
    const int64_t fine = options.checkpoints * std::max(1, 400 / options.checkpoints);
    sopts.checkpoints = static_cast<int>(std::min<int64_t>(fine, options.rounds));
  }
  std::vector<int64_t> table_at;
  for (int c = 0; c < options.checkpoints; ++c) {
    table_at.push_back(options.rounds * (c + 1) / options.checkpoints);
  }
  std::vector<PlotSeries> curves;
  // Linear: lambda = v^2 makes the posteriors' prior N(0, (v^2 / lambda) I) the environment's
  // N(0, I). Logistic: click-rate weights are small (sd ~ 0.1-0.2 per unit of logit), so a
  // stronger ridge (prior sd v / sqrt(lambda) = 0.5) suits them.
  sopts.posterior.ridge_lambda = options.env == EnvironmentKind::kLinearGaussian ? kNoiseSd * kNoiseSd
                                                                           : 1.0;
  sopts.regret.seed = options.seed;

  out << absl::StrFormat("%s environment: %d arms, %d features, %d rounds, seed %d\n",
                         options.env == EnvironmentKind::kLinearGaussian ? "linear-Gaussian"
                                                                          : "logistic-Bernoulli",
                         options.arms, options.dim, options.rounds, options.seed);
  out << "true = cumulative expected regret (known parameters); estimated = the service's\n"
         "estimator (re-scored reservoir of decisions), with its 95% interval.\n\n";

  bool header_done = false;
  for (PolicyKind kind : options.policies) {
    const PolicyConfig config = DemoPolicyConfig(kind, options.env);
    if (absl::Status s = ValidatePolicyConfig(config); !s.ok()) return s;
    const SimulationResult r = Simulate(env, config, sopts);
    if (!header_done) {
      out << absl::StrFormat("%-17s", "policy");
      for (int64_t at : table_at) {
        out << absl::StrFormat(" %10s", absl::StrCat("true@", at));
      }
      out << absl::StrFormat(" %10s %-21s %11s\n", "estimated", "  95% interval", "mean reward");
      header_done = true;
    }
    out << absl::StrFormat("%-17s", Sv(PolicyKindName(kind)));
    for (int64_t at : table_at) {
      const auto it = std::find(r.rounds_at.begin(), r.rounds_at.end(), at);
      out << absl::StrFormat(" %10.1f", r.true_regret[it - r.rounds_at.begin()]);
    }
    if (!options.plot_path.empty()) {
      PlotSeries curve;
      curve.name = std::string(PolicyKindName(kind));
      curve.x.push_back(0);
      curve.y.push_back(0);
      for (size_t i = 0; i < r.rounds_at.size(); ++i) {
        curve.x.push_back(static_cast<double>(r.rounds_at[i]));
        curve.y.push_back(r.true_regret[i]);
      }
      curves.push_back(std::move(curve));
    }
    out << absl::StrFormat(" %10.1f   [%7.1f, %8.1f] %11.4f\n", r.estimate.cumulative,
                           r.estimate.cumulative_lo, r.estimate.cumulative_hi,
                           r.total_reward / static_cast<double>(options.rounds));
    out.flush();
  }
  if (!options.plot_path.empty()) {
    PlotOptions plot;
    plot.title = absl::StrFormat("Cumulative true regret, %s, %d arms, d = %d, seed %d",
                                 options.env == EnvironmentKind::kLinearGaussian
                                     ? "linear-Gaussian"
                                     : "logistic-Bernoulli",
                                 options.arms, options.dim, options.seed);
    plot.x_label = "round";
    plot.y_label = "cumulative expected regret";
    std::ofstream file(options.plot_path, std::ios::trunc);
    file << LineChartSvg(curves, plot);
    file.close();
    if (!file) return absl::InternalError(absl::StrCat("cannot write ", options.plot_path));
    out << "wrote " << options.plot_path << "\n";
  }
  return absl::OkStatus();
}

}  // namespace bandit::replay
