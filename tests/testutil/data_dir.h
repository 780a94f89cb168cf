// Where the shared data sets live: $BANDIT_DATA_DIR, else ../shared/data beside the checkout.
// Tests that need a file call RequireDataFile, which skips the test with a message naming the
// missing file when it is absent (a fresh clone without ../shared).
#ifndef TESTS_TESTUTIL_DATA_DIR_H_
#define TESTS_TESTUTIL_DATA_DIR_H_

#include <cstdlib>
#include <filesystem>
#include <string>

#include <gtest/gtest.h>

namespace testutil {

inline std::filesystem::path DataDir() {
  if (const char* env = std::getenv("BANDIT_DATA_DIR"); env != nullptr && *env != '\0') {
    return env;
  }
  return std::filesystem::path(BANDIT_SOURCE_DIR) / ".." / "shared" / "data";
}

}  // namespace testutil

// Skips the current test unless DataDir()/relative exists; binds `var` to its path.
#define REQUIRE_DATA_FILE(var, relative)                                                  \
  const std::filesystem::path var = ::testutil::DataDir() / (relative);                   \
  if (!std::filesystem::exists(var)) {                                                    \
    GTEST_SKIP() << "data file " << var.string()                                          \
                 << " is missing: set BANDIT_DATA_DIR to a copy of shared/data to run this"; \
  }

#endif  // TESTS_TESTUTIL_DATA_DIR_H_
