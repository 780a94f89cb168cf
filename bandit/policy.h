// Exploration policies over a set of candidate arms for one context.
//
// A policy sees, for each candidate k, the feature vector x_k (the shared context, optionally with
// the arm's own features appended) and that arm's Posterior. It returns the chosen candidate, the
// ranking with per-arm mean / sd / score, and the probability with which the chosen candidate was
// chosen (its propensity), which off-policy evaluation of the logs needs.
//
// Policies (one file each):
//   kLinUcb          score = mean + alpha * sd                         (Li et al. 2010)
//   kLinearTs        score ~ N(mean, (ts_scale * sd)^2), independently per arm, since each arm has
//                    its own posterior (Agrawal & Goyal 2013); propensity = P(this arm's sample is
//                    the largest), by 1-D numerical integration (gaussian_max.h)
//   kEpsilonGreedy   greedy on the posterior mean, uniform with probability epsilon
//   kDecayingEpsilon as above with epsilon_t = min(1, epsilon * decay / (decay + t)), t = round
//   kUcb1            context-free: empirical mean + ucb_c * sqrt(ln N / n_a), N = sum of n over
//                    candidates; unplayed arms first
//   kBetaTs          context-free Beta-Bernoulli Thompson sampling on (1 + sum r, 1 + n - sum r),
//                    rewards clamped to [0, 1]
//   kSoftmax         P(a) proportional to exp(mean_a / temperature) (Boltzmann)
//
// Every policy: the exploration floor epsilon0 mixes in the uniform distribution, so each
// candidate keeps probability >= epsilon0 / K; reported propensities include it. Optimistic
// initialisation shrinks an arm's mean towards `optimistic_value` with `optimistic_count`
// pseudo-observations: mean' = (n * mean + n0 * v0) / (n + n0), n = the arm's weight_sum().
// Ties in a deterministic argmax are broken uniformly at random and the propensity says so.
//
// Threading: a Policy is immutable after construction; Choose and ProbabilityOf may run
// concurrently on one instance. Candidates must stay valid for the duration of a call.
#ifndef BANDIT_POLICY_H_
#define BANDIT_POLICY_H_

#include <cstdint>
#include <memory>
#include <span>
#include <string_view>
#include <vector>

#include <Eigen/Core>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/posterior.h"
#include "bandit/random.h"

namespace bandit {

enum class PolicyKind {
  kLinUcb = 1,
  kLinearTs = 2,
  kEpsilonGreedy = 3,
  kDecayingEpsilon = 4,
  kUcb1 = 5,
  kBetaTs = 6,
  kSoftmax = 7,
};

// "linucb", "linear_ts", "epsilon_greedy", "decaying_epsilon", "ucb1", "beta_ts", "softmax".
std::string_view PolicyKindName(PolicyKind kind);
// Inverse of PolicyKindName; InvalidArgument for an unknown name.
absl::StatusOr<PolicyKind> ParsePolicyKind(std::string_view name);

struct PolicyConfig {
  PolicyKind kind = PolicyKind::kLinUcb;
  double alpha = 1.0;        // LinUCB width, >= 0
  double ts_scale = 1.0;     // LinTS v, > 0
  double epsilon = 0.1;      // epsilon-greedy, in [0, 1]; decaying: the initial value
  double decay = 100.0;      // decaying epsilon: rounds over which epsilon halves, > 0
  double ucb_c = 2.0;        // UCB1 width c, >= 0 (c = sqrt(2) is Auer et al.'s)
  double temperature = 0.1;  // softmax, > 0
  double exploration_floor = 0.0;  // epsilon0 in [0, 1]
  double optimistic_value = 0.0;   // v0
  double optimistic_count = 0.0;   // n0 >= 0; 0 disables optimistic initialisation
};

// InvalidArgument naming the field (e.g. "alpha must be >= 0, got -1").
absl::Status ValidatePolicyConfig(const PolicyConfig& config);

// The candidate set of one decision.
//   features: dim x K, column k is x_k; or dim x 1, meaning every candidate shares that column.
//   posteriors: K entries, none null, each of dimension `dim`.
// `round` is the number of decisions the model made before this one (decaying epsilon uses it).
struct Candidates {
  Eigen::Ref<const Eigen::MatrixXd> features;
  std::span<const Posterior* const> posteriors;
  int64_t round = 0;

