// Server-wide counters for /metrics: requests by outcome, rewards by verdict, and errors by
// kind. Each is bumped in exactly one place (named beside it).
//
// Threading: lock-free atomics; any thread.
#ifndef SERVER_COUNTERS_H_
#define SERVER_COUNTERS_H_

#include <atomic>
#include <cmath>
#include <cstdint>

namespace server {

// Where an internal error happened (the background loops have no caller to return it to).
enum class ErrorKind : int {
  kLearnerBatch = 0,  // a learner batch failed (store read or write); retried
  kExpiryScan,        // the expiry scan failed; retried at the next interval
  kRetentionSweep,    // the decision-log retention sweep failed; retried
  kCorruptPending,    // a pending decision failed its checks when applied; dropped
  kRegretObserve,     // the regret estimator refused a sample (out of order)
  // Storage faults (storage::StoreFault, counted by bandit_core.cc for every store call that
  // failed, whoever made it; the call itself answered UNAVAILABLE or DATA_LOSS):
  kStorageWrite,       // a commit failed (I/O error, ENOSPC, failed sync, writes stopped)
  kStorageRead,        // a read failed with an I/O error
  kStorageCorruption,  // a checksum or value check failed
  kStorageBackground,  // a RocksDB flush or compaction failed; writes stop until resumed
  kLearnerPoison,      // an event the learner cannot apply was quarantined (server/learner.h)
  kNumKinds
};
const char* ErrorKindName(ErrorKind kind);

// A histogram of durations with log-spaced buckets (4 per doubling, 10 us .. ~3 h): lock-free
// Record, approximate quantiles (within one bucket, ~19%).
class LatencyHistogram {
 public:
  static constexpr int kBuckets = 4 * 30;
  void Record(int64_t us) {
    int b = 0;
    if (us > 10) {
      b = static_cast<int>(4.0 * std::log2(static_cast<double>(us) / 10.0)) + 1;
      if (b >= kBuckets) b = kBuckets - 1;
    }
    counts_[b].fetch_add(1, std::memory_order_relaxed);
    sum_us_.fetch_add(us, std::memory_order_relaxed);
  }
  // Bucket b holds durations up to BucketUpperMicros(b) (and above that of b - 1).
  static double BucketUpperMicros(int b) { return 10.0 * std::exp2(b / 4.0); }
  int64_t bucket_count(int b) const { return counts_[b].load(std::memory_order_relaxed); }
  int64_t sum_micros() const { return sum_us_.load(std::memory_order_relaxed); }
  // The q-quantile in microseconds (upper edge of its bucket); 0 when empty.
  double QuantileMicros(double q) const {
    int64_t total = 0;
    for (const auto& c : counts_) total += c.load(std::memory_order_relaxed);
    if (total == 0) return 0.0;
    const double target = q * static_cast<double>(total);
    int64_t seen = 0;
    for (int b = 0; b < kBuckets; ++b) {
      seen += counts_[b].load(std::memory_order_relaxed);
      if (static_cast<double>(seen) >= target) return BucketUpperMicros(b);
    }
    return BucketUpperMicros(kBuckets - 1);
  }
  int64_t count() const {
    int64_t total = 0;
    for (const auto& c : counts_) total += c.load(std::memory_order_relaxed);
    return total;
  }

 private:
  std::atomic<int64_t> counts_[kBuckets] = {};
  std::atomic<int64_t> sum_us_{0};  // for the Prometheus histogram's _sum
};

struct ServerCounters {
  std::atomic<int64_t> choose{0};              // decisions.cc
  std::atomic<int64_t> rewards_accepted{0};    // rewards.cc, CountVerdict
  std::atomic<int64_t> rewards_duplicate{0};   // rewards.cc
  std::atomic<int64_t> rewards_unknown{0};     // rewards.cc
  std::atomic<int64_t> rewards_late{0};        // rewards.cc
  std::atomic<int64_t> rewards_invalid{0};     // rewards.cc
  std::atomic<int64_t> activations{0};         // rewards.cc, Activate accepted
  std::atomic<int64_t> invalid_requests{0};    // grpc_service.cc (INVALID_ARGUMENT answers)
  std::atomic<int64_t> resource_exhausted{0};  // grpc_service.cc (RESOURCE_EXHAUSTED answers)
  std::atomic<int64_t> errors[static_cast<int>(ErrorKind::kNumKinds)] = {};  // CountError
  // Storage writes resumed after a fault (bandit_core.cc, storage::StoreFault::kResumed).
  std::atomic<int64_t> storage_resumes{0};
  // Choose to the posterior that includes the decision (learner_batch.cc, when learned).
  LatencyHistogram learner_lag;

  void CountError(ErrorKind kind) { errors[static_cast<int>(kind)].fetch_add(1); }
  int64_t error_count(ErrorKind kind) const { return errors[static_cast<int>(kind)].load(); }
};

inline const char* ErrorKindName(ErrorKind kind) {
  switch (kind) {
    case ErrorKind::kLearnerBatch:
      return "learner_batch";
    case ErrorKind::kExpiryScan:
      return "expiry_scan";
    case ErrorKind::kRetentionSweep:
      return "retention_sweep";
    case ErrorKind::kCorruptPending:
      return "corrupt_pending";
    case ErrorKind::kRegretObserve:
      return "regret_observe";
    case ErrorKind::kStorageWrite:
      return "storage_write";
    case ErrorKind::kStorageRead:
      return "storage_read";
    case ErrorKind::kStorageCorruption:
      return "storage_corruption";
    case ErrorKind::kStorageBackground:
      return "storage_background";
    case ErrorKind::kLearnerPoison:
      return "learner_poison";
    case ErrorKind::kNumKinds:
      break;
  }
  return "unknown";
}

}  // namespace server

#endif  // SERVER_COUNTERS_H_
