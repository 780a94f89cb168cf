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

#include <string_view>

#include <Eigen/Core>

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

// Writes the shared part of x (bias and context) into column `col` of `x`, zeroing the arm part.
// REQUIRES: x.rows() == layout.dim(), context.size() == layout.context_dim.
void WriteSharedPart(const FeatureLayout& layout, const Eigen::Ref<const Eigen::VectorXd>& context,
                     Eigen::Ref<Eigen::MatrixXd> x, int col);

}  // namespace bandit

#endif  // BANDIT_FEATURES_H_
