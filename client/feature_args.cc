#include "client/feature_args.h"

#include <utility>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"

namespace bandit::client::cli {

absl::StatusOr<std::vector<double>> ParseDoubleList(const std::string& text) {
  std::vector<double> values;
  if (absl::StripAsciiWhitespace(text).empty()) return values;
  for (absl::string_view part : absl::StrSplit(text, ',')) {
    double v = 0;
    if (!absl::SimpleAtod(absl::StripAsciiWhitespace(part), &v)) {
      return absl::InvalidArgumentError(absl::StrCat("not a number: '", part, "'"));
    }
    values.push_back(v);
  }
  return values;
}

absl::Status ParseNamedFeatures(const std::string& text, bandit::v1::Features* features) {
  if (absl::StripAsciiWhitespace(text).empty()) return absl::OkStatus();
  for (absl::string_view part : absl::StrSplit(text, ',')) {
    std::pair<absl::string_view, absl::string_view> kv =
        absl::StrSplit(part, absl::MaxSplits(':', 1));
    absl::string_view key = absl::StripAsciiWhitespace(kv.first);
    double v = 0;
    if (key.empty() || !absl::SimpleAtod(absl::StripAsciiWhitespace(kv.second), &v)) {
      return absl::InvalidArgumentError(
          absl::StrCat("named feature must be name:value, got '", part, "'"));
    }
    (*features->mutable_named())[std::string(key)] = v;
  }
  return absl::OkStatus();
}

absl::StatusOr<bandit::v1::Features> ParseFeatures(const std::string& dense,
                                                   const std::string& named) {
  bandit::v1::Features features;
  if (!dense.empty() && !named.empty()) {
    return absl::InvalidArgumentError("give dense or named features, not both");
  }
  absl::StatusOr<std::vector<double>> values = ParseDoubleList(dense);
  if (!values.ok()) return values.status();
  for (double v : *values) features.add_dense(v);
  if (absl::Status s = ParseNamedFeatures(named, &features); !s.ok()) return s;
  return features;
}

}  // namespace bandit::client::cli
