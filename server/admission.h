// Admission control at the RPC edge: a bound on the calls in flight per RPC class, so that past
// capacity the server sheds load with RESOURCE_EXHAUSTED instead of queueing without bound, and
// the drain state of a graceful shutdown (new calls UNAVAILABLE, wait for the admitted ones).
//
// A call holds a Ticket from admission until its answer is ready (server/grpc_service.cc gives
// it back just before Finish: gRPC reports a call done only after its client has the answer, so
// a client waiting for each answer would be refused); answers being written are bounded by
// gRPC's memory quota, and a graceful stop waits for them (GrpcService::WaitCallsDone). The
// limits are ServerConfig fields
// (max_inflight_choose, max_inflight_rewards, max_reward_streams, max_inflight_other); each
// refusal names its limit. What the other queues are bounded by is written in README.md
// ("Overload and shutdown").
//
// Admission by queueing delay (Choose and Reward/Activate; admission_delay_target_us T,
// admission_delay_floor F): a fixed in-flight count lets the server take in calls at its full
// capacity during a burst, so it has no CPU left to refuse the rest, which then queue in front
// of admission (HTTP/2 streams, gRPC's call queue), and every admitted call waits behind them
// (x48-85 the unloaded p99 at 3x capacity). So past F calls of the class in flight a call is
// also refused when either
//   - the class already has X * T calls in flight, X its capacity (calls completed per second
//     over the last 100 ms windows in which it was never idle and refused calls, i.e. served
//     all it could): by Little's law a call admitted then would wait about T; this settles the
//     in-flight count near the concurrency at which calls take T, whatever the overload
//     factor; or
//   - the oldest call of the class in flight was admitted more than kStallFactor x T ago: the
//     server stalls (a commit or compaction stall, a starved CPU) before the throughput
//     estimate follows; a few times T, so one slow call in normal operation is no stall.
// Below F calls in flight nothing is refused for delay, so sequential clients (and any
// population of at most F concurrent callers) are never shed by it; until a first window was
// measured (no overload yet) only the stall rule applies. The count limits (max_inflight_*)
// apply as before.
//
// No gRPC here: the adapter (server/grpc_service.cc) converts the statuses once.
//
// Threading: thread-safe; Admit and Ticket release from any thread (gRPC's callback threads),
// StartDraining and WaitIdle from the shutdown path.
#ifndef SERVER_ADMISSION_H_
#define SERVER_ADMISSION_H_

#include <cstdint>
#include <string>

#include "absl/base/thread_annotations.h"
#include "absl/container/btree_map.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "bandit/server/v1/server_config.pb.h"
#include "server/clock.h"

namespace server {

// What a call is, for its in-flight bound.
enum class RpcClass : int {
  kChoose = 0,  // Choose
  kRewards,     // Reward, Activate (unary)
  kStream,      // RewardStream (open streams)
  kOther,       // model admin, reports, export, import, Drain
  kNumClasses
};
// "Choose", "Reward/Activate", ...: for messages.
const char* RpcClassName(RpcClass c);
// "choose", "rewards", "streams", "other": the class label of the admission metrics.
const char* RpcClassLabel(RpcClass c);
// The ServerConfig field bounding the class ("max_inflight_choose", ...): named in refusals and
// the limit label of the admission metrics.
const char* RpcClassLimitField(RpcClass c);

// The in-flight bound of each class; every one >= 1. Defaults: those of ServerConfig.
struct AdmissionLimits {
  int64_t choose = 64;
  int64_t rewards = 64;
  int64_t streams = 64;
  int64_t other = 64;
  // Queueing-delay admission of Choose and Reward/Activate (see the top of this file): with at
  // least `delay_floor` (>= 1) calls of the class in flight, a new one is refused when the
  // class has throughput x target calls in flight or its oldest call in flight was admitted
  // more than kStallFactor x `delay_target_us` ago. 0: off (the counts only).
  int64_t delay_target_us = 20000;
  int64_t delay_floor = 8;
};
AdmissionLimits AdmissionLimitsOf(const bandit::server::v1::ServerConfig& config);

// The delay rule's stall: the oldest call in flight older than this many times the target.
inline constexpr int64_t kStallFactor = 5;

// std::chrono::steady_clock in microseconds: Admission's default clock.
int64_t MonotonicMicros();

class Admission {
 public:
  // A held in-flight slot; released when destroyed (or moved from and the target destroyed).
  class Ticket {
   public:
    Ticket() = default;  // holds nothing
    Ticket(Ticket&& other) noexcept
        : owner_(other.owner_), class_(other.class_), seq_(other.seq_) {
      other.owner_ = nullptr;
    }
    Ticket& operator=(Ticket&& other) noexcept;
    Ticket(const Ticket&) = delete;
    Ticket& operator=(const Ticket&) = delete;
    ~Ticket() { Release(); }
    bool held() const { return owner_ != nullptr; }

