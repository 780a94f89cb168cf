#include "spec/request_validation.h"

#include <cmath>

#include "absl/strings/str_cat.h"
#include "bandit/absl_compat.h"

namespace spec {

absl::Status FeaturesToVector(const bandit::v1::Features& features, int dim, std::string_view field,
                              Eigen::Ref<Eigen::VectorXd> out) {
  out.setZero();
  if (features.dense_size() > 0 && !features.named().empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat(bandit::Sv(field), ": set dense or named, not both"));
  }
  if (!features.named().empty()) {
    if (dim == 0) {
      return absl::InvalidArgumentError(absl::StrCat(
          bandit::Sv(field), ".named: the model has no features of this kind (dimension 0)"));
    }
    for (const auto& [name, value] : features.named()) {
      if (name.empty())
        return absl::InvalidArgumentError(
            absl::StrCat(bandit::Sv(field), ".named has an empty name"));
      if (!std::isfinite(value) || std::abs(value) > kMaxAbsFeature) {
        return absl::InvalidArgumentError(absl::StrCat(bandit::Sv(field), ".named[\"", name,
                                                       "\"] is not finite or |value| > ",
                                                       kMaxAbsFeature, " (", value, ")"));
      }
      bandit::AddHashedFeature(name, value, out);
    }
    return absl::OkStatus();
  }
  if (features.dense_size() != dim) {
    return absl::InvalidArgumentError(absl::StrCat(bandit::Sv(field), ".dense has ",
                                                   features.dense_size(),
                                                   " values; the model expects ", dim));
  }
  for (int i = 0; i < dim; ++i) {
    const double v = features.dense(i);
    if (!std::isfinite(v) || std::abs(v) > kMaxAbsFeature) {
      return absl::InvalidArgumentError(absl::StrCat(bandit::Sv(field), ".dense[", i,
                                                     "] is not finite or |value| > ",
                                                     kMaxAbsFeature, " (", v, ")"));
    }
    out(i) = v;
  }
  return absl::OkStatus();
}

absl::Status ValidateId(std::string_view id, std::string_view field) {
  if (id.empty() || id.size() > kMaxIdBytes) {
    return absl::InvalidArgumentError(
        absl::StrCat(bandit::Sv(field), " must be 1 to ", kMaxIdBytes, " bytes, got ", id.size()));
  }
  for (unsigned char c : id) {
    if (c < 0x20 || c == 0x7F) {
      return absl::InvalidArgumentError(
          absl::StrCat(bandit::Sv(field), " contains a control character"));
    }
  }
  return absl::OkStatus();
}

}  // namespace spec
