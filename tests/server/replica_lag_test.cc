// The lag rule of a replica on the JetStream log (server/replicated/shared_log.h,
// CheckReplicaLag; server/replicated/README.md, "Learner lag on a replica"): Choose, Reward and
// Activate are refused once the stream records this replica knows of but has not applied, plus
// the local events its learner has not applied, reach max_learner_lag, the embedded log's bound
// (EventLog: refused at lag >= max_learner_lag). The replica's use of it, on a real cluster:
// tests/integration/replicated_test.cc, AReplicaWhoseLearnerLagsRefusesPublishesUntilCaughtUp.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "server/replicated/shared_log.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

using testing::AllOf;
using testing::HasSubstr;
using testutil::IsOk;
using testutil::StatusIs;

ReplicaLag Lag(uint64_t stream_records, uint64_t local_events) {
  ReplicaLag lag;
  lag.stream_records = stream_records;
  lag.local_events = local_events;
  return lag;
}

TEST(ReplicaLagTest, TheLagIsStreamRecordsNotAppliedPlusLocalEventsNotLearned) {
  EXPECT_EQ(Lag(0, 0).events(), 0u);
  EXPECT_EQ(Lag(7, 0).events(), 7u);
  EXPECT_EQ(Lag(0, 5).events(), 5u);
  EXPECT_EQ(Lag(7, 5).events(), 12u);
}

TEST(ReplicaLagTest, CallsPassBelowTheBoundAndAreRefusedAtIt) {
  // Refused at lag == max (as the embedded log): a replica's own calls never take it past.
  EXPECT_THAT(CheckReplicaLag(Lag(0, 0), 4, "S"), IsOk());
  EXPECT_THAT(CheckReplicaLag(Lag(3, 0), 4, "S"), IsOk());
  EXPECT_THAT(CheckReplicaLag(Lag(0, 3), 4, "S"), IsOk());
  EXPECT_THAT(CheckReplicaLag(Lag(4, 0), 4, "S"),
              StatusIs(absl::StatusCode::kResourceExhausted, HasSubstr("max_learner_lag (4)")));
  EXPECT_THAT(CheckReplicaLag(Lag(0, 4), 4, "S"),
              StatusIs(absl::StatusCode::kResourceExhausted, testing::_));
  // Each part alone is below the bound; their sum is not.
  EXPECT_THAT(CheckReplicaLag(Lag(2, 2), 4, "S"),
              StatusIs(absl::StatusCode::kResourceExhausted, testing::_));
  EXPECT_THAT(CheckReplicaLag(Lag(2, 1), 4, "S"), IsOk());
}

TEST(ReplicaLagTest, TheRefusalNamesTheFieldTheStreamAndBothParts) {
  EXPECT_THAT(CheckReplicaLag(Lag(9, 2), 10, "BANDIT_EVENTS"),
              StatusIs(absl::StatusCode::kResourceExhausted,
                       AllOf(HasSubstr("max_learner_lag (10)"), HasSubstr("11 events behind"),
                             HasSubstr("stream BANDIT_EVENTS"), HasSubstr("9 records not applied"),
                             HasSubstr("2 local events not learned"),
                             HasSubstr("nothing was published"))));
}

}  // namespace
}  // namespace server
