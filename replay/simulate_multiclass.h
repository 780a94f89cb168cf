// `banditctl simulate --data FILE.csv`: the supervised-to-bandit conversion of the contextual
// bandit bake-off (Bietti, Agarwal, Langford, JMLR 2021) on a multiclass CSV.
//
// Protocol: one pass over the rows in file order. Row t is the context, every class is an arm,
// the policy picks an arm, the reward is 1 when it equals the row's label and 0 otherwise, and
// only the picked arm's posterior learns (bandit feedback). The figure of merit is progressive
// accuracy: the mean reward over the pass, i.e. accuracy of predictions each made before the
// row's label was seen.
//
// CSV: one header line, then "label,f1,...,fd" per row; labels are integers 0..K-1 (K = the
// largest label + 1). x = [1 | features], each feature optionally z-scored with the file's own
// mean and sd (--standardize; a constant column becomes 0) or divided by --scale. z-scoring
// with whole-file statistics peeks at the data's scale, not at labels; MABWiser's published
// bake-off numbers use the same StandardScaler preprocessing.
//
// Threading: pure functions; called from banditctl's main thread.
#ifndef CLIENT_SIMULATE_MULTICLASS_H_
#define CLIENT_SIMULATE_MULTICLASS_H_

#include <Eigen/Core>
#include <cstdint>
#include <ostream>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "bandit/policy.h"

namespace bandit::client {

struct MulticlassData {
  Eigen::MatrixXd features;  // d x n, column t is row t's features (no bias)
  std::vector<int> labels;   // n labels in [0, classes)
  int classes = 0;
  std::vector<std::string> feature_names;
};

// Reads the CSV. InvalidArgument "file:line: what" for a malformed row (wrong column count,
// not a number, negative or non-integer label), NotFound when the file cannot be opened.
absl::StatusOr<MulticlassData> ReadMulticlassCsv(const std::string& path);

struct MulticlassOptions {
  std::string data;          // --data, the CSV
  bool standardize = false;  // --standardize: z-score each feature with the file's mean / sd
  double scale = 1.0;        // --scale: divide every feature by this (> 0); after standardize
  double alpha = 1.0;        // --alpha: LinUCB width (greedy is alpha 0)
  double ts_scale = 0.25;    // --ts_scale: LinTS v
  double ridge_lambda = 1.0;      // --lambda: ridge prior precision of every arm's posterior
  double epsilon = 0.1;      // --epsilon: epsilon-greedy rate; decaying: initial value 1
  double decay = 100.0;      // --decay: decaying epsilon half-life in rounds
  double temperature = 0.1;  // --temperature: softmax
  double ucb_c = 1.0;        // --ucb_c: UCB1
  uint64_t seed = 7;         // --seed: decision streams Rng(seed, round)
  int checkpoints = 4;       // --checkpoints: accuracy columns over the pass
  // --policies: names of PolicyKindName() plus "greedy" (LinUCB with alpha 0).
  std::vector<std::string> policies = {"linucb", "linear_ts", "epsilon_greedy", "decaying_epsilon",
                                       "ucb1",   "beta_ts",   "softmax",        "greedy"};
};

absl::StatusOr<MulticlassOptions> ParseMulticlassFlags(absl::Span<const std::string> args);

struct MulticlassResult {
  std::string policy;              // table label
  std::vector<int64_t> rounds_at;  // checkpoint rounds
  std::vector<double> accuracy;    // progressive accuracy after rounds_at[i] rounds
  double final_accuracy = 0.0;
};

// The policy config of `name` under `options` (InvalidArgument for an unknown name).
absl::StatusOr<PolicyConfig> MulticlassPolicyConfig(const std::string& name,
                                                    const MulticlassOptions& options);

// One pass of one policy over `data` (already preprocessed: features as the policy sees them,
// without the bias). Deterministic for a given seed.
MulticlassResult RunMulticlassPass(const MulticlassData& data, const PolicyConfig& config,
                                   const std::string& label, const MulticlassOptions& options);

// Standardize / scale in place, as the options say.
void PreprocessMulticlass(const MulticlassOptions& options, MulticlassData* data);

// Reads, preprocesses, runs every policy and writes the table.
absl::Status RunMulticlass(const MulticlassOptions& options, std::ostream& out);

// `banditctl simulate --data ...`: exit code 0, 1 (file error), 2 (usage).
int RunMulticlassCommand(absl::Span<const std::string> args);

}  // namespace bandit::client

#endif  // CLIENT_SIMULATE_MULTICLASS_H_
