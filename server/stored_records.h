// The edge between storage's records (proto/bandit/storage/v1/records.proto) and the API's
// messages (proto/bandit/v1/bandit.proto): the only place that knows both.
//
// The mirrored pairs (SpecRecord ~ ModelSpec, ModelRecord ~ Model, DecisionLogRecord ~
// DecisionRecord) share field numbers and types by design (see records.proto), so a record is
// converted by re-parsing its wire bytes as the other message: exact, and it needs no list of
// fields to keep in step. tests/server/stored_records_test.cc compares the descriptors of each
// pair, so a field added to one side only fails the build's tests instead of being dropped.
//
// Threading: pure functions.
#ifndef SERVER_STORED_RECORDS_H_
#define SERVER_STORED_RECORDS_H_

#include <cstdint>

#include "bandit/storage/v1/records.pb.h"
#include "bandit/v1/bandit.pb.h"
#include "google/protobuf/timestamp.pb.h"

namespace server {

bandit::storage::v1::SpecRecord ToSpecRecord(const bandit::v1::ModelSpec& spec);
bandit::v1::ModelSpec ToApiSpec(const bandit::storage::v1::SpecRecord& record);
bandit::v1::Model ToApiModel(const bandit::storage::v1::ModelRecord& record);
bandit::storage::v1::ModelRecord ToModelRecord(const bandit::v1::Model& model);
// The event id is the client's: a task's row of a group decision drops its row suffix.
bandit::v1::DecisionRecord ToApiDecisionRecord(const bandit::storage::v1::DecisionLogRecord& r);

bandit::storage::v1::PolicyKind ToStoredPolicy(bandit::v1::Policy policy);

// The decision-log record of a finalised decision.
bandit::storage::v1::DecisionLogRecord MakeDecisionLogRecord(
    const bandit::storage::v1::PendingDecision& pending, double reward,
    bandit::storage::v1::OutcomeKind outcome, int64_t finalize_us);

void SetTimestampMicros(int64_t us, google::protobuf::Timestamp* ts);
int64_t TimestampMicros(const google::protobuf::Timestamp& ts);

}  // namespace server

#endif  // SERVER_STORED_RECORDS_H_
