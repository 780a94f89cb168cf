// Debian 12's Abseil is built with its own absl::string_view, distinct from std::string_view,
// so absl::StrCat and friends do not take a std::string_view. Sv() bridges the two at no cost.
#ifndef BANDIT_ABSL_COMPAT_H_
#define BANDIT_ABSL_COMPAT_H_

#include <string_view>

#include "absl/strings/string_view.h"

namespace bandit {

inline absl::string_view Sv(std::string_view s) { return absl::string_view(s.data(), s.size()); }

}  // namespace bandit

#endif  // BANDIT_ABSL_COMPAT_H_
