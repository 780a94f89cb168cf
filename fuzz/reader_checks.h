// What every log reader promises about the events it returns (replay/logged_event.h), checked on
// a whole file twice (Next to the end, Rewind, Next again: the same events).
#ifndef FUZZ_READER_CHECKS_H_
#define FUZZ_READER_CHECKS_H_

#include <cmath>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "fuzz/fuzz_util.h"
#include "replay/logged_event.h"

namespace fuzz {

struct EventDigest {
  int logged_index;
  int num_actions;
  double propensity;
  double reward;
  int64_t line;
  bool operator==(const EventDigest&) const = default;
};

inline void CheckEvent(const bandit::replay::LogReader& reader,
                       const bandit::replay::LoggedEvent& e) {
  FUZZ_CHECK(e.context.size() == reader.context_dim());
  FUZZ_CHECK(e.context.allFinite());
  FUZZ_CHECK(e.actions != nullptr && !e.actions->empty());
  FUZZ_CHECK(e.logged_index >= 0 && e.logged_index < e.num_actions());
  (void)e.logged_action();
  FUZZ_CHECK(e.propensity > 0.0 && e.propensity <= 1.0);
  FUZZ_CHECK(std::isfinite(e.reward) && std::isfinite(e.timestamp));
  if (e.arm_features != nullptr && e.arm_features->rows() > 0) {
    FUZZ_CHECK(e.arm_features->rows() == reader.arm_feature_dim());
    FUZZ_CHECK(e.arm_features->cols() == e.num_actions());
    FUZZ_CHECK(e.arm_features->allFinite());
  }
}

// Reads to the end (or the first error); returns the events' digests. Errors are InvalidArgument
// for a malformed row and never anything else for a readable file.
inline std::vector<EventDigest> ReadAll(bandit::replay::LogReader& reader) {
  std::vector<EventDigest> out;
  bandit::replay::LoggedEvent e;
  for (;;) {
    absl::StatusOr<bool> more = reader.Next(&e);
    if (!more.ok()) {
      FUZZ_CHECK(absl::IsInvalidArgument(more.status()));
      break;
    }
    if (!*more) break;
    CheckEvent(reader, e);
    out.push_back({e.logged_index, e.num_actions(), e.propensity, e.reward, e.line});
    const double p = reader.progress();
    FUZZ_CHECK(p >= 0.0 && p <= 1.0);
  }
  FUZZ_CHECK(reader.stats().rows == static_cast<int64_t>(out.size()));
  return out;
}

inline void CheckReader(bandit::replay::LogReader& reader) {
  const std::vector<EventDigest> first = ReadAll(reader);
  FUZZ_CHECK(reader.Rewind().ok());
  const std::vector<EventDigest> second = ReadAll(reader);
  FUZZ_CHECK(first == second);
}

}  // namespace fuzz

#endif  // FUZZ_READER_CHECKS_H_
