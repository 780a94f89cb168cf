// Server-wide counters for /metrics: requests by outcome, rewards by verdict, and errors by
// kind. Each is bumped in exactly one place (named beside it).
//
// Threading: lock-free atomics; any thread.
#ifndef SERVER_COUNTERS_H_
#define SERVER_COUNTERS_H_

#include <atomic>
#include <cstdint>

namespace server {

// Where an internal error happened (the background loops have no caller to return it to).
enum class ErrorKind : int {
  kLearnerBatch = 0,   // a learner batch failed (store read or write); retried
  kExpiryScan,         // the expiry scan failed; retried at the next interval
  kRetentionSweep,     // the decision-log retention sweep failed; retried
  kCorruptPending,     // a pending decision failed its checks when applied; dropped
  kRegretObserve,      // the regret estimator refused a sample (out of order)
  kNumKinds
};
const char* ErrorKindName(ErrorKind kind);

struct ServerCounters {
  std::atomic<int64_t> choose{0};               // decisions.cc
  std::atomic<int64_t> rewards_accepted{0};     // rewards.cc, CountVerdict
  std::atomic<int64_t> rewards_duplicate{0};    // rewards.cc
  std::atomic<int64_t> rewards_unknown{0};      // rewards.cc
  std::atomic<int64_t> rewards_late{0};         // rewards.cc
  std::atomic<int64_t> rewards_invalid{0};      // rewards.cc
  std::atomic<int64_t> invalid_requests{0};     // grpc_service.cc (INVALID_ARGUMENT answers)
  std::atomic<int64_t> resource_exhausted{0};   // grpc_service.cc (RESOURCE_EXHAUSTED answers)
  std::atomic<int64_t> errors[static_cast<int>(ErrorKind::kNumKinds)] = {};  // CountError

  void CountError(ErrorKind kind) { errors[static_cast<int>(kind)].fetch_add(1); }
  int64_t error_count(ErrorKind kind) const { return errors[static_cast<int>(kind)].load(); }
};

inline const char* ErrorKindName(ErrorKind kind) {
  switch (kind) {
    case ErrorKind::kLearnerBatch: return "learner_batch";
    case ErrorKind::kExpiryScan: return "expiry_scan";
    case ErrorKind::kRetentionSweep: return "retention_sweep";
    case ErrorKind::kCorruptPending: return "corrupt_pending";
    case ErrorKind::kRegretObserve: return "regret_observe";
    case ErrorKind::kNumKinds: break;
  }
  return "unknown";
}

}  // namespace server

#endif  // SERVER_COUNTERS_H_
