// Request features as banditctl takes them on the command line: dense "1,2.5,-3" or named
// "a:1,b:2" (--context, --named, --arm_features of choose and arm).
//
// Threading: pure functions.
#ifndef CLIENT_FEATURE_ARGS_H_
#define CLIENT_FEATURE_ARGS_H_

#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/v1/bandit.pb.h"

namespace bandit::client::cli {

// "1,2.5,-3" -> {1, 2.5, -3}. Empty text -> {}. InvalidArgument naming a part that is not a number.
absl::StatusOr<std::vector<double>> ParseDoubleList(const std::string& text);
// "a:1,b:2" -> named features added to *features. InvalidArgument for a part not name:value.
absl::Status ParseNamedFeatures(const std::string& text, bandit::v1::Features* features);
// A Features message from --context (dense) or --named; both set is INVALID_ARGUMENT.
absl::StatusOr<bandit::v1::Features> ParseFeatures(const std::string& dense,
                                                   const std::string& named);

}  // namespace bandit::client::cli

#endif  // CLIENT_FEATURE_ARGS_H_
