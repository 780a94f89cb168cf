#include "server/admission.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <string>
#include <utility>

#include "absl/strings/str_cat.h"

namespace server {
namespace {

int Index(RpcClass c) { return static_cast<int>(c); }

}  // namespace

const char* RpcClassLimitField(RpcClass c) {
  switch (c) {
    case RpcClass::kChoose:
      return "max_inflight_choose";
    case RpcClass::kRewards:
      return "max_inflight_rewards";
    case RpcClass::kStream:
      return "max_reward_streams";
    case RpcClass::kOther:
    case RpcClass::kNumClasses:
      break;
  }
  return "max_inflight_other";
}

const char* RpcClassLabel(RpcClass c) {
  switch (c) {
    case RpcClass::kChoose:
      return "choose";
    case RpcClass::kRewards:
      return "rewards";
    case RpcClass::kStream:
      return "streams";
    case RpcClass::kOther:
    case RpcClass::kNumClasses:
      break;
  }
  return "other";
}

const char* RpcClassName(RpcClass c) {
  switch (c) {
    case RpcClass::kChoose:
      return "Choose";
    case RpcClass::kRewards:
      return "Reward/Activate";
    case RpcClass::kStream:
      return "RewardStream";
    case RpcClass::kOther:
    case RpcClass::kNumClasses:
      break;
  }
  return "admin/report";
}

int64_t MonotonicMicros() {
  return std::chrono::duration_cast<std::chrono::microseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

AdmissionLimits AdmissionLimitsOf(const bandit::server::v1::ServerConfig& c) {
  AdmissionLimits l;
  l.choose = c.max_inflight_choose();
  l.rewards = c.max_inflight_rewards();
  l.streams = c.max_reward_streams();
  l.other = c.max_inflight_other();
  l.delay_target_us = c.admission_delay_target_us();
  l.delay_floor = c.admission_delay_floor();
  return l;
}

Admission::Ticket& Admission::Ticket::operator=(Ticket&& other) noexcept {
  if (this != &other) {
    Release();
    owner_ = other.owner_;
    class_ = other.class_;
    seq_ = other.seq_;
    other.owner_ = nullptr;
  }
  return *this;
}

void Admission::Ticket::Release() {
  if (owner_ != nullptr) owner_->Release(class_, seq_);
  owner_ = nullptr;
}

Admission::Admission(const AdmissionLimits& limits, Clock now_us)
    : limits_(limits), now_us_(std::move(now_us)) {}

bool Admission::delay_rule(RpcClass c) const {
  return limits_.delay_target_us > 0 && (c == RpcClass::kChoose || c == RpcClass::kRewards);
}

int64_t Admission::LimitOf(RpcClass c) const {
  switch (c) {
    case RpcClass::kChoose:
      return limits_.choose;
    case RpcClass::kRewards:
      return limits_.rewards;
    case RpcClass::kStream:
      return limits_.streams;
    case RpcClass::kOther:
    case RpcClass::kNumClasses:
      break;
  }
  return limits_.other;
}

absl::StatusOr<Admission::Ticket> Admission::Admit(RpcClass c) {
  const int i = Index(c);
  const int64_t limit = LimitOf(c);
  absl::MutexLock lock(&mu_);
  if (draining_) {
    ++refused_draining_;
    return absl::UnavailableError(
        "the server is shutting down (health is NOT_SERVING); retry on another replica");
  }
  if (in_flight_[i] >= limit) {
    throughput_[i].refused = true;
    ++shed_[i];
    return absl::ResourceExhaustedError(
        absl::StrCat(RpcClassLimitField(c), " (", limit, ") ", RpcClassName(c),
                     " calls are in flight: the server is past capacity; retry with backoff"));
  }
  uint64_t seq = 0;
  if (delay_rule(c)) {
    const int64_t now = now_us_();
    if (in_flight_[i] >= limits_.delay_floor) {
      const int64_t delay_limit = DelayLimitLocked(i);
      const int64_t oldest_age_us = now - admitted_at_[i].begin()->second;
      if (in_flight_[i] >= delay_limit || oldest_age_us > kStallFactor * limits_.delay_target_us) {
        throughput_[i].refused = true;
        ++shed_[i];
        ++shed_for_delay_[i];
        const std::string why =
            in_flight_[i] >= delay_limit
                ? absl::StrCat(in_flight_[i], " ", RpcClassName(c),
                               " calls are in flight, what it serves in that time (",
                               delay_limit, ")")
                : absl::StrCat("the oldest of ", in_flight_[i], " ", RpcClassName(c),
                               " calls in flight was admitted ", oldest_age_us, " us ago");
        return absl::ResourceExhaustedError(
            absl::StrCat("admission_delay_target_us (", limits_.delay_target_us, "): ", why,
                         ": calls are queueing, the server is past capacity; retry with backoff"));
      }
    }
    if (in_flight_[i] == 0) {
      // Idle until now: a new window, busy from here.
      throughput_[i].start_us = now;
      throughput_[i].completed = 0;
      throughput_[i].busy = true;
      throughput_[i].refused = false;
    }
    seq = next_seq_++;
    admitted_at_[i].emplace_hint(admitted_at_[i].end(), seq, now);
  }
  ++in_flight_[i];
  ++total_in_flight_;
  return Ticket(this, c, seq);
}

int64_t Admission::DelayLimitLocked(int i) const {
  const double per_us = throughput_[i].per_us;
  if (per_us <= 0) return LimitOf(static_cast<RpcClass>(i));
  const double calls = std::ceil(per_us * static_cast<double>(limits_.delay_target_us));
  return std::max<int64_t>(limits_.delay_floor,
                           calls >= 1e15 ? int64_t{1'000'000'000'000'000} : static_cast<int64_t>(calls));
}

int64_t Admission::delay_limit(RpcClass c) const {
  absl::MutexLock lock(&mu_);
  if (!delay_rule(c)) return LimitOf(c);
  return std::min(LimitOf(c), DelayLimitLocked(Index(c)));
}

void Admission::Release(RpcClass c, uint64_t seq) {
  const int i = Index(c);
  absl::MutexLock lock(&mu_);
  --in_flight_[i];
  --total_in_flight_;
  if (seq == 0) return;
  admitted_at_[i].erase(seq);
  const int64_t now = now_us_();
  Throughput& t = throughput_[i];
  ++t.completed;
  const int64_t elapsed = now - t.start_us;
  if (elapsed >= kThroughputWindowUs) {
    // Only a window in which the class was never idle and refused calls shows what it can
    // serve; at lower load the completions are just the arrivals, and a limit derived from them
    // would shed on the first hiccup. The estimate is kept between such windows (the capacity
    // did not change because the load went away).
    if (t.busy && t.refused) {
      const double sample = static_cast<double>(t.completed) / static_cast<double>(elapsed);
      // Half weight: follows a change of capacity within a few windows; one noisy window moves
      // the limit by half its error.
      t.per_us = t.per_us > 0 ? 0.5 * t.per_us + 0.5 * sample : sample;
    }
    t.start_us = now;
    t.completed = 0;
    t.busy = in_flight_[i] > 0;
    t.refused = false;
  }
  if (in_flight_[i] == 0) t.busy = false;
}

void Admission::StartDraining() {
  absl::MutexLock lock(&mu_);
  draining_ = true;
}

bool Admission::draining() const {
  absl::MutexLock lock(&mu_);
  return draining_;
}

bool Admission::WaitIdle(absl::Time deadline) const {
  absl::MutexLock lock(&mu_);
  return mu_.AwaitWithDeadline(absl::Condition(this, &Admission::IdleLocked), deadline);
}

int64_t Admission::in_flight(RpcClass c) const {
  absl::MutexLock lock(&mu_);
  return in_flight_[Index(c)];
}

int64_t Admission::shed(RpcClass c) const {
  absl::MutexLock lock(&mu_);
  return shed_[Index(c)];
}

int64_t Admission::shed_for_delay(RpcClass c) const {
  absl::MutexLock lock(&mu_);
  return shed_for_delay_[Index(c)];
}

int64_t Admission::refused_draining() const {
  absl::MutexLock lock(&mu_);
  return refused_draining_;
}

}  // namespace server
