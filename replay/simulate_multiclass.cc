#include "client/simulate_multiclass.h"

#include <charconv>
#include <cmath>
#include <fstream>
#include <iostream>
#include <string_view>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "bandit/absl_compat.h"
#include "bandit/posterior.h"
#include "bandit/random.h"

namespace bandit::client {
namespace {

constexpr char kUsage[] =
    "usage: banditctl simulate --data=FILE.csv [--standardize] [--scale=1] [--alpha=1]\n"
    "                          [--lambda=1] [--ts_scale=0.25] [--epsilon=0.1] [--decay=100]\n"
    "                          [--temperature=0.1] [--ucb_c=1] [--seed=7] [--checkpoints=4]\n"
    "                          [--policies=linucb,linear_ts,epsilon_greedy,decaying_epsilon,\n"
    "                                      ucb1,beta_ts,softmax,greedy]\n"
    "Bake-off protocol on a multiclass CSV (label first, then features, one header line): one\n"
    "pass in file order, context = the row, arm = a class, reward 1 if arm == label; prints the\n"
    "progressive accuracy (mean reward so far) of each policy. greedy = linucb with alpha 0.\n"
    "Linear policies want comparable feature scales: use --standardize (or --scale). On\n"
    "digits.csv and wine.csv, --standardize --lambda=5 --alpha=0.1 --ts_scale=0.05 (0.02 for\n"
    "wine) gives LinUCB 0.87 / 0.96 and LinTS 0.86 / 0.95 (seed 7).\n";

// Salt of the decision streams, so they differ from any other use of the seed.
constexpr uint64_t kDecisionSalt = 0x6d756c7469636c61ULL;  // "multicla"

void SplitComma(std::string_view line, std::vector<std::string_view>* out) {
  out->clear();
  size_t start = 0;
  while (true) {
    const size_t comma = line.find(',', start);
    out->push_back(line.substr(start, comma == std::string_view::npos ? comma : comma - start));
    if (comma == std::string_view::npos) break;
    start = comma + 1;
  }
}

bool ParseDouble(std::string_view s, double* v) {
  while (!s.empty() && (s.front() == ' ')) s.remove_prefix(1);
  while (!s.empty() && (s.back() == ' ' || s.back() == '\r')) s.remove_suffix(1);
  const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), *v);
  return ec == std::errc() && end == s.data() + s.size() && std::isfinite(*v);
}

template <typename T>
absl::Status ParseNumber(std::string_view name, std::string_view text, T* out) {
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), *out);
  if (ec != std::errc() || end != text.data() + text.size()) {
    return absl::InvalidArgumentError(absl::StrCat("--", Sv(name), ": not a number: ", Sv(text)));
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<MulticlassData> ReadMulticlassCsv(const std::string& path) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat("cannot open ", path));
  std::string line;
  if (!std::getline(in, line)) return absl::InvalidArgumentError(absl::StrCat(path, ":1: empty"));
  std::vector<std::string_view> fields;
  SplitComma(line, &fields);
  if (fields.size() < 2) {
    return absl::InvalidArgumentError(
        absl::StrCat(path, ":1: need a label column and at least one feature"));
  }
  MulticlassData data;
  const int d = static_cast<int>(fields.size()) - 1;
  for (int j = 1; j <= d; ++j) data.feature_names.emplace_back(fields[j]);
  std::vector<double> values;
  int64_t line_no = 1;
  while (std::getline(in, line)) {
    ++line_no;
    if (line.empty() || line == "\r") continue;
    SplitComma(line, &fields);
    if (static_cast<int>(fields.size()) != d + 1) {
      return absl::InvalidArgumentError(absl::StrCat(path, ":", line_no, ": ", fields.size(),
                                                     " columns, the header has ", d + 1));
    }
    double label;
    if (!ParseDouble(fields[0], &label) || label < 0 || label != std::floor(label) || label > 1e6) {
      return absl::InvalidArgumentError(absl::StrCat(
          path, ":", line_no, ": label must be an integer >= 0, got \"", Sv(fields[0]), "\""));
    }
    data.labels.push_back(static_cast<int>(label));
    data.classes = std::max(data.classes, static_cast<int>(label) + 1);
    for (int j = 1; j <= d; ++j) {
      double v;
      if (!ParseDouble(fields[j], &v)) {
        return absl::InvalidArgumentError(absl::StrCat(
            path, ":", line_no, ": column ", j + 1, " is not a number: \"", Sv(fields[j]), "\""));
      }
      values.push_back(v);
    }
  }
  if (data.labels.empty()) return absl::InvalidArgumentError(absl::StrCat(path, ": no rows"));
  data.features = Eigen::Map<const Eigen::MatrixXd>(values.data(), d,
                                                    static_cast<Eigen::Index>(data.labels.size()));
  return data;
}

