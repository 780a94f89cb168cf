#include "client/simulate.h"

#include <algorithm>
#include <charconv>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <string_view>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "bandit/absl_compat.h"
#include "client/simulate_multiclass.h"
#include "client/svg_plot.h"

namespace bandit::client {
namespace {

constexpr char kUsage[] =
    "usage: banditctl simulate [--env=linear|logistic] [--arms=10] [--dim=16] [--rounds=20000]\n"
    "                          [--seed=7] [--checkpoints=4] [--plot=regret.svg]\n"
    "                          [--policies=linucb,linear_ts,epsilon_greedy,decaying_epsilon,"
    "ucb1,beta_ts,softmax]\n"
    "       banditctl simulate --data=FILE.csv ...   (multiclass bake-off; --data --help)\n";

// Linear-Gaussian reward noise of the demo environment; the policies' scale v matches it.
constexpr double kNoiseSd = 0.5;

template <typename T>
absl::Status ParseNumber(std::string_view name, std::string_view text, T* out) {
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), *out);
  if (ec != std::errc() || end != text.data() + text.size()) {
    return absl::InvalidArgumentError(absl::StrCat("--", Sv(name), ": not a number: ", Sv(text)));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::vector<PolicyKind>> ParsePolicies(std::string_view text) {
  std::vector<PolicyKind> out;
  while (!text.empty()) {
    const size_t comma = text.find(',');
    const std::string_view name = text.substr(0, comma);
    absl::StatusOr<PolicyKind> kind = ParsePolicyKind(name);
    if (!kind.ok()) return kind.status();
    out.push_back(*kind);
    if (comma == std::string_view::npos) break;
    text.remove_prefix(comma + 1);
  }
  if (out.empty()) return absl::InvalidArgumentError("--policies: empty list");
  return out;
}

}  // namespace

absl::StatusOr<SimulateOptions> ParseSimulateFlags(absl::Span<const std::string> args) {
  SimulateOptions o;
  for (size_t i = 0; i < args.size(); ++i) {
    std::string_view arg = args[i];
    if (arg.substr(0, 2) != "--") {
      return absl::InvalidArgumentError(absl::StrCat("unexpected argument: ", Sv(arg)));
    }
    arg.remove_prefix(2);
    std::string_view name = arg, value;
    if (const size_t eq = arg.find('='); eq != std::string_view::npos) {
      name = arg.substr(0, eq);
      value = arg.substr(eq + 1);
    } else if (i + 1 < args.size()) {
      value = args[++i];
    } else {
      return absl::InvalidArgumentError(absl::StrCat("--", Sv(name), " needs a value"));
    }
    absl::Status s;
    if (name == "env") {
      if (value == "linear") {
        o.env = EnvironmentKind::kLinearGaussian;
      } else if (value == "logistic") {
        o.env = EnvironmentKind::kLogisticBernoulli;
      } else {
        s = absl::InvalidArgumentError(
            absl::StrCat("--env must be linear or logistic, got ", Sv(value)));
      }
    } else if (name == "arms") {
      s = ParseNumber(name, value, &o.arms);
      if (s.ok() && o.arms < 1) s = absl::InvalidArgumentError("--arms must be >= 1");
    } else if (name == "dim") {
      s = ParseNumber(name, value, &o.dim);
      if (s.ok() && (o.dim < 1 || o.dim > 4096)) {
        s = absl::InvalidArgumentError("--dim must be in [1, 4096]");
      }
    } else if (name == "rounds") {
      s = ParseNumber(name, value, &o.rounds);
      if (s.ok() && o.rounds < 1) s = absl::InvalidArgumentError("--rounds must be >= 1");
    } else if (name == "seed") {
      s = ParseNumber(name, value, &o.seed);
    } else if (name == "checkpoints") {
      s = ParseNumber(name, value, &o.checkpoints);
      if (s.ok() && (o.checkpoints < 1 || o.checkpoints > 20)) {
        s = absl::InvalidArgumentError("--checkpoints must be in [1, 20]");
      }
    } else if (name == "plot") {
      o.plot_path = std::string(value);
      if (o.plot_path.empty()) s = absl::InvalidArgumentError("--plot needs a file name");
    } else if (name == "policies") {
      absl::StatusOr<std::vector<PolicyKind>> p = ParsePolicies(value);
      if (p.ok()) {
        o.policies = *std::move(p);
      } else {
        s = p.status();
      }
    } else {
      s = absl::InvalidArgumentError(absl::StrCat("unknown flag --", Sv(name)));
    }
    if (!s.ok()) return s;
  }
  return o;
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

int RunSimulateCommand(absl::Span<const std::string> args) {
  // --data switches to the multiclass (bake-off) protocol, which has its own flags.
  for (const std::string& a : args) {
    if (a == "--data" || a.rfind("--data=", 0) == 0) return RunMulticlassCommand(args);
  }
  for (const std::string& a : args) {
    if (a == "--help" || a == "-h") {
      std::cout << kUsage;
      return 0;
    }
  }
  absl::StatusOr<SimulateOptions> options = ParseSimulateFlags(args);
  if (!options.ok()) {
    std::cerr << "banditctl simulate: " << options.status().message() << "\n" << kUsage;
    return 2;
  }
  if (absl::Status s = RunSimulation(*options, std::cout); !s.ok()) {
    std::cerr << "banditctl simulate: " << s.message() << "\n";
    return 1;
  }
  return 0;
}

}  // namespace bandit::client
