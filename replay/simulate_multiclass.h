// The simulation behind `banditctl simulate --data FILE.csv` (flags in client/cmd_simulate.cc):
// the supervised-to-bandit conversion of the contextual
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
// Threading: pure functions.
#ifndef REPLAY_SIMULATE_MULTICLASS_H_
#define REPLAY_SIMULATE_MULTICLASS_H_

#include <Eigen/Core>
#include <cstdint>
#include <ostream>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "bandit/policy.h"

namespace bandit::replay {

struct MulticlassData {
  Eigen::MatrixXd features;  // d x n, column t is row t's features (no bias)
  std::vector<int> labels;   // n labels in [0, classes)
  int classes = 0;
  std::vector<std::string> feature_names;
};

// Reads the CSV. InvalidArgument "file:line: what" for a malformed row (wrong column count,
// not a number, negative or non-integer label), NotFound when the file cannot be opened.
absl::StatusOr<MulticlassData> ReadMulticlassCsv(const std::string& path);

// Each field is the banditctl flag of the same name.
struct MulticlassOptions {
  std::string data;             // the CSV; required
  bool standardize = false;     // z-score each feature with the file's mean / sd
  double scale = 1.0;           // divide every feature by this (> 0); after standardize
  double alpha = 1.0;           // LinUCB width (>= 0; greedy is alpha 0)
  double ts_scale = 0.25;       // LinTS v (> 0)
  double ridge_lambda = 1.0;    // ridge prior precision of every arm's posterior (> 0)
  double epsilon = 0.1;         // epsilon-greedy rate in [0, 1]; decaying: initial value 1
  double epsilon_decay = 100.0; // decaying epsilon half-life in rounds (> 0)
  double temperature = 0.1;     // softmax (> 0)
  double ucb_c = 1.0;           // UCB1 (>= 0)
  uint64_t seed = 7;            // decision streams Rng(seed, round)
  int checkpoints = 4;          // accuracy columns over the pass, in [1, 20]
  // Names of PolicyKindName() plus "greedy" (LinUCB with alpha 0); not empty.
  std::vector<std::string> policies = {"linucb", "linear_ts", "epsilon_greedy", "decaying_epsilon",
                                       "ucb1",   "beta_ts",   "softmax",        "greedy"};
};

// InvalidArgument naming the first option out of its range above, or an unknown policy name.
absl::Status ValidateMulticlassOptions(const MulticlassOptions& options);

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

// Validates, reads, preprocesses, runs every policy and writes the table. InvalidArgument for
// invalid options or a malformed CSV, NotFound when it cannot be opened.
absl::Status RunMulticlass(const MulticlassOptions& options, std::ostream& out);

}  // namespace bandit::replay

#endif  // REPLAY_SIMULATE_MULTICLASS_H_
