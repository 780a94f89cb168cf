// Time as the server sees it: microseconds since the Unix epoch, from an injectable source so
// tests drive reward windows, expiry and retention without real time.
//
// Threading: a Clock must be callable from any thread.
#ifndef SERVER_CLOCK_H_
#define SERVER_CLOCK_H_

#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>

namespace server {

using Clock = std::function<int64_t()>;

inline int64_t WallClockMicros() {
  return std::chrono::duration_cast<std::chrono::microseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

// A clock tests set and advance by hand. Thread-safe.
class ManualClock {
 public:
  explicit ManualClock(int64_t start_us = 1'700'000'000'000'000) : now_us_(start_us) {}
  int64_t Now() const { return now_us_.load(); }
  void Advance(int64_t us) { now_us_.fetch_add(us); }
  void Set(int64_t us) { now_us_.store(us); }
  // A Clock reading this one; `this` must outlive it.
  Clock AsClock() const {
    return [this] { return Now(); };
  }

 private:
  std::atomic<int64_t> now_us_;
};

}  // namespace server

#endif  // SERVER_CLOCK_H_
