// StatusIs / IsOk matchers for absl::Status and absl::StatusOr (Debian's Abseil 20220623 ships
// none).
#ifndef TESTS_TESTUTIL_STATUS_MATCHERS_H_
#define TESTS_TESTUTIL_STATUS_MATCHERS_H_

#include <gmock/gmock.h>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace testutil {

inline const absl::Status& GetStatus(const absl::Status& s) { return s; }
template <typename T>
const absl::Status& GetStatus(const absl::StatusOr<T>& s) {
  return s.status();
}

MATCHER_P2(StatusIs, code, message_matcher,
           "status code " + testing::PrintToString(code) + " and message " +
               testing::DescribeMatcher<std::string>(message_matcher)) {
  const absl::Status& s = GetStatus(arg);
  *result_listener << "status is " << s.ToString();
  return s.code() == code &&
         testing::ExplainMatchResult(message_matcher, std::string(s.message()), result_listener);
}

MATCHER(IsOk, "is OK") {
  const absl::Status& s = GetStatus(arg);
  *result_listener << "status is " << s.ToString();
  return s.ok();
}

}  // namespace testutil

#endif  // TESTS_TESTUTIL_STATUS_MATCHERS_H_