   private:
    friend class Admission;
    Ticket(Admission* owner, RpcClass c, uint64_t seq) : owner_(owner), class_(c), seq_(seq) {}
    void Release();
    Admission* owner_ = nullptr;
    RpcClass class_ = RpcClass::kOther;
    uint64_t seq_ = 0;  // the call's entry in its class's admission times (delay classes)
  };

  // `now_us` is a monotonic clock in microseconds (any epoch), read under the lock on each
  // Admit; tests pass a ManualClock.
  explicit Admission(const AdmissionLimits& limits, Clock now_us = MonotonicMicros);
  Admission(const Admission&) = delete;
  Admission& operator=(const Admission&) = delete;
  // REQUIRES: no Ticket outstanding.
  ~Admission() = default;

  // A slot of class `c`. Errors: UNAVAILABLE once StartDraining was called ("the server is
  // shutting down ..."); RESOURCE_EXHAUSTED when `c` already has its limit of calls in flight,
  // naming the limit's config field and telling the client to back off (the call did nothing,
  // so it is safe to retry); RESOURCE_EXHAUSTED also, for Choose and Reward/Activate with the
  // delay rule on, when at least delay_floor calls of the class are in flight and either
  // delay_limit(c) are, or the oldest was admitted more than kStallFactor x delay_target_us
  // ago; the message
  // names admission_delay_target_us and the limit or the age.
  absl::StatusOr<Ticket> Admit(RpcClass c);

  // From now on Admit answers UNAVAILABLE. Idempotent.
  void StartDraining();
  bool draining() const;
  // Blocks until no Ticket is held or `deadline` passes; true if idle.
  bool WaitIdle(absl::Time deadline) const;

  // The configured bound of `c`.
  int64_t limit(RpcClass c) const { return LimitOf(c); }
  int64_t in_flight(RpcClass c) const;
  // Calls refused with RESOURCE_EXHAUSTED (resp. UNAVAILABLE while draining) so far; shed()
  // counts both rules, shed_for_delay() those of the delay rule alone.
  int64_t shed(RpcClass c) const;
  int64_t shed_for_delay(RpcClass c) const;
  // Whether the delay rule applies to `c` (on, and c is Choose or Reward/Activate).
  bool delay_rule(RpcClass c) const;
  // The in-flight bound the delay rule derives for `c`: max(delay_floor, ceil(throughput x
  // target)), or the count limit while no throughput was measured (or the rule is off).
  int64_t delay_limit(RpcClass c) const;
  int64_t refused_draining() const;

 private:
  // A throughput window of a delay class: completions since `start_us`, whether the class had
  // a call in flight all along and whether it refused a call (only windows with both measure
  // what it can serve).
  struct Throughput {
    int64_t start_us = 0;
    int64_t completed = 0;
    bool busy = false;
    bool refused = false;
    double per_us = 0;  // estimate, calls per microsecond; 0: none yet
  };
  static constexpr int64_t kThroughputWindowUs = 100000;

  int64_t LimitOf(RpcClass c) const;
  int64_t DelayLimitLocked(int i) const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Release(RpcClass c, uint64_t seq);
  bool IdleLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return total_in_flight_ == 0; }

  static constexpr int kClasses = static_cast<int>(RpcClass::kNumClasses);

  const AdmissionLimits limits_;
  const Clock now_us_;
  mutable absl::Mutex mu_;
  // Admission time of each call in flight of a delay class, by admission sequence number: the
  // first entry is the oldest (the clock is monotonic and read under mu_).
  absl::btree_map<uint64_t, int64_t> admitted_at_[kClasses] ABSL_GUARDED_BY(mu_);
  uint64_t next_seq_ ABSL_GUARDED_BY(mu_) = 1;
  int64_t shed_for_delay_[kClasses] ABSL_GUARDED_BY(mu_) = {};
  Throughput throughput_[kClasses] ABSL_GUARDED_BY(mu_);
  int64_t in_flight_[static_cast<int>(RpcClass::kNumClasses)] ABSL_GUARDED_BY(mu_) = {};
  int64_t total_in_flight_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t shed_[static_cast<int>(RpcClass::kNumClasses)] ABSL_GUARDED_BY(mu_) = {};
  int64_t refused_draining_ ABSL_GUARDED_BY(mu_) = 0;
  bool draining_ ABSL_GUARDED_BY(mu_) = false;
};

}  // namespace server

#endif  // SERVER_ADMISSION_H_
