#include "bandit/features.h"

#include <cassert>
#include <cstdint>

#include "bandit/random.h"

namespace bandit {

int HashedBucket(std::string_view name, int dim) {
  return static_cast<int>(StableHash(name) % static_cast<uint64_t>(dim));
}

double HashedSign(std::string_view name) {
  // An independent bit: mix the hash again so bucket and sign are not correlated.
  uint64_t state = StableHash(name);
  return (SplitMix64(state) >> 63) ? -1.0 : 1.0;
}

void AddHashedFeature(std::string_view name, double value, Eigen::Ref<Eigen::VectorXd> out) {
  const int dim = static_cast<int>(out.size());
  out(HashedBucket(name, dim)) += HashedSign(name) * value;
}

void BuildFeatures(const FeatureLayout& layout, absl::Span<const double> context,
                   absl::Span<const double> arm_features, int num_candidates,
                   Eigen::Ref<Eigen::MatrixXd> x) {
  const int cols = FeatureColumns(layout, num_candidates);
  const int a = layout.arm_feature_dim;
  assert(x.rows() == layout.dim() && x.cols() == cols);
  assert(static_cast<int>(context.size()) == layout.context_dim);
  assert(static_cast<int64_t>(arm_features.size()) == static_cast<int64_t>(num_candidates) * a);
  const Eigen::Map<const Eigen::VectorXd> ctx(context.data(), layout.context_dim);
  for (int c = 0; c < cols; ++c) {
    auto col = x.col(c);
    if (layout.bias) col(0) = 1.0;
    col.segment(layout.context_offset(), layout.context_dim) = ctx;
    if (a > 0) {
      col.segment(layout.arm_offset(), a) =
          Eigen::Map<const Eigen::VectorXd>(arm_features.data() + static_cast<int64_t>(c) * a, a);
    }
  }
}

Eigen::MatrixXd BuildFeatures(const FeatureLayout& layout, absl::Span<const double> context,
                              absl::Span<const double> arm_features, int num_candidates) {
  Eigen::MatrixXd x(layout.dim(), FeatureColumns(layout, num_candidates));
  BuildFeatures(layout, context, arm_features, num_candidates, x);
  return x;
}

}  // namespace bandit
