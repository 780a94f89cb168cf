// Offline replay: one pass over a logged event stream evaluates several target policies at once
// with every off-policy estimator of bandit/off_policy.h.
//
// Targets:
//   "logged"   the logging policy itself, through the logged propensities: w = 1, so every
//              estimator is the observed mean reward (replay keeps every event; DR's model terms
//              cancel). The sanity row of the table.
//   "uniform"  uniform over the event's candidates: pi = 1/K; replay draws a uniform action.
//   policies   a bandit::PolicyConfig each (e.g. a grid of LinUCB alphas), with one ridge
//              Posterior per action id (PosteriorOptions shared by all), on the feature vector
//              x = [1 (bias) | context | arm features (use_arm_features)].
//
// Learning along the log. A policy target learns as it would have online, in log order, and is
// evaluated at event i with what it learned from events before i only, so its per-event terms
// form a martingale difference sequence and the estimators' intervals stay valid (see
// bandit/off_policy.h). Each policy keeps two learners, because the estimators assume different
// counterfactual histories:
//   replay learner  updated only on matched events (its own draw equals the logged action) with
//                   that (action, reward): exactly the history the policy would have had online
//                   when the log is uniform (Li et al. 2011). Feeds the replay estimate.
//   full learner    updated on every logged event with the logged (action, reward), unweighted:
//                   per-action ridge models condition on the action, so learning from another
//                   policy's choices is still consistent. Feeds IPS, clipped IPS, SNIPS and DR
//                   (through Policy::Probabilities), and is what LearnedPosteriors returns
//                   (warm start).
//
// Doubly robust. With doubly_robust the engine makes two passes: the first fits a cross-fitted
// ridge reward model per action (bandit::CrossFitRewardModel, folds by event-index parity), the
// second evaluates with rhat from the other fold. So the reader must support Rewind.
//
// Randomness: each target draws from its own Rng(seed + target index), so results are
// reproducible for a given log and seed.
//
// Threading: a ReplayEngine is used by one thread; the progress callback runs on that thread.
#ifndef REPLAY_REPLAY_H_
#define REPLAY_REPLAY_H_

#include <array>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "absl/container/flat_hash_map.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "bandit/features.h"
#include "bandit/off_policy.h"
#include "bandit/policy.h"
#include "bandit/posterior.h"
#include "replay/logged_event.h"

namespace bandit::replay {

struct ReplayTarget {
  enum class Kind { kLogged, kUniform, kPolicy };
  Kind kind = Kind::kPolicy;
  std::string name;  // table label; empty: derived from the kind / config
  PolicyConfig policy;
};

// Parses "logged", "uniform", or "KIND[:key=value,...]" with KIND a PolicyKindName and keys
// the ModelSpec field names alpha, ts_scale, epsilon, epsilon_decay, ucb_c, temperature,
// exploration_floor, optimistic_value, optimistic_count; e.g.
// "linucb:alpha=0.5,exploration_floor=0.05". The name is the spec.
absl::StatusOr<ReplayTarget> ParseReplayTarget(std::string_view spec);

struct ReplayProgress {
  int pass = 1;                 // 1-based
  int passes = 1;               // 2 with doubly_robust
  int64_t events = 0;           // events read in this pass
  double rows_per_second = 0.0;  // in this pass
  double elapsed_seconds = 0.0;  // since Run started
  double eta_seconds = 0.0;      // estimated time to the end of the last pass
  double fraction = 0.0;         // of the whole run, in [0, 1]
};

struct ReplayOptions {
  // Policies to evaluate. Default none (then only the baselines).
  std::vector<ReplayTarget> targets;
  // Also evaluate "logged" and "uniform" (first in the table). Default true.
  bool include_baselines = true;
  // Per-action prior / forgetting of every policy target. Forgetting uses event timestamps.
  PosteriorOptions posterior;
  bool bias = true;               // constant 1 first in x. Default true.
  bool use_arm_features = false;  // append the reader's per-candidate features. Default false.
  OffPolicyOptions estimators;    // clip M = 100, z = 1.96 by default
  // Cross-fitted direct-method model and DR (two passes over the log). Default true. When false,
  // DR is reported with rhat = 0, i.e. equal to IPS.
  bool doubly_robust = true;
  PosteriorOptions reward_model;  // DM ridge prior; default lambda 1, no forgetting
  uint64_t seed = 1;
  int64_t max_events = 0;         // stop after this many events per pass; 0 = all
  // Called about every progress_interval_seconds (and at the end of each pass). Optional.
  std::function<void(const ReplayProgress&)> progress;
  double progress_interval_seconds = 1.0;
};

struct TargetResult {
  std::string name;
  std::array<OffPolicyEstimate, kNumOffPolicyEstimators> estimates;  // by OffPolicyEstimator
  int64_t replay_updates = 0;  // matched events the replay learner learned from
  const OffPolicyEstimate& estimate(OffPolicyEstimator e) const {
    return estimates[static_cast<int>(e)];
  }
};

struct ReplayResult {
  int64_t events = 0;          // events evaluated
  int passes = 1;
  double seconds = 0.0;        // wall time of the whole run
  double rows_per_second = 0.0;  // evaluation pass
  ReadStats read;              // the reader's counters after the last pass
  std::vector<std::string> arm_ids;  // every action id seen, in order of first appearance
  std::vector<TargetResult> targets;
};

// Aligned text table: one line per (target, estimator in `estimators`) with value, 95% CLT
// interval, std error, ESS, n, matched events (policy targets) and the gamma interval (IPS,
// clipped IPS); then the event counts and the first skipped-row messages.
std::string FormatReplayTable(
    const ReplayResult& result,
    absl::Span<const OffPolicyEstimator> estimators = kAllOffPolicyEstimators);
// The same as a JSON document (estimates keyed by OffPolicyEstimatorName).
std::string FormatReplayJson(
    const ReplayResult& result,
    absl::Span<const OffPolicyEstimator> estimators = kAllOffPolicyEstimators);

class ReplayEngine {
 public:
  // InvalidArgument for invalid policy configs, posterior or estimator options, or dims < 0.
  static absl::StatusOr<std::unique_ptr<ReplayEngine>> Create(const ReplayOptions& options,
                                                              int context_dim,
                                                              int arm_feature_dim);
  ~ReplayEngine();

