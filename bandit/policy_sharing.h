// Policy sharing across the tasks of a task group (multitask exploration).
//
// A task group is a set of tasks (models) over the same candidate arms and features; each task
// has its own posteriors and its own exploration policy pi_i. Policy sharing (Algorithm 1 of
// "Exploration benefits of multitask RL with diverse tasks") acts, on behalf of any task, with the
// mixture  sum_i w_i pi_i : draw a task i with probability w_i, then let pi_i choose. The
// propensity of the chosen arm a is the exact mixture probability sum_i w_i pi_i(a), so logs of a
// group replay off-policy like any other.
//
// The paper's pi_i is epsilon-greedy around task i's greedy policy; any Policy works here (LinUCB
// and Thompson sampling give the "LinUCB / TS variants" of the mixture).
//
// Diversity: for linear models the benefit needs the tasks' greedy policies to spread the feature
// covariance in every direction. CovarianceSpectrum reports the spectrum of a pooled second-moment
// matrix (built by the caller from the feature vectors each task's greedy policy would pick).
//
// Threading: pure functions; scratch objects are per caller.
#ifndef BANDIT_POLICY_SHARING_H_
#define BANDIT_POLICY_SHARING_H_

#include <cstdint>
#include <span>
#include <vector>

#include <Eigen/Core>

#include "absl/status/status.h"
#include "bandit/policy.h"
#include "bandit/random.h"

namespace bandit {

// One task of the mixture: its policy and its view of the candidates (same features and arm
// order in every task; the posteriors are the task's own).
struct TaskCandidates {
  const Policy* policy = nullptr;
  Candidates candidates;
};

// Checks mixture weights: one per task, each finite and >= 0, sum > 0. InvalidArgument naming
// the index otherwise. An empty span means uniform weights and is valid.
absl::Status ValidateTaskWeights(std::span<const double> weights, int num_tasks);

struct SharedDecision {
  int task = -1;            // the task whose policy acted (drawn from the weights)
  int chosen = -1;          // candidate index
  double propensity = 0.0;  // sum_i w_i pi_i(chosen), weights normalised
  Decision decision;        // the acting task's own Decision (ranking, its own propensity)
};

// Reused buffers of MixtureProbabilities.
struct MixtureScratch {
  std::vector<double> probabilities;
};

// Draws task i ~ weights (uniform if `weights` is empty), lets tasks[i].policy choose on
// tasks[i].candidates, and sets out->propensity to the mixture probability of the chosen arm.
// REQUIRES: tasks non-empty, every task's candidates the same size K >= 1,
// ValidateTaskWeights(weights, tasks.size()).ok(). Uses only `rng`: same rng state, same result.
// With one task nothing is drawn for the task, so the decision (and the rng's later state) is
// exactly that of tasks[0].policy->Choose on the same rng.
void ChooseShared(std::span<const TaskCandidates> tasks, std::span<const double> weights, Rng& rng,
                  SharedDecision* out);

// The mixture distribution over the K candidates: out[k] = sum_i w_i pi_i(k). Sums to 1 up to the
// policies' own integration error (linear TS). Same REQUIRES as ChooseShared.
void MixtureProbabilities(std::span<const TaskCandidates> tasks, std::span<const double> weights,
                          std::vector<double>* out, MixtureScratch* scratch);

struct Spectrum {
  std::vector<double> eigenvalues;  // ascending, clamped at 0 (rounding can make them -1e-17)
  double min_eigenvalue = 0.0;
  // exp(Shannon entropy of eigenvalues / trace) (Roy & Vetterli 2007): d for an isotropic
  // matrix, 1 when one direction holds everything, 0 for the zero matrix.
  double effective_rank = 0.0;
  double trace = 0.0;
};

// Spectrum of a symmetric positive semi-definite matrix (e.g. (1/n) sum x x^T pooled over tasks).
// REQUIRES: square. Cost O(d^3) (self-adjoint eigensolver).
Spectrum CovarianceSpectrum(const Eigen::Ref<const Eigen::MatrixXd>& second_moment);

}  // namespace bandit

#endif  // BANDIT_POLICY_SHARING_H_
