#include "server/stored_records.h"

#include <string>

#include "server/task_groups.h"

namespace server {
namespace {

// Same field numbers and types on both sides (checked by stored_records_test).
template <typename To, typename From>
To Rewire(const From& from) {
  To to;
  to.ParseFromString(from.SerializeAsString());
  return to;
}

}  // namespace

bandit::storage::v1::SpecRecord ToSpecRecord(const bandit::v1::ModelSpec& spec) {
  return Rewire<bandit::storage::v1::SpecRecord>(spec);
}
bandit::v1::ModelSpec ToApiSpec(const bandit::storage::v1::SpecRecord& record) {
  return Rewire<bandit::v1::ModelSpec>(record);
}
bandit::v1::Model ToApiModel(const bandit::storage::v1::ModelRecord& record) {
  return Rewire<bandit::v1::Model>(record);
}
bandit::storage::v1::ModelRecord ToModelRecord(const bandit::v1::Model& model) {
  bandit::storage::v1::ModelRecord r = Rewire<bandit::storage::v1::ModelRecord>(model);
  r.GetReflection()->MutableUnknownFields(&r)->Clear();  // arm_count (5) is never stored
  return r;
}
bandit::v1::DecisionRecord ToApiDecisionRecord(const bandit::storage::v1::DecisionLogRecord& r) {
  bandit::v1::DecisionRecord out = Rewire<bandit::v1::DecisionRecord>(r);
  // A task's row of a group decision is stored under its row id; the API shows the client's id
  // (unique within the task's log, and sorted alike: the separator sorts below every id byte).
  if (std::string_view id = ClientEventId(out.event_id()); id.size() != out.event_id().size()) {
    out.set_event_id(std::string(id));
  }
  return out;
}

bandit::storage::v1::PolicyKind ToStoredPolicy(bandit::v1::Policy policy) {
  // Same numbers (records.proto); an unknown value cannot reach here (ValidateSpec).
  return static_cast<bandit::storage::v1::PolicyKind>(static_cast<int>(policy));
}

void SetTimestampMicros(int64_t us, google::protobuf::Timestamp* ts) {
  int64_t s = us / 1000000, rem = us % 1000000;
  if (rem < 0) {
    rem += 1000000;
    --s;
  }
  ts->set_seconds(s);
  ts->set_nanos(static_cast<int32_t>(rem * 1000));
}

int64_t TimestampMicros(const google::protobuf::Timestamp& ts) {
  return ts.seconds() * 1000000 + ts.nanos() / 1000;
}

bandit::storage::v1::DecisionLogRecord MakeDecisionLogRecord(
    const bandit::storage::v1::PendingDecision& p, double reward,
    bandit::storage::v1::OutcomeKind outcome, int64_t finalize_us) {
  bandit::storage::v1::DecisionLogRecord r;
  r.set_model(p.model());
  r.set_event_id(p.event_id());
  SetTimestampMicros(p.decision_time_us(), r.mutable_decision_time());
  SetTimestampMicros(finalize_us, r.mutable_finalize_time());
  *r.mutable_context() = p.context();
  *r.mutable_candidate_arms() = p.candidate_arms();
  *r.mutable_arm_features() = p.arm_features();
  r.set_chosen_index(p.chosen_index());
  r.set_chosen_arm(p.candidate_arms(p.chosen_index()));
  r.set_propensity(p.propensity());
  r.set_policy(p.policy());
  r.set_model_version(p.model_version());
  r.set_reward(reward);
  r.set_outcome(outcome);
  return r;
}

}  // namespace server