  // Reads the whole log (twice with doubly_robust). InvalidArgument for a malformed event (the
  // reader's "file:line: ..." or "line N: ..." for a dimension mismatch); may be called once.
  absl::Status Run(LogReader& reader);

  ReplayResult Result() const;

  // The full learner's posteriors of policy target `target` (index into Result().targets), as
  // (arm id, posterior) pairs in arm_ids order: a warm start for the live model.
  // InvalidArgument when target is out of range or a baseline.
  absl::StatusOr<std::vector<std::pair<std::string, Posterior>>> LearnedPosteriors(
      int target) const;

  // The layout of every target's x: bias, the reader's context_dim, and its arm_feature_dim when
  // use_arm_features (else 0).
  const FeatureLayout& layout() const { return layout_; }
  int dim() const { return layout_.dim(); }

 private:
  struct Target;
  ReplayEngine() = default;
  absl::Status Pass(LogReader& reader, int pass, int passes, double start);
  absl::Status MapArms(const LoggedEvent& event);
  // x_ = bandit::BuildFeatures of the event, into the member matrix (no allocation while K stays).
  void BuildFeatures(const LoggedEvent& event);
  int AddArm(const std::string& id);

  ReplayOptions options_;
  // x = [1 | context | arm features]; arm_feature_dim 0 unless options_.use_arm_features.
  FeatureLayout layout_;
  std::vector<std::unique_ptr<Target>> targets_;
  std::unique_ptr<CrossFitRewardModel> dm_;
  absl::flat_hash_map<std::string, int> arm_index_;
  std::vector<std::string> arm_ids_;
  // Per-event scratch, reused.
  const std::vector<std::string>* cached_actions_ = nullptr;
  std::shared_ptr<const std::vector<std::string>> cached_actions_owner_;
  std::vector<int> arms_;                   // candidate k -> arm index
  Eigen::MatrixXd x_;                       // dim x K (or dim x 1)
  std::vector<double> rhat_;
  std::vector<double> probs_;
  std::vector<const Posterior*> ptrs_;
  int64_t events_ = 0;
  int passes_ = 1;
  double seconds_ = 0.0;
  double rows_per_second_ = 0.0;
  ReadStats read_;
  bool ran_ = false;
};

// Convenience: Create with the reader's dimensions, Run, Result.
absl::StatusOr<ReplayResult> Replay(LogReader& reader, const ReplayOptions& options);

}  // namespace bandit::replay

#endif  // REPLAY_REPLAY_H_
