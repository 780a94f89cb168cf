#include "server/replicated/log_clock.h"

#include <algorithm>

#include "absl/strings/str_cat.h"

namespace server::replicated {

LogClock::LogClock(const LogClockOptions& options) : options_(options) {}

int64_t LogClock::EffectiveTime(const LogRecord& record) const {
  if (record.stored_us <= 0) return record.publisher_us;
  return std::min(record.publisher_us, record.stored_us + options_.max_publisher_lead_us);
}

void LogClock::Finalise(const std::string& id, Outcome outcome) {
  outcomes_[id] = Finalised{outcome, clock_us_};
  by_finalised_.emplace(std::make_pair(clock_us_, finalisations_++), id);
}

void LogClock::ForgetOldOutcomes() {
  while (!by_finalised_.empty() &&
         by_finalised_.begin()->first.first + options_.outcome_retention_us < clock_us_) {
    auto it = by_finalised_.begin();
    auto outcome = outcomes_.find(it->second);
    // A re-used id finalised again later has a newer entry: only that one may erase it.
    if (outcome != outcomes_.end() && outcome->second.at_us == it->first.first) {
      outcomes_.erase(outcome);
    }
    by_finalised_.erase(it);
  }
}

absl::StatusOr<Applied> LogClock::Apply(const LogRecord& record) {
  if (record.sequence <= last_sequence_) {
    return absl::InvalidArgumentError(absl::StrCat("log record sequence ", record.sequence,
                                                   " does not follow ", last_sequence_));
  }
  if (record.kind != RecordKind::kTick && record.event_id.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat("log record ", record.sequence, ": event_id is empty"));
  }
  if (record.kind == RecordKind::kDecision && record.reward_window_us <= 0) {
    return absl::InvalidArgumentError(absl::StrCat("log record ", record.sequence, " (decision ",
                                                   record.event_id,
                                                   "): reward_window_us must be positive"));
  }
  last_sequence_ = record.sequence;
  clock_us_ = std::max(clock_us_, EffectiveTime(record));

  Applied applied;
  applied.sequence = record.sequence;
  applied.clock_us = clock_us_;
  // Expiries due at the new clock come first: they are "earlier" than this record.
  while (!by_deadline_.empty() && by_deadline_.begin()->first.first <= clock_us_) {
    auto it = by_deadline_.begin();
    applied.expired.push_back(Expiry{it->second, it->first.second, it->first.first});
    open_.erase(it->second);
    Finalise(it->second, Outcome::kExpired);
    by_deadline_.erase(it);
  }
  // Forgetting, like expiry, happens as the clock moves, before the record is judged.
  ForgetOldOutcomes();

  switch (record.kind) {
    case RecordKind::kTick:
      applied.verdict = Verdict::kNone;
      break;
    case RecordKind::kDecision: {
      if (open_.contains(record.event_id) || outcomes_.contains(record.event_id)) {
        applied.verdict = Verdict::kDuplicate;
        break;
      }
      const int64_t deadline = clock_us_ + record.reward_window_us;
      open_.emplace(record.event_id, Open{record.sequence, deadline});
      by_deadline_.emplace(std::make_pair(deadline, record.sequence), record.event_id);
      applied.verdict = Verdict::kAccepted;
      applied.deadline_us = deadline;
      break;
    }
    case RecordKind::kReward: {
      if (auto open = open_.find(record.event_id); open != open_.end()) {
        by_deadline_.erase(std::make_pair(open->second.deadline_us, open->second.sequence));
        open_.erase(open);
        Finalise(record.event_id, Outcome::kRewarded);
        applied.verdict = Verdict::kAccepted;
        break;
      }
      auto done = outcomes_.find(record.event_id);
      if (done == outcomes_.end()) {
        applied.verdict = Verdict::kUnknown;
      } else {
        applied.verdict =
            done->second.outcome == Outcome::kRewarded ? Verdict::kDuplicate : Verdict::kLate;
      }
      break;
    }
  }
  return applied;
}

bool operator==(const LogClock& a, const LogClock& b) {
  if (a.clock_us_ != b.clock_us_ || a.last_sequence_ != b.last_sequence_ ||
      a.by_deadline_ != b.by_deadline_ || a.by_finalised_ != b.by_finalised_ ||
      a.finalisations_ != b.finalisations_ || a.outcomes_.size() != b.outcomes_.size()) {
    return false;
  }
  for (const auto& [id, f] : a.outcomes_) {
    auto it = b.outcomes_.find(id);
    if (it == b.outcomes_.end() || it->second.outcome != f.outcome || it->second.at_us != f.at_us) {
      return false;
    }
  }
  return true;
}

}  // namespace server::replicated
