// server/replicated/log_clock.h: verdicts and expiries as a pure function of the log. Checked
// against a brute-force reference that recomputes every verdict from the log prefix alone, and
// across replicas that apply the same log in different batches, at different times, one of them
// from a snapshot taken halfway.
#include "server/replicated/log_clock.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <map>
#include <random>
#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "tests/testutil/status_matchers.h"

namespace server::replicated {
namespace {

using testutil::IsOk;
using testutil::StatusIs;

constexpr int64_t kT0 = 1'700'000'000'000'000;  // some wall-clock time, microseconds

LogRecord Decision(uint64_t seq, const std::string& id, int64_t ts, int64_t window) {
  return LogRecord{seq, RecordKind::kDecision, id, ts, 0, window};
}
LogRecord Reward(uint64_t seq, const std::string& id, int64_t ts) {
  return LogRecord{seq, RecordKind::kReward, id, ts, 0, 0};
}
LogRecord Tick(uint64_t seq, int64_t ts) { return LogRecord{seq, RecordKind::kTick, "", ts, 0, 0}; }

Applied MustApply(LogClock& clock, const LogRecord& record) {
  absl::StatusOr<Applied> applied = clock.Apply(record);
  EXPECT_THAT(applied, IsOk());
  return applied.ok() ? *applied : Applied{};
}

std::vector<std::string> ExpiredIds(const Applied& a) {
  std::vector<std::string> ids;
  for (const Expiry& e : a.expired) ids.push_back(e.event_id);
  return ids;
}

TEST(LogClockTest, ClockIsTheRunningMaximumOfTimestamps) {
  LogClock clock;
  EXPECT_EQ(MustApply(clock, Tick(1, kT0 + 100)).clock_us, kT0 + 100);
  // A publisher whose clock is behind does not move the log clock back.
  EXPECT_EQ(MustApply(clock, Tick(2, kT0 + 50)).clock_us, kT0 + 100);
  EXPECT_EQ(MustApply(clock, Tick(3, kT0 + 200)).clock_us, kT0 + 200);
}

TEST(LogClockTest, PublisherRunningAheadOfTheStoreCountsOnlyUpToTheAllowedLead) {
  LogClockOptions options;
  options.max_publisher_lead_us = 1'000'000;
  LogClock clock(options);
  LogRecord ahead = Tick(1, kT0 + 3'600'000'000);  // an hour ahead
  ahead.stored_us = kT0;
  EXPECT_EQ(MustApply(clock, ahead).clock_us, kT0 + 1'000'000);
  LogRecord behind = Tick(2, kT0 + 500'000);  // within the lead: its own time counts
  behind.stored_us = kT0 + 900'000;
  EXPECT_EQ(MustApply(clock, behind).clock_us, kT0 + 1'000'000);
}

TEST(LogClockTest, DecisionExpiresWhenTheLogClockReachesItsDeadline) {
  LogClock clock;
  const Applied d = MustApply(clock, Decision(1, "e1", kT0, 500));
  EXPECT_EQ(d.verdict, Verdict::kAccepted);
  EXPECT_EQ(d.deadline_us, kT0 + 500);
  EXPECT_TRUE(MustApply(clock, Tick(2, kT0 + 499)).expired.empty());
  EXPECT_EQ(clock.open_decisions(), 1u);
  const Applied t = MustApply(clock, Tick(3, kT0 + 500));
  ASSERT_EQ(t.expired.size(), 1u);
  EXPECT_EQ(t.expired[0].event_id, "e1");
  EXPECT_EQ(t.expired[0].decision_sequence, 1u);
  EXPECT_EQ(t.expired[0].deadline_us, kT0 + 500);
  EXPECT_EQ(clock.open_decisions(), 0u);
}

TEST(LogClockTest, RewardVerdictsComeFromTheLogPrefix) {
  LogClock clock;
  EXPECT_EQ(MustApply(clock, Decision(1, "a", kT0, 1000)).verdict, Verdict::kAccepted);
  EXPECT_EQ(MustApply(clock, Decision(2, "b", kT0, 1000)).verdict, Verdict::kAccepted);
  EXPECT_EQ(MustApply(clock, Decision(3, "a", kT0 + 1, 1000)).verdict, Verdict::kDuplicate);
  EXPECT_EQ(MustApply(clock, Reward(4, "a", kT0 + 10)).verdict, Verdict::kAccepted);
  EXPECT_EQ(MustApply(clock, Reward(5, "a", kT0 + 20)).verdict, Verdict::kDuplicate);
  EXPECT_EQ(MustApply(clock, Reward(6, "nope", kT0 + 30)).verdict, Verdict::kUnknown);
  // "b" expires at its deadline, before the record that moved the clock there.
  const Applied late = MustApply(clock, Reward(7, "b", kT0 + 1000));
  EXPECT_THAT(ExpiredIds(late), testing::ElementsAre("b"));
  EXPECT_EQ(late.verdict, Verdict::kLate);
  // A rewarded decision never expires.
  EXPECT_TRUE(MustApply(clock, Tick(8, kT0 + 5000)).expired.empty());
  EXPECT_EQ(MustApply(clock, Reward(9, "b", kT0 + 5000)).verdict, Verdict::kLate);
}

TEST(LogClockTest, RewardVersusExpiryIsDecidedByLogPosition) {
  // The same three records; only the order of the reward and the tick past the deadline differs
  // (two publishers racing: whichever the stream stored first wins, on every replica).
  const LogRecord decision = Decision(1, "e", kT0, 1000);
  {
    LogClock clock;
    MustApply(clock, decision);
    const Applied reward = MustApply(clock, Reward(2, "e", kT0 + 999));
    const Applied tick = MustApply(clock, Tick(3, kT0 + 1000));
    EXPECT_EQ(reward.verdict, Verdict::kAccepted);
    EXPECT_TRUE(tick.expired.empty());
  }
  {
    LogClock clock;
    MustApply(clock, decision);
    const Applied tick = MustApply(clock, Tick(2, kT0 + 1000));
    const Applied reward = MustApply(clock, Reward(3, "e", kT0 + 999));
    EXPECT_THAT(ExpiredIds(tick), testing::ElementsAre("e"));
    EXPECT_EQ(reward.verdict, Verdict::kLate);
  }
  // A reward published before the deadline by a slow publisher is still late when the log
  // clock had passed the deadline at its position: the log decides, not the publisher.
  {
    LogClock clock;
    MustApply(clock, decision);
    MustApply(clock, Decision(2, "other", kT0 + 1500, 1000));
    EXPECT_EQ(MustApply(clock, Reward(3, "e", kT0 + 10)).verdict, Verdict::kLate);
  }
}

TEST(LogClockTest, ExpiriesDueTogetherComeInDeadlineThenSequenceOrder) {
  LogClock clock;
  MustApply(clock, Decision(1, "late-deadline", kT0, 300));
  MustApply(clock, Decision(2, "x", kT0, 100));
  MustApply(clock, Decision(3, "y", kT0, 100));
  const Applied t = MustApply(clock, Tick(4, kT0 + 1000));
  EXPECT_THAT(ExpiredIds(t), testing::ElementsAre("x", "y", "late-deadline"));
}

TEST(LogClockTest, OutcomesAreForgottenAfterTheirRetention) {
  LogClockOptions options;
  options.outcome_retention_us = 10'000;
  LogClock clock(options);
  MustApply(clock, Decision(1, "e", kT0, 100));
  MustApply(clock, Reward(2, "e", kT0 + 50));
  EXPECT_EQ(MustApply(clock, Reward(3, "e", kT0 + 10'050)).verdict, Verdict::kDuplicate);
  EXPECT_EQ(MustApply(clock, Reward(4, "e", kT0 + 10'051)).verdict, Verdict::kUnknown);
  EXPECT_EQ(clock.remembered_outcomes(), 0u);
}

TEST(LogClockTest, InvalidRecordsAreRefusedAndChangeNothing) {
  LogClock clock;
  MustApply(clock, Decision(5, "e", kT0, 100));
  const LogClock before = clock;
  EXPECT_THAT(clock.Apply(Tick(5, kT0 + 1000)),
              StatusIs(absl::StatusCode::kInvalidArgument, testing::HasSubstr("sequence 5")));
  EXPECT_THAT(clock.Apply(Reward(6, "", kT0)),
              StatusIs(absl::StatusCode::kInvalidArgument, testing::HasSubstr("event_id")));
  EXPECT_THAT(clock.Apply(Decision(6, "f", kT0, 0)),
              StatusIs(absl::StatusCode::kInvalidArgument, testing::HasSubstr("reward_window")));
  EXPECT_TRUE(clock == before);
}

// A random log as three publishers with skewed, jittery clocks would write it: decisions with
// different windows, rewards (some for unknown ids, some repeated, some near the deadline),
// ticks. Fixed seed.
std::vector<LogRecord> RandomLog(uint32_t seed, int n) {
  std::mt19937_64 rng(seed);
  const int64_t skew[3] = {-2'000'000, 0, 1'500'000};
  std::vector<LogRecord> log;
  std::vector<std::string> ids;
  int64_t now = kT0;
  for (int i = 0; i < n; ++i) {
    now += std::uniform_int_distribution<int64_t>(0, 300'000)(rng);
    const int publisher = static_cast<int>(rng() % 3);
    const int64_t ts = now + skew[publisher] +
                       std::uniform_int_distribution<int64_t>(-200'000, 200'000)(rng);
    const uint64_t seq = static_cast<uint64_t>(i) + 1;
    const int what = static_cast<int>(rng() % 10);
    LogRecord r;
    if (what < 4 || ids.empty()) {
      std::string id = absl::StrCat("e", ids.size());
      if (!ids.empty() && rng() % 20 == 0) id = ids[rng() % ids.size()];  // a reused id
      ids.push_back(id);
      const int64_t window = std::uniform_int_distribution<int64_t>(500'000, 5'000'000)(rng);
      r = Decision(seq, id, ts, window);
    } else if (what < 8) {
      // Mostly recent decisions (near their deadline), sometimes an unknown id.
      std::string id = rng() % 15 == 0 ? absl::StrCat("unknown", i)
                                       : ids[ids.size() - 1 - rng() % std::min<size_t>(ids.size(), 30)];
      r = Reward(seq, id, ts);
    } else {
      r = Tick(seq, ts);
    }
    r.stored_us = now;  // the stream leader's clock
    log.push_back(r);
  }
  return log;
}

// The reference: every verdict recomputed from the log prefix by brute force, straight from
// the definitions in log_clock.h (no incremental state).
struct Reference {
  std::vector<Verdict> verdicts;
  std::vector<std::vector<std::string>> expired;  // at each position, in expiry order
};

Reference BruteForce(const std::vector<LogRecord>& log, const LogClockOptions& options) {
  const size_t n = log.size();
  std::vector<int64_t> clock(n);
  int64_t c = 0;
  for (size_t p = 0; p < n; ++p) {
    const LogRecord& r = log[p];
    const int64_t eff =
        r.stored_us > 0 ? std::min(r.publisher_us, r.stored_us + options.max_publisher_lead_us)
                        : r.publisher_us;
    c = std::max(c, eff);
    clock[p] = c;
  }
  Reference ref;
  ref.verdicts.assign(n, Verdict::kNone);
  ref.expired.assign(n, {});
  // Decision positions that were accepted (first occurrence of an id not still known).
  std::vector<bool> accepted_decision(n, false);
  std::vector<size_t> rewarded_at(n, n);  // for accepted decisions: position of their reward
  std::vector<size_t> expired_at(n, n);
  for (size_t p = 0; p < n; ++p) {
    const LogRecord& r = log[p];
    // Expiries at p: accepted decisions before p, not rewarded before p, not expired before p,
    // with deadline <= clock[p], in (deadline, sequence) order.
    std::vector<std::pair<std::pair<int64_t, uint64_t>, size_t>> due;
    for (size_t q = 0; q < p; ++q) {
      if (!accepted_decision[q] || rewarded_at[q] < p || expired_at[q] < p) continue;
      const int64_t deadline = clock[q] + log[q].reward_window_us;
      if (deadline <= clock[p]) due.push_back({{deadline, log[q].sequence}, q});
    }
    std::sort(due.begin(), due.end());
    for (const auto& [key, q] : due) {
      expired_at[q] = p;
      ref.expired[p].push_back(log[q].event_id);
    }
    // The decision with this id that is still known at p (the last accepted one).
    size_t known = n;
    for (size_t q = 0; q < p; ++q) {
      if (accepted_decision[q] && log[q].event_id == r.event_id) known = q;
    }
    if (r.kind == RecordKind::kDecision) {
      ref.verdicts[p] = known == n ? Verdict::kAccepted : Verdict::kDuplicate;
      accepted_decision[p] = known == n;
    } else if (r.kind == RecordKind::kReward) {
      if (known == n) {
        ref.verdicts[p] = Verdict::kUnknown;
      } else if (rewarded_at[known] < p) {
        ref.verdicts[p] = Verdict::kDuplicate;
      } else if (expired_at[known] <= p) {
        ref.verdicts[p] = Verdict::kLate;
      } else {
        ref.verdicts[p] = Verdict::kAccepted;
        rewarded_at[known] = p;
      }
    }
  }
  return ref;
}

TEST(LogClockTest, MatchesABruteForceReferenceOnARandomLog) {
  LogClockOptions options;
  options.outcome_retention_us = int64_t{1} << 60;  // the reference never forgets
  for (uint32_t seed : {1u, 2u, 3u}) {
    const std::vector<LogRecord> log = RandomLog(seed, 1500);
    const Reference ref = BruteForce(log, options);
    LogClock clock(options);
    std::map<Verdict, int> seen;
    for (size_t p = 0; p < log.size(); ++p) {
      const Applied a = MustApply(clock, log[p]);
      ASSERT_EQ(a.verdict, ref.verdicts[p]) << "seed " << seed << " position " << p;
      ASSERT_EQ(ExpiredIds(a), ref.expired[p]) << "seed " << seed << " position " << p;
      if (log[p].kind == RecordKind::kReward) ++seen[a.verdict];
    }
    // The log exercises every reward verdict, so the comparison means something.
    EXPECT_GT(seen[Verdict::kAccepted], 0) << "seed " << seed;
    EXPECT_GT(seen[Verdict::kDuplicate], 0) << "seed " << seed;
    EXPECT_GT(seen[Verdict::kLate], 0) << "seed " << seed;
    EXPECT_GT(seen[Verdict::kUnknown], 0) << "seed " << seed;
  }
}

// A replica: applies the log in batches of its own sizes, possibly starting from a snapshot.
// LogClock::Apply takes no clock, so a replica's own wall clock cannot enter a verdict; what
// can differ between replicas is how they batch and where they start, and that must not
// matter either.
struct ReplicaRun {
  std::vector<Applied> applied;
  LogClock final_state;
};

ReplicaRun RunReplica(const std::vector<LogRecord>& log, uint32_t batch_seed, size_t from,
                      LogClock start) {
  std::mt19937 rng(batch_seed);
  ReplicaRun run{{}, std::move(start)};
  size_t p = from;
  while (p < log.size()) {
    const size_t batch = 1 + rng() % 64;
    for (size_t i = 0; i < batch && p < log.size(); ++i, ++p) {
      run.applied.push_back(MustApply(run.final_state, log[p]));
    }
  }
  return run;
}

bool SameApplied(const Applied& a, const Applied& b) {
  if (a.sequence != b.sequence || a.clock_us != b.clock_us || a.verdict != b.verdict ||
      a.deadline_us != b.deadline_us || a.expired.size() != b.expired.size()) {
    return false;
  }
  for (size_t i = 0; i < a.expired.size(); ++i) {
    if (a.expired[i].event_id != b.expired[i].event_id ||
        a.expired[i].deadline_us != b.expired[i].deadline_us ||
        a.expired[i].decision_sequence != b.expired[i].decision_sequence) {
      return false;
    }
  }
  return true;
}

TEST(LogClockTest, ReplicasFedTheSameLogReachIdenticalVerdictsWhateverTheirBatches) {
  const std::vector<LogRecord> log = RandomLog(7, 3000);
  const ReplicaRun a = RunReplica(log, 11, 0, LogClock());
  const ReplicaRun b = RunReplica(log, 12, 0, LogClock());
  // A third replica joins late: it restores the first one's state at position 1234 (a snapshot
  // plus the cursor) and applies the tail.
  LogClock snapshot;
  for (size_t p = 0; p < 1234; ++p) MustApply(snapshot, log[p]);
  const ReplicaRun c = RunReplica(log, 13, 1234, snapshot);

  ASSERT_EQ(a.applied.size(), log.size());
  ASSERT_EQ(b.applied.size(), log.size());
  ASSERT_EQ(c.applied.size(), log.size() - 1234);
  for (size_t p = 0; p < log.size(); ++p) {
    ASSERT_TRUE(SameApplied(a.applied[p], b.applied[p])) << "position " << p;
    if (p >= 1234) {
      ASSERT_TRUE(SameApplied(a.applied[p], c.applied[p - 1234])) << "position " << p;
    }
  }
  EXPECT_TRUE(a.final_state == b.final_state);
  EXPECT_TRUE(a.final_state == c.final_state);
  // And the state is not trivially equal: something is still open or remembered.
  EXPECT_GT(a.final_state.remembered_outcomes(), 0u);
  EXPECT_FALSE(a.final_state == LogClock());
}

}  // namespace
}  // namespace server::replicated
