// Verdicts and expiry as a pure function of the replicated log (server/replicated/README.md).
//
// With one embedded log, a reward's verdict and a decision's expiry are decided at append time
// under one mutex against one clock (server/event_log.h). With several replicas consuming one
// JetStream stream, no replica's own clock may decide anything: two replicas would disagree
// about a reward that arrived near its deadline. So the log carries its own time:
//
//   - every record carries a timestamp written by its publisher (and the stream's store time);
//   - the log clock at a position is the maximum effective timestamp of the records up to and
//     including it: monotone, and the same at that position on every replica;
//   - periodic TICK records advance it while traffic is idle (every replica publishes them
//     with message id "tick:<period number>", so the stream keeps one per period);
//   - a decision's deadline is the log clock at its position plus its reward window;
//   - when a record moves the log clock to T, every open decision with deadline <= T expires
//     *before* that record is applied; then the record is applied against the updated state.
//
// Consequently a reward and the expiry of its decision are ordered by log position alone: a
// reward applied while the log clock is below the deadline is accepted, one applied after the
// clock reached it is late, whatever the wall clocks of the replicas applying them.
//
// Effective timestamp: a publisher's clock running ahead would expire everything early, so a
// record's publisher timestamp counts at most `max_publisher_lead_us` beyond the time the
// stream stored it (the stream leader's clock, also in the log). Both are in the record, so
// the clamp is as deterministic as the rest.
//
// LogClock is a value type: copying it is a snapshot (a replica that restores the state at
// position k and applies the rest reaches the same verdicts as one that applied everything).
//
// Threading: not thread-safe; one applier thread, like the learner.
#ifndef SERVER_REPLICATED_LOG_CLOCK_H_
#define SERVER_REPLICATED_LOG_CLOCK_H_

#include <cstdint>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "absl/container/flat_hash_map.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace server::replicated {

enum class RecordKind { kDecision, kReward, kTick };

// One record of the log as the state machine needs it.
struct LogRecord {
  uint64_t sequence = 0;  // stream sequence; strictly increasing in apply order
  RecordKind kind = RecordKind::kTick;
  std::string event_id;            // decision and reward; empty for a tick
  int64_t publisher_us = 0;        // the publisher's wall clock, microseconds since the epoch
  int64_t stored_us = 0;           // the stream's store time; 0: unknown (no clamp)
  int64_t reward_window_us = 0;    // decision: its model's reward window (> 0)
};

enum class Verdict {
  kAccepted,   // decision: opened; reward: accepted (the decision is finalised with it)
  kDuplicate,  // decision: this event id is already in the log; reward: already rewarded
  kLate,       // reward: its decision expired before this position
  kUnknown,    // reward: no decision with this id in the log prefix (or retention forgot it)
  kNone,       // tick
};

// A decision that expired without a reward.
struct Expiry {
  std::string event_id;
  uint64_t decision_sequence = 0;
  int64_t deadline_us = 0;
};

// What applying one record did.
struct Applied {
  uint64_t sequence = 0;
  int64_t clock_us = 0;          // the log clock at this position
  std::vector<Expiry> expired;   // expiries due at clock_us, applied before the record, in
                                 // (deadline, decision sequence) order
  Verdict verdict = Verdict::kNone;
  int64_t deadline_us = 0;       // decision accepted: its deadline
};

struct LogClockOptions {
  // How far (microseconds) a publisher's timestamp may run ahead of the stream's store time
  // and still count; beyond it the store time + this lead is used. Default 5 s.
  int64_t max_publisher_lead_us = 5'000'000;
  // How long (log-clock microseconds) a finalised decision's outcome is remembered, so later
  // rewards are "duplicate" or "late" rather than "unknown"; forgotten once the log clock is
  // more than this past its finalisation (before the record that moved the clock is judged).
  // Default 7 days (the decision log's retention).
  int64_t outcome_retention_us = 7LL * 86'400 * 1'000'000;
};

class LogClock {
 public:
  explicit LogClock(const LogClockOptions& options = LogClockOptions());

  // Applies the next record. Errors (state unchanged): INVALID_ARGUMENT when the sequence does
  // not increase, a decision or reward has no event id, or a decision's reward window is not
  // positive.
  absl::StatusOr<Applied> Apply(const LogRecord& record);

  int64_t clock_us() const { return clock_us_; }
  uint64_t last_sequence() const { return last_sequence_; }
  size_t open_decisions() const { return open_.size(); }
  size_t remembered_outcomes() const { return outcomes_.size(); }

  friend bool operator==(const LogClock& a, const LogClock& b);

 private:
  enum class Outcome { kRewarded, kExpired };
  struct Open {
    uint64_t sequence;
    int64_t deadline_us;
  };
  struct Finalised {
    Outcome outcome;
    int64_t at_us;  // log clock when finalised
  };
  int64_t EffectiveTime(const LogRecord& record) const;
  void Finalise(const std::string& id, Outcome outcome);
  void ForgetOldOutcomes();

  LogClockOptions options_;
  int64_t clock_us_ = 0;
  uint64_t last_sequence_ = 0;
  absl::flat_hash_map<std::string, Open> open_;
  // Open decisions by (deadline, sequence): the expiry order.
  std::map<std::pair<int64_t, uint64_t>, std::string> by_deadline_;
  absl::flat_hash_map<std::string, Finalised> outcomes_;
  // Finalised ids by (finalise time, sequence of finalisation): the forgetting order.
  std::map<std::pair<int64_t, uint64_t>, std::string> by_finalised_;
  uint64_t finalisations_ = 0;
};

}  // namespace server::replicated

#endif  // SERVER_REPLICATED_LOG_CLOCK_H_
