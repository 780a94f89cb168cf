#include "bandit/features.h"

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

void WriteSharedPart(const FeatureLayout& layout, const Eigen::Ref<const Eigen::VectorXd>& context,
                     Eigen::Ref<Eigen::MatrixXd> x, int col) {
  auto c = x.col(col);
  if (layout.bias) c(0) = 1.0;
  c.segment(layout.context_offset(), layout.context_dim) = context;
  c.segment(layout.arm_offset(), layout.arm_feature_dim).setZero();
}

}  // namespace bandit
