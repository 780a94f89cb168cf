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
// No gRPC here: the adapter (server/grpc_service.cc) converts the statuses once.
//
// Threading: thread-safe; Admit and Ticket release from any thread (gRPC's callback threads),
// StartDraining and WaitIdle from the shutdown path.
#ifndef SERVER_ADMISSION_H_
#define SERVER_ADMISSION_H_

#include <cstdint>
#include <string>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "bandit/server/v1/server_config.pb.h"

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
};
AdmissionLimits AdmissionLimitsOf(const bandit::server::v1::ServerConfig& config);

class Admission {
 public:
  // A held in-flight slot; released when destroyed (or moved from and the target destroyed).
  class Ticket {
   public:
    Ticket() = default;  // holds nothing
    Ticket(Ticket&& other) noexcept : owner_(other.owner_), class_(other.class_) {
      other.owner_ = nullptr;
    }
    Ticket& operator=(Ticket&& other) noexcept;
    Ticket(const Ticket&) = delete;
    Ticket& operator=(const Ticket&) = delete;
    ~Ticket() { Release(); }
    bool held() const { return owner_ != nullptr; }

   private:
    friend class Admission;
    Ticket(Admission* owner, RpcClass c) : owner_(owner), class_(c) {}
    void Release();
    Admission* owner_ = nullptr;
    RpcClass class_ = RpcClass::kOther;
  };

  explicit Admission(const AdmissionLimits& limits);
  Admission(const Admission&) = delete;
  Admission& operator=(const Admission&) = delete;
  // REQUIRES: no Ticket outstanding.
  ~Admission() = default;

  // A slot of class `c`. Errors: UNAVAILABLE once StartDraining was called ("the server is
  // shutting down ..."); RESOURCE_EXHAUSTED when `c` already has its limit of calls in flight,
  // naming the limit's config field and telling the client to back off (the call did nothing,
  // so it is safe to retry).
  absl::StatusOr<Ticket> Admit(RpcClass c);

  // From now on Admit answers UNAVAILABLE. Idempotent.
  void StartDraining();
  bool draining() const;
  // Blocks until no Ticket is held or `deadline` passes; true if idle.
  bool WaitIdle(absl::Time deadline) const;

  // The configured bound of `c`.
  int64_t limit(RpcClass c) const { return LimitOf(c); }
  int64_t in_flight(RpcClass c) const;
  // Calls refused with RESOURCE_EXHAUSTED (resp. UNAVAILABLE while draining) so far.
  int64_t shed(RpcClass c) const;
  int64_t refused_draining() const;

 private:
  int64_t LimitOf(RpcClass c) const;
  void Release(RpcClass c);
  bool IdleLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return total_in_flight_ == 0; }

  const AdmissionLimits limits_;
  mutable absl::Mutex mu_;
  int64_t in_flight_[static_cast<int>(RpcClass::kNumClasses)] ABSL_GUARDED_BY(mu_) = {};
  int64_t total_in_flight_ ABSL_GUARDED_BY(mu_) = 0;
  int64_t shed_[static_cast<int>(RpcClass::kNumClasses)] ABSL_GUARDED_BY(mu_) = {};
  int64_t refused_draining_ ABSL_GUARDED_BY(mu_) = 0;
  bool draining_ ABSL_GUARDED_BY(mu_) = false;
};

}  // namespace server

#endif  // SERVER_ADMISSION_H_