void PreprocessMulticlass(const MulticlassOptions& options, MulticlassData* data) {
  Eigen::MatrixXd& f = data->features;
  if (options.standardize && f.cols() > 0) {
    for (Eigen::Index j = 0; j < f.rows(); ++j) {
      const double mean = f.row(j).mean();
      // Population sd (ddof 0), as sklearn's StandardScaler.
      const double sd = std::sqrt((f.row(j).array() - mean).square().mean());
      if (sd > 0) {
        f.row(j) = (f.row(j).array() - mean) / sd;
      } else {
        f.row(j).setZero();
      }
    }
  }
  if (options.scale != 1.0) f /= options.scale;
}

absl::StatusOr<MulticlassOptions> ParseMulticlassFlags(absl::Span<const std::string> args) {
  MulticlassOptions o;
  for (size_t i = 0; i < args.size(); ++i) {
    std::string_view arg = args[i];
    if (arg.substr(0, 2) != "--") {
      return absl::InvalidArgumentError(absl::StrCat("unexpected argument: ", Sv(arg)));
    }
    arg.remove_prefix(2);
    if (arg == "standardize") {
      o.standardize = true;
      continue;
    }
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
    auto positive = [&](double v) {
      if (s.ok() && !(v > 0))
        s = absl::InvalidArgumentError(absl::StrCat("--", Sv(name), " must be > 0"));
    };
    if (name == "data") {
      o.data = std::string(value);
    } else if (name == "standardize") {
      if (value == "true")
        o.standardize = true;
      else if (value == "false")
        o.standardize = false;
      else
        s = absl::InvalidArgumentError("--standardize=true|false");
    } else if (name == "scale") {
      s = ParseNumber(name, value, &o.scale);
      positive(o.scale);
    } else if (name == "alpha") {
      s = ParseNumber(name, value, &o.alpha);
      if (s.ok() && o.alpha < 0) s = absl::InvalidArgumentError("--alpha must be >= 0");
    } else if (name == "ts_scale") {
      s = ParseNumber(name, value, &o.ts_scale);
      positive(o.ts_scale);
    } else if (name == "lambda") {
      s = ParseNumber(name, value, &o.ridge_lambda);
      positive(o.ridge_lambda);
    } else if (name == "epsilon") {
      s = ParseNumber(name, value, &o.epsilon);
      if (s.ok() && (o.epsilon < 0 || o.epsilon > 1))
        s = absl::InvalidArgumentError("--epsilon must be in [0, 1]");
    } else if (name == "decay") {
      s = ParseNumber(name, value, &o.decay);
      positive(o.decay);
    } else if (name == "temperature") {
      s = ParseNumber(name, value, &o.temperature);
      positive(o.temperature);
    } else if (name == "ucb_c") {
      s = ParseNumber(name, value, &o.ucb_c);
      if (s.ok() && o.ucb_c < 0) s = absl::InvalidArgumentError("--ucb_c must be >= 0");
    } else if (name == "seed") {
      s = ParseNumber(name, value, &o.seed);
    } else if (name == "checkpoints") {
      s = ParseNumber(name, value, &o.checkpoints);
      if (s.ok() && (o.checkpoints < 1 || o.checkpoints > 20))
        s = absl::InvalidArgumentError("--checkpoints must be in [1, 20]");
    } else if (name == "policies") {
      o.policies.clear();
      std::string_view rest = value;
      while (!rest.empty()) {
        const size_t comma = rest.find(',');
        o.policies.emplace_back(rest.substr(0, comma));
        if (comma == std::string_view::npos) break;
        rest.remove_prefix(comma + 1);
      }
      if (o.policies.empty()) s = absl::InvalidArgumentError("--policies: empty list");
    } else {
      s = absl::InvalidArgumentError(absl::StrCat("unknown flag --", Sv(name)));
    }
    if (!s.ok()) return s;
  }
  if (o.data.empty()) return absl::InvalidArgumentError("--data is required");
  for (const std::string& p : o.policies) {
    if (auto c = MulticlassPolicyConfig(p, o); !c.ok()) return c.status();
  }
  return o;
}

absl::StatusOr<PolicyConfig> MulticlassPolicyConfig(const std::string& name,
                                                    const MulticlassOptions& o) {
  PolicyConfig c;
  if (name == "greedy") {
    c.kind = PolicyKind::kLinUcb;
    c.alpha = 0.0;
    return c;
  }
  absl::StatusOr<PolicyKind> kind = ParsePolicyKind(name);
  if (!kind.ok()) return kind.status();
  c.kind = *kind;
  c.alpha = o.alpha;
  c.ts_scale = o.ts_scale;
  // Decaying epsilon starts fully exploring and halves every `decay` rounds.
  c.epsilon = c.kind == PolicyKind::kDecayingEpsilon ? 1.0 : o.epsilon;
  c.decay = o.decay;
  c.ucb_c = o.ucb_c;
  c.temperature = o.temperature;
  if (auto s = ValidatePolicyConfig(c); !s.ok()) return s;
  return c;
}

