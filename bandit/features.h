// Feature layout: how a request's context and an arm's features become the vector x_{t,a} that
// the arm's posterior sees (the per-arm vector of Li et al. 2010, disjoint model).
//
//   x_{t,a} = [ 1 (if bias) | context (context_dim) | arm features (arm_feature_dim) ]
//
// Named features are folded into a fixed dimension with the signed hashing trick
// (Weinberger et al. 2009): name -> bucket StableHash(name) mod dim, sign from another hash bit,
// so collisions cancel in expectation instead of adding up.
//
// Threading: pure functions and a value type.
#ifndef BANDIT_FEATURES_H_
#define BANDIT_FEATURES_H_

#include <Eigen/Core>
#include <string_view>

#include "absl/types/span.h"

namespace bandit {

struct FeatureLayout {
  bool bias = true;         // prepend a constant 1
  int context_dim = 0;      // >= 0
  int arm_feature_dim = 0;  // >= 0

  int dim() const { return (bias ? 1 : 0) + context_dim + arm_feature_dim; }
  int context_offset() const { return bias ? 1 : 0; }
  int arm_offset() const { return context_offset() + context_dim; }
};

// Adds value * sign(name) to out[bucket(name)]. REQUIRES: out.size() >= 1.
void AddHashedFeature(std::string_view name, double value, Eigen::Ref<Eigen::VectorXd> out);

// The bucket and sign AddHashedFeature uses (exposed for tests and offline tools).
int HashedBucket(std::string_view name, int dim);
double HashedSign(std::string_view name);

// Columns of a decision's feature matrix: one per candidate when the model has per-arm
// features, else 1 (every candidate sees the same x, column 0).
inline int FeatureColumns(const FeatureLayout& layout, int num_candidates) {
  return layout.arm_feature_dim > 0 ? num_candidates : 1;
}

// Column of the feature matrix that candidate `index` reads.
inline int FeatureColumn(const FeatureLayout& layout, int index) {
  return layout.arm_feature_dim > 0 ? index : 0;
}

// The one place x_{t,a} is assembled: writes the decision's feature matrix into `x`
// (layout.dim() rows, FeatureColumns(layout, num_candidates) columns). `context` has
// layout.context_dim values; `arm_features` is candidate-major, num_candidates *
// layout.arm_feature_dim values (empty when arm_feature_dim is 0). Used by Choose, the learner,
// GetArm, offline replay and the simulators alike.
// REQUIRES: the sizes above (checked by assert only: callers validate their input first).
void BuildFeatures(const FeatureLayout& layout, absl::Span<const double> context,
                   absl::Span<const double> arm_features, int num_candidates,
                   Eigen::Ref<Eigen::MatrixXd> x);

// As BuildFeatures, returning a new matrix (off the hot path: allocates).
Eigen::MatrixXd BuildFeatures(const FeatureLayout& layout, absl::Span<const double> context,
                              absl::Span<const double> arm_features, int num_candidates);

}  // namespace bandit

#endif  // BANDIT_FEATURES_H_
