#include "bandit/policy_sharing.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Eigenvalues>

#include "absl/strings/str_cat.h"

namespace bandit {
namespace {

// Normalised weight of task i (uniform when `weights` is empty).
double WeightOf(std::span<const double> weights, double total, int i, int num_tasks) {
  return weights.empty() ? 1.0 / num_tasks : weights[i] / total;
}

double Total(std::span<const double> weights) {
  double total = 0.0;
  for (double w : weights) total += w;
  return total;
}

}  // namespace

absl::Status ValidateTaskWeights(std::span<const double> weights, int num_tasks) {
  if (weights.empty()) return absl::OkStatus();
  if (static_cast<int>(weights.size()) != num_tasks) {
    return absl::InvalidArgumentError(absl::StrCat("task weights: ", weights.size(),
                                                   " given for ", num_tasks, " tasks"));
  }
  double total = 0.0;
  for (size_t i = 0; i < weights.size(); ++i) {
    if (!std::isfinite(weights[i]) || weights[i] < 0.0) {
      return absl::InvalidArgumentError(
          absl::StrCat("task weights[", i, "] must be finite and >= 0, got ", weights[i]));
    }
    total += weights[i];
  }
  if (!(total > 0.0)) return absl::InvalidArgumentError("task weights must not all be 0");
  return absl::OkStatus();
}

void ChooseShared(std::span<const TaskCandidates> tasks, std::span<const double> weights, Rng& rng,
                  SharedDecision* out) {
  const int num_tasks = static_cast<int>(tasks.size());
  const double total = Total(weights);
  // Draw the acting task by inversion; the last task takes any rounding remainder.
  int task = num_tasks - 1;
  if (num_tasks == 1) {
    // Nothing to draw: a group of one decides exactly as its task alone would on the same rng.
  } else if (weights.empty()) {
    task = static_cast<int>(rng.Below(num_tasks));
  } else {
    double u = rng.Uniform() * total;
    for (int i = 0; i < num_tasks; ++i) {
      if (weights[i] <= 0.0) continue;
      if (u < weights[i]) {
        task = i;
        break;
      }
      u -= weights[i];
    }
    while (weights[task] <= 0.0) --task;  // never act for a zero-weight task
  }
  out->task = task;
  tasks[task].policy->Choose(tasks[task].candidates, rng, &out->decision);
  out->chosen = out->decision.chosen;

  // The mixture probability of the chosen arm: the acting task's own propensity is already
  // known; the others are deterministic given the candidates (no draws).
  double p = 0.0;
  for (int i = 0; i < num_tasks; ++i) {
    const double w = WeightOf(weights, total, i, num_tasks);
    if (w == 0.0) continue;
    p += w * (i == task ? out->decision.propensity
                        : tasks[i].policy->ProbabilityOf(tasks[i].candidates, out->chosen));
  }
  out->propensity = p;
}

void MixtureProbabilities(std::span<const TaskCandidates> tasks, std::span<const double> weights,
                          std::vector<double>* out, MixtureScratch* scratch) {
  const int num_tasks = static_cast<int>(tasks.size());
  const int k = tasks.front().candidates.size();
  const double total = Total(weights);
  out->assign(k, 0.0);
  for (int i = 0; i < num_tasks; ++i) {
    const double w = WeightOf(weights, total, i, num_tasks);
    if (w == 0.0) continue;
    tasks[i].policy->Probabilities(tasks[i].candidates, &scratch->probabilities);
    for (int a = 0; a < k; ++a) (*out)[a] += w * scratch->probabilities[a];
  }
}

Spectrum CovarianceSpectrum(const Eigen::Ref<const Eigen::MatrixXd>& second_moment) {
  Spectrum s;
  const int d = static_cast<int>(second_moment.rows());
  if (d == 0) return s;
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> solver(second_moment, Eigen::EigenvaluesOnly);
  s.eigenvalues.resize(d);
  for (int i = 0; i < d; ++i) s.eigenvalues[i] = std::max(0.0, solver.eigenvalues()[i]);
  std::sort(s.eigenvalues.begin(), s.eigenvalues.end());
  s.min_eigenvalue = s.eigenvalues.front();
  for (double e : s.eigenvalues) s.trace += e;
  if (s.trace <= 0.0) return s;
  double entropy = 0.0;
  for (double e : s.eigenvalues) {
    const double q = e / s.trace;
    if (q > 0.0) entropy -= q * std::log(q);
  }
  s.effective_rank = std::exp(entropy);
  return s;
}

}  // namespace bandit