MulticlassResult RunMulticlassPass(const MulticlassData& data, const PolicyConfig& config,
                                   const std::string& label, const MulticlassOptions& options) {
  const int k = data.classes;
  const int d = static_cast<int>(data.features.rows()) + 1;  // bias first
  const int64_t n = static_cast<int64_t>(data.labels.size());
  const std::unique_ptr<Policy> policy = MakePolicy(config);
  PosteriorOptions po;
  po.ridge_lambda = options.ridge_lambda;
  std::vector<Posterior> posteriors(k, Posterior(d, po));
  std::vector<const Posterior*> ptrs(k);
  for (int a = 0; a < k; ++a) ptrs[a] = &posteriors[a];

  MulticlassResult r;
  r.policy = label;
  const int checkpoints = static_cast<int>(std::clamp<int64_t>(options.checkpoints, 1, n));
  for (int c = 0; c < checkpoints; ++c) r.rounds_at.push_back(n * (c + 1) / checkpoints);
  Eigen::MatrixXd x(d, 1);
  Decision decision;
  double correct = 0;
  size_t next = 0;
  const uint64_t seed = options.seed ^ kDecisionSalt;
  for (int64_t t = 0; t < n; ++t) {
    x(0, 0) = 1.0;
    x.col(0).tail(d - 1) = data.features.col(t);
    const Candidates candidates{x, ptrs, t};
    // One stream per round, as the server keys decisions by event id: runs are reproducible
    // and policies see the same per-round randomness source regardless of their history.
    Rng rng(seed, std::to_string(t));
    policy->Choose(candidates, rng, &decision);
    const double reward = decision.chosen == data.labels[t] ? 1.0 : 0.0;
    posteriors[decision.chosen].Update(x.col(0), reward, 1.0, static_cast<double>(t));
    correct += reward;
    while (next < r.rounds_at.size() && r.rounds_at[next] == t + 1) {
      r.accuracy.push_back(correct / static_cast<double>(t + 1));
      ++next;
    }
  }
  r.final_accuracy = n > 0 ? correct / static_cast<double>(n) : 0.0;
  return r;
}

absl::Status RunMulticlass(const MulticlassOptions& options, std::ostream& out) {
  absl::StatusOr<MulticlassData> data = ReadMulticlassCsv(options.data);
  if (!data.ok()) return data.status();
  PreprocessMulticlass(options, &*data);
  out << absl::StrFormat(
      "%s: %d rows, %d features, %d classes; %s%s; lambda %g, alpha %g, ts_scale %g\n",
      options.data, data->labels.size(), data->features.rows(), data->classes,
      options.standardize ? "standardized" : "raw features",
      options.scale != 1.0 ? absl::StrCat(", scaled by 1/", options.scale) : "", options.ridge_lambda,
      options.alpha, options.ts_scale);
  out << "progressive accuracy (mean reward of one pass in file order, bandit feedback)\n\n";
  bool header = false;
  for (const std::string& name : options.policies) {
    absl::StatusOr<PolicyConfig> config = MulticlassPolicyConfig(name, options);
    if (!config.ok()) return config.status();
    const MulticlassResult r = RunMulticlassPass(*data, *config, name, options);
    if (!header) {
      out << absl::StrFormat("%-17s", "policy");
      for (int64_t at : r.rounds_at) out << absl::StrFormat(" %9s", absl::StrCat("acc@", at));
      out << "\n";
      header = true;
    }
    out << absl::StrFormat("%-17s", name);
    for (double a : r.accuracy) out << absl::StrFormat(" %9.4f", a);
    out << "\n";
    out.flush();
  }
  return absl::OkStatus();
}

int RunMulticlassCommand(absl::Span<const std::string> args) {
  for (const std::string& a : args) {
    if (a == "--help" || a == "-h") {
      std::cout << kUsage;
      return 0;
    }
  }
  absl::StatusOr<MulticlassOptions> options = ParseMulticlassFlags(args);
  if (!options.ok()) {
    std::cerr << "banditctl simulate: " << options.status().message() << "\n" << kUsage;
    return 2;
  }
  if (absl::Status s = RunMulticlass(*options, std::cout); !s.ok()) {
    std::cerr << "banditctl simulate: " << s.message() << "\n";
    return 1;
  }
  return 0;
}

}  // namespace bandit::client