  int size() const { return static_cast<int>(posteriors.size()); }
  auto x(int k) const { return features.col(features.cols() == 1 ? 0 : k); }
};

struct ArmScore {
  int index = 0;       // candidate index
  double mean = 0.0;   // posterior (or empirical, for context-free policies) mean
  double sd = 0.0;     // predictive sd sqrt(x^T A^-1 x), unscaled
  double score = 0.0;  // what the policy maximised (sampled score for Thompson sampling)
};

// Output of Choose. Reuse one Decision across calls: its vectors keep their capacity, so a
// warmed-up Choose does not allocate.
struct Decision {
  int chosen = -1;
  double propensity = 0.0;
  // All K candidates, best score first (with Choose's `ranked` = n < K: only the first n are in
  // order, each better than every later one; the rest follow in unspecified order).
  std::vector<ArmScore> ranking;
};

class Policy {
 public:
  virtual ~Policy() = default;

  const PolicyConfig& config() const { return config_; }

  // Picks one candidate. REQUIRES: candidates.size() >= 1, valid dimensions.
  // The draw uses only `rng`; the same rng state and candidates give the same decision.
  // `ranked` > 0 orders only the best `ranked` entries of out->ranking (a partial sort, for a
  // caller that returns the top n: O(K log n) instead of O(K log K)); the first n entries are
  // the same as with a full sort. <= 0 (the default) sorts all K.
  void Choose(const Candidates& candidates, Rng& rng, Decision* out, int ranked = 0) const;
  // Choose without the sort: the same chosen, propensity and rng draws, but out->ranking is left
  // in candidate order (ranking[k].index == k). For callers that need only the pick (offline
  // replay), saving the O(K log K) sort.
  void ChooseUnranked(const Candidates& candidates, Rng& rng, Decision* out) const;

  // Probability that Choose picks candidate k (floor included).
  double ProbabilityOf(const Candidates& candidates, int k) const;

  // All K probabilities (floor included); they sum to 1 up to integration error. For linear TS
  // they come from one shared quadrature grid, so they may differ from ProbabilityOf by its
  // error (< 1e-5), not bit for bit.
  void Probabilities(const Candidates& candidates, std::vector<double>* out) const;

 protected:
  explicit Policy(const PolicyConfig& config) : config_(config) {}

  // Fills out->ranking (unsorted, one entry per candidate, index = k) with mean, sd, score and
  // sets out->chosen to the policy's own pick (floor not applied).
  virtual void ScoreAndPick(const Candidates& candidates, Rng& rng, Decision* out) const = 0;
  // Probability of candidate k under the policy alone (no floor), given `scored`: the ranking
  // ScoreAndPick produced, in candidate order (scored[k].index == k), so that Choose does not
  // score twice. Deterministic: never draws.
  virtual double BaseProbability(const Candidates& candidates, std::span<const ArmScore> scored,
                                 int k) const = 0;
  // All K base probabilities (no floor) into out (size K), given `scored` as above. The default
  // calls BaseProbability per candidate; override where the whole distribution is cheaper at
  // once (linear TS). Deterministic: never draws.
  virtual void BaseProbabilities(const Candidates& candidates, std::span<const ArmScore> scored,
                                 std::span<double> out) const;

  // Optimistic-initialisation-adjusted mean of a posterior-mean prediction.
  double AdjustedMean(const Posterior& p, double mean) const;

  PolicyConfig config_;
};

// The policy for `config`. REQUIRES: ValidatePolicyConfig(config).ok().
std::unique_ptr<Policy> MakePolicy(const PolicyConfig& config);

// The scoring kernel every linear policy shares: mean_k = theta_k^T x_k and
// sd_k = sqrt(x_k^T A_k^-1 x_k) for every candidate. `means` and `sds` are resized to K (no
// allocation once they have the capacity). Columns with at most dim / 4 nonzeros are scored by
// the sparse kernels of bandit/sparse_scoring.h (same values up to rounding), others densely.
void ScoreCandidates(const Candidates& candidates, std::vector<double>* means,
                     std::vector<double>* sds);

}  // namespace bandit

#endif  // BANDIT_POLICY_H_
