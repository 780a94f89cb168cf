#include "server/admission.h"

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

AdmissionLimits AdmissionLimitsOf(const bandit::server::v1::ServerConfig& c) {
  AdmissionLimits l;
  l.choose = c.max_inflight_choose();
  l.rewards = c.max_inflight_rewards();
  l.streams = c.max_reward_streams();
  l.other = c.max_inflight_other();
  return l;
}

Admission::Ticket& Admission::Ticket::operator=(Ticket&& other) noexcept {
  if (this != &other) {
    Release();
    owner_ = other.owner_;
    class_ = other.class_;
    other.owner_ = nullptr;
  }
  return *this;
}

void Admission::Ticket::Release() {
  if (owner_ != nullptr) owner_->Release(class_);
  owner_ = nullptr;
}

Admission::Admission(const AdmissionLimits& limits) : limits_(limits) {}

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
    ++shed_[i];
    return absl::ResourceExhaustedError(
        absl::StrCat(RpcClassLimitField(c), " (", limit, ") ", RpcClassName(c),
                     " calls are in flight: the server is past capacity; retry with backoff"));
  }
  ++in_flight_[i];
  ++total_in_flight_;
  return Ticket(this, c);
}

void Admission::Release(RpcClass c) {
  absl::MutexLock lock(&mu_);
  --in_flight_[Index(c)];
  --total_in_flight_;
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

int64_t Admission::refused_draining() const {
  absl::MutexLock lock(&mu_);
  return refused_draining_;
}

}  // namespace server
