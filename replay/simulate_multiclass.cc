#include "replay/simulate_multiclass.h"

#include <charconv>
#include <cmath>
#include <fstream>
#include <string_view>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "bandit/absl_compat.h"
#include "bandit/features.h"
#include "bandit/posterior.h"
#include "bandit/random.h"

namespace bandit::replay {
namespace {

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

absl::Status ValidateMulticlassOptions(const MulticlassOptions& o) {
  auto positive = [](const char* name, double v) {
    return v > 0 ? absl::OkStatus()
                 : absl::InvalidArgumentError(absl::StrCat(name, " must be > 0, got ", v));
  };
  if (o.data.empty()) return absl::InvalidArgumentError("data is required");
  for (const auto& [name, v] : {std::pair{"scale", o.scale}, std::pair{"ts_scale", o.ts_scale},
                                std::pair{"ridge_lambda", o.ridge_lambda},
                                std::pair{"epsilon_decay", o.epsilon_decay},
                                std::pair{"temperature", o.temperature}}) {
    if (absl::Status s = positive(name, v); !s.ok()) return s;
  }
  if (!(o.alpha >= 0)) return absl::InvalidArgumentError("alpha must be >= 0");
  if (!(o.ucb_c >= 0)) return absl::InvalidArgumentError("ucb_c must be >= 0");
  if (!(o.epsilon >= 0 && o.epsilon <= 1)) {
    return absl::InvalidArgumentError("epsilon must be in [0, 1]");
  }
  if (o.checkpoints < 1 || o.checkpoints > 20) {
    return absl::InvalidArgumentError("checkpoints must be in [1, 20]");
  }
  if (o.policies.empty()) return absl::InvalidArgumentError("policies: empty list");
  for (const std::string& p : o.policies) {
    if (auto c = MulticlassPolicyConfig(p, o); !c.ok()) return c.status();
  }
  return absl::OkStatus();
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
  c.decay = o.epsilon_decay;
  c.ucb_c = o.ucb_c;
  c.temperature = o.temperature;
  if (auto s = ValidatePolicyConfig(c); !s.ok()) return s;
  return c;
}

MulticlassResult RunMulticlassPass(const MulticlassData& data, const PolicyConfig& config,
                                   const std::string& label, const MulticlassOptions& options) {
  const int k = data.classes;
  const FeatureLayout layout{.bias = true, .context_dim = static_cast<int>(data.features.rows())};
  const int d = layout.dim();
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
  Eigen::MatrixXd x(d, bandit::FeatureColumns(layout, 1));
  Decision decision;
  double correct = 0;
  size_t next = 0;
  const uint64_t seed = options.seed ^ kDecisionSalt;
  for (int64_t t = 0; t < n; ++t) {
    bandit::BuildFeatures(layout, absl::MakeConstSpan(data.features.col(t).data(), layout.context_dim),
                          {}, 1, x);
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
  if (absl::Status s = ValidateMulticlassOptions(options); !s.ok()) return s;
  absl::StatusOr<MulticlassData> data = ReadMulticlassCsv(options.data);
  if (!data.ok()) return data.status();
  PreprocessMulticlass(options, &*data);
  out << absl::StrFormat(
      "%s: %d rows, %d features, %d classes; %s%s; ridge_lambda %g, alpha %g, ts_scale %g\n",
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

}  // namespace bandit::replay
