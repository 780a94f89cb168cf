// The storage records that mirror API messages (records.proto ~ bandit.proto) are converted by
// re-parsing wire bytes (server/stored_records.cc), which is exact only while both sides agree
// on every field's number, name, type, cardinality and presence, and on enum numbers. These
// tests compare the descriptors of each mirrored pair (naming any field that drifted), check
// that the comparison itself catches drift, and round-trip fully populated messages.
#include "server/stored_records.h"

#include <algorithm>
#include <map>
#include <set>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "bandit/storage/v1/records.pb.h"
#include "bandit/v1/bandit.pb.h"
#include "google/protobuf/descriptor.h"
#include "google/protobuf/descriptor.pb.h"
#include "google/protobuf/duration.pb.h"
#include "google/protobuf/timestamp.pb.h"
#include "google/protobuf/util/message_differencer.h"

namespace server {
namespace {

using ::google::protobuf::Descriptor;
using ::google::protobuf::EnumDescriptor;
using ::google::protobuf::FieldDescriptor;
using ::google::protobuf::util::MessageDifferencer;
using ::testing::HasSubstr;
namespace api = ::bandit::v1;
namespace records = ::bandit::storage::v1;

// API type full name -> its storage mirror's full name. Any other message type must be the same
// type on both sides (google.protobuf.Timestamp, Duration).
const std::map<std::string, std::string>& Mirrors() {
  static const auto* m = new std::map<std::string, std::string>{
      {"bandit.v1.ModelSpec", "bandit.storage.v1.SpecRecord"},
      {"bandit.v1.Model", "bandit.storage.v1.ModelRecord"},
      {"bandit.v1.DecisionRecord", "bandit.storage.v1.DecisionLogRecord"},
      {"bandit.v1.Policy", "bandit.storage.v1.PolicyKind"},
      {"bandit.v1.Outcome", "bandit.storage.v1.OutcomeKind"},
      {"bandit.v1.Imputation", "bandit.storage.v1.ImputationKind"},
      {"bandit.v1.LateRewards", "bandit.storage.v1.LateRewardsKind"},
  };
  return *m;
}

// API fields a mirror leaves out on purpose, as "<api message>.<field number>"; the mirror must
// reserve that number.
const std::set<std::string>& AllowedOmissions() {
  static const auto* s = new std::set<std::string>{"bandit.v1.Model.5"};  // arm_count, computed
  return *s;
}

void CompareEnums(const EnumDescriptor* a, const EnumDescriptor* s, const std::string& where,
                  std::vector<std::string>* diffs) {
  auto it = Mirrors().find(a->full_name());
  if (it == Mirrors().end() ? a->full_name() != s->full_name() : it->second != s->full_name()) {
    diffs->push_back(absl::StrCat(where, ": enum ", a->full_name(), " is stored as ", s->full_name()));
    return;
  }
  for (int i = 0; i < a->value_count(); ++i) {
    const auto* av = a->value(i);
    const auto* sv = s->FindValueByNumber(av->number());
    if (sv == nullptr) {
      diffs->push_back(absl::StrCat(where, ": ", a->full_name(), ".", av->name(), " = ",
                                    av->number(), " has no value of that number in ", s->full_name()));
    } else if (av->number() != 0 && av->name() != sv->name()) {
      diffs->push_back(absl::StrCat(where, ": enum value ", av->number(), " is ", av->name(),
                                    " in ", a->full_name(), " but ", sv->name(), " in ", s->full_name()));
    }
  }
  for (int i = 0; i < s->value_count(); ++i) {
    if (a->FindValueByNumber(s->value(i)->number()) == nullptr) {
      diffs->push_back(absl::StrCat(where, ": ", s->full_name(), ".", s->value(i)->name(), " = ",
                                    s->value(i)->number(), " has no value of that number in ",
                                    a->full_name()));
    }
  }
}

// Appends one line per difference between the API message `a` and its storage mirror `s`.
void CompareMessages(const Descriptor* a, const Descriptor* s, std::vector<std::string>* diffs,
                     std::set<std::string>* visited) {
  if (!visited->insert(a->full_name()).second) return;
  for (int i = 0; i < a->field_count(); ++i) {
    const FieldDescriptor* af = a->field(i);
    const std::string where = absl::StrCat(a->full_name(), ".", af->name(), " (", af->number(), ")");
    const FieldDescriptor* sf = s->FindFieldByNumber(af->number());
    if (sf == nullptr) {
      const bool allowed = AllowedOmissions().contains(absl::StrCat(a->full_name(), ".", af->number()));
      if (!allowed || !s->IsReservedNumber(af->number())) {
        diffs->push_back(absl::StrCat(where, ": missing from ", s->full_name(),
                                      allowed ? " (allowed only as a reserved number)" : ""));
      }
      continue;
    }
    if (af->name() != sf->name()) {
      diffs->push_back(absl::StrCat(where, ": named ", sf->name(), " in ", s->full_name()));
    }
    if (af->type() != sf->type()) {
      diffs->push_back(absl::StrCat(where, ": type ", af->type_name(), " but ", sf->type_name(),
                                    " in ", s->full_name()));
      continue;
    }
    if (af->is_repeated() != sf->is_repeated() || af->label() != sf->label()) {
      diffs->push_back(absl::StrCat(where, ": ", af->is_repeated() ? "repeated" : "singular",
                                    " but ", sf->is_repeated() ? "repeated" : "singular", " in ",
                                    s->full_name()));
    }
    if (af->has_presence() != sf->has_presence()) {
      diffs->push_back(absl::StrCat(where, ": has_presence ", af->has_presence(), " but ",
                                    sf->has_presence(), " in ", s->full_name()));
    }
    if (af->is_packed() != sf->is_packed()) {
      diffs->push_back(absl::StrCat(where, ": packed ", af->is_packed(), " but ", sf->is_packed(),
                                    " in ", s->full_name()));
    }
    if (af->type() == FieldDescriptor::TYPE_MESSAGE) {
      const Descriptor* am = af->message_type();
      const Descriptor* sm = sf->message_type();
      auto it = Mirrors().find(am->full_name());
      if (it != Mirrors().end()) {
        if (sm->full_name() != it->second) {
          diffs->push_back(absl::StrCat(where, ": ", am->full_name(), " is stored as ",
                                        sm->full_name(), ", not its mirror ", it->second));
        } else {
          CompareMessages(am, sm, diffs, visited);
        }
      } else if (am->full_name() != sm->full_name()) {
        diffs->push_back(absl::StrCat(where, ": message ", am->full_name(), " but ",
                                      sm->full_name(), " in ", s->full_name()));
      }
    }
    if (af->type() == FieldDescriptor::TYPE_ENUM) {
      CompareEnums(af->enum_type(), sf->enum_type(), where, diffs);
    }
  }
  for (int i = 0; i < s->field_count(); ++i) {
    const FieldDescriptor* sf = s->field(i);
    if (a->FindFieldByNumber(sf->number()) == nullptr) {
      diffs->push_back(absl::StrCat(s->full_name(), ".", sf->name(), " (", sf->number(),
                                    "): missing from ", a->full_name()));
    }
  }
}

std::vector<std::string> Differences(const Descriptor* a, const Descriptor* s) {
  std::vector<std::string> diffs;
  std::set<std::string> visited;
  CompareMessages(a, s, &diffs, &visited);
  return diffs;
}

TEST(StoredRecordsTest, SpecRecordMirrorsModelSpec) {
  EXPECT_THAT(Differences(api::ModelSpec::descriptor(), records::SpecRecord::descriptor()),
              ::testing::IsEmpty());
}

TEST(StoredRecordsTest, ModelRecordMirrorsModelExceptTheReservedArmCount) {
  EXPECT_THAT(Differences(api::Model::descriptor(), records::ModelRecord::descriptor()),
              ::testing::IsEmpty());
  EXPECT_TRUE(records::ModelRecord::descriptor()->IsReservedNumber(
      api::Model::kArmCountFieldNumber));
}

TEST(StoredRecordsTest, DecisionLogRecordMirrorsDecisionRecord) {
  EXPECT_THAT(Differences(api::DecisionRecord::descriptor(),
                          records::DecisionLogRecord::descriptor()),
              ::testing::IsEmpty());
}

TEST(StoredRecordsTest, PolicyKindAndOutcomeKindMirrorTheApiEnums) {
  std::vector<std::string> diffs;
  CompareEnums(api::Policy_descriptor(), records::PolicyKind_descriptor(), "Policy", &diffs);
  CompareEnums(api::Outcome_descriptor(), records::OutcomeKind_descriptor(), "Outcome", &diffs);
  CompareEnums(api::Imputation_descriptor(), records::ImputationKind_descriptor(), "Imputation",
               &diffs);
  CompareEnums(api::LateRewards_descriptor(), records::LateRewardsKind_descriptor(),
               "LateRewards", &diffs);
  EXPECT_THAT(diffs, ::testing::IsEmpty());
  for (int i = 0; i < api::Policy_descriptor()->value_count(); ++i) {
    const auto p = static_cast<api::Policy>(api::Policy_descriptor()->value(i)->number());
    EXPECT_EQ(static_cast<int>(ToStoredPolicy(p)), static_cast<int>(p)) << api::Policy_Name(p);
  }
}

// The comparison is only worth something if it sees drift: rebuild records.proto with a
// changed type, cardinality, extra field, enum number and a dropped field, and expect each to be
// named.
TEST(StoredRecordsTest, ComparisonNamesEveryKindOfDrift) {
  google::protobuf::DescriptorPool pool;
  for (const google::protobuf::FileDescriptor* dep :
       {google::protobuf::Duration::descriptor()->file(),
        google::protobuf::Timestamp::descriptor()->file()}) {
    google::protobuf::FileDescriptorProto proto;
    dep->CopyTo(&proto);
    ASSERT_NE(pool.BuildFile(proto), nullptr);
  }
  google::protobuf::FileDescriptorProto file;
  records::SpecRecord::descriptor()->file()->CopyTo(&file);
  for (auto& message : *file.mutable_message_type()) {
    if (message.name() == "SpecRecord") {
      for (auto& field : *message.mutable_field()) {
        if (field.name() == "default_reward") field.set_type(google::protobuf::FieldDescriptorProto::TYPE_FLOAT);
        if (field.name() == "seed") field.set_label(google::protobuf::FieldDescriptorProto::LABEL_REPEATED);
      }
      auto* extra = message.add_field();
      extra->set_name("extra");
      extra->set_number(99);
      extra->set_type(google::protobuf::FieldDescriptorProto::TYPE_INT32);
      extra->set_label(google::protobuf::FieldDescriptorProto::LABEL_OPTIONAL);
    }
    if (message.name() == "DecisionLogRecord") {
      message.mutable_field()->erase(message.mutable_field()->begin());  // "model" = 1
    }
    if (message.name() == "ModelRecord") message.clear_reserved_range();  // arm_count gap
  }
  for (auto& e : *file.mutable_enum_type()) {
    if (e.name() == "PolicyKind") {
      for (auto& v : *e.mutable_value()) {
        if (v.name() == "SOFTMAX") v.set_number(70);
      }
    }
  }
  ASSERT_NE(pool.BuildFile(file), nullptr);

  const std::string spec = absl::StrJoin(
      Differences(api::ModelSpec::descriptor(), pool.FindMessageTypeByName("bandit.storage.v1.SpecRecord")),
      "\n");
  EXPECT_THAT(spec, HasSubstr("bandit.v1.ModelSpec.default_reward (12): type double but float"));
  EXPECT_THAT(spec, HasSubstr("bandit.v1.ModelSpec.seed (16): singular but repeated"));
  EXPECT_THAT(spec, HasSubstr("SpecRecord.extra (99): missing from bandit.v1.ModelSpec"));
  EXPECT_THAT(spec, HasSubstr("SOFTMAX = 7 has no value of that number"));

  const std::string decision =
      absl::StrJoin(Differences(api::DecisionRecord::descriptor(),
                                pool.FindMessageTypeByName("bandit.storage.v1.DecisionLogRecord")),
                    "\n");
  EXPECT_THAT(decision, HasSubstr("bandit.v1.DecisionRecord.model (1): missing from"));

  // Model.arm_count may be left out only while the mirror reserves its number; the nested
  // SpecRecord drift is found through ModelRecord.spec as well.
  const std::string model = absl::StrJoin(
      Differences(api::Model::descriptor(), pool.FindMessageTypeByName("bandit.storage.v1.ModelRecord")),
      "\n");
  EXPECT_THAT(model, HasSubstr("bandit.v1.Model.arm_count (5): missing from"));
  EXPECT_THAT(model, HasSubstr("bandit.v1.ModelSpec.default_reward (12)"));
}

// Sets every field of `spec` to a value other than its default (explicit values for the
// optional fields, including an explicit false).
api::ModelSpec FullSpec() {
  api::ModelSpec s;
  s.set_name("full");
  s.set_policy(api::SOFTMAX);
  s.set_context_dim(3);
  s.set_arm_feature_dim(2);
  s.set_bias(false);
  s.set_alpha(0.0);
  s.set_ts_scale(0.5);
  s.set_ridge_lambda(2.5);
  s.set_exploration_floor(0.05);
  s.mutable_forgetting_half_life()->set_seconds(3600);
  s.mutable_forgetting_half_life()->set_nanos(5);
  s.mutable_reward_window()->set_seconds(120);
  s.set_default_reward(-0.5);
  s.set_reward_min(-1.0);
  s.set_reward_max(2.0);
  s.set_max_candidates(17);
  s.set_seed(0xFEEDFACECAFEBEEFULL);
  s.set_epsilon(0.3);
  s.set_epsilon_decay(12.0);
  s.set_ucb_c(1.5);
  s.set_temperature(0.7);
  s.set_optimistic_value(0.9);
  s.set_optimistic_count(4.0);
  s.set_imputation(api::IMPUTE_PREDICTED_MEAN);
  s.set_late_rewards(api::LEARN_LATE);
  return s;
}

// Every field of the message is set (so a field added later makes the round trips fail until
// they set it too).
void ExpectFullyPopulated(const google::protobuf::Message& m) {
  std::vector<const FieldDescriptor*> set;
  m.GetReflection()->ListFields(m, &set);
  std::vector<std::string> unset;
  for (int i = 0; i < m.GetDescriptor()->field_count(); ++i) {
    const FieldDescriptor* f = m.GetDescriptor()->field(i);
    if (std::find(set.begin(), set.end(), f) == set.end()) unset.push_back(f->name());
  }
  EXPECT_THAT(unset, ::testing::IsEmpty()) << m.GetDescriptor()->full_name() << " fields unset";
}

TEST(StoredRecordsTest, FullModelSpecRoundTripsThroughSpecRecord) {
  const api::ModelSpec spec = FullSpec();
  ExpectFullyPopulated(spec);
  const records::SpecRecord record = ToSpecRecord(spec);
  EXPECT_TRUE(record.has_bias());
  EXPECT_FALSE(record.bias());
  EXPECT_TRUE(record.has_alpha());  // an explicit 0 keeps its presence
  EXPECT_EQ(record.policy(), records::SOFTMAX);
  EXPECT_EQ(record.seed(), spec.seed());
  EXPECT_TRUE(record.GetReflection()->GetUnknownFields(record).empty());
  std::string diff;
  MessageDifferencer d;
  d.ReportDifferencesToString(&diff);
  EXPECT_TRUE(d.Compare(ToApiSpec(record), spec)) << diff;
}

TEST(StoredRecordsTest, ModelRoundTripsWithoutItsComputedArmCount) {
  api::Model model;
  *model.mutable_spec() = FullSpec();
  model.set_version(9);
  SetTimestampMicros(1'700'000'000'123'456, model.mutable_create_time());
  SetTimestampMicros(1'700'000'100'000'001, model.mutable_update_time());
  model.set_arm_count(42);
  ExpectFullyPopulated(model);
  const records::ModelRecord record = ToModelRecord(model);
  EXPECT_TRUE(record.GetReflection()->GetUnknownFields(record).empty()) << "arm_count was stored";
  api::Model expected = model;
  expected.clear_arm_count();
  std::string diff;
  MessageDifferencer d;
  d.ReportDifferencesToString(&diff);
  EXPECT_TRUE(d.Compare(ToApiModel(record), expected)) << diff;
}

api::DecisionRecord FullDecisionRecord() {
  api::DecisionRecord r;
  r.set_model("full");
  r.set_event_id("ev-1");
  SetTimestampMicros(1'700'000'000'000'001, r.mutable_decision_time());
  SetTimestampMicros(1'700'000'060'000'002, r.mutable_finalize_time());
  for (double v : {0.5, -1.0, 3.25}) r.add_context(v);
  for (const char* a : {"a", "b"}) r.add_candidate_arms(a);
  for (double v : {1.0, 2.0, 3.0, 4.0}) r.add_arm_features(v);
  r.set_chosen_index(1);
  r.set_chosen_arm("b");
  r.set_propensity(0.625);
  r.set_policy(api::LINEAR_TS);
  r.set_model_version(3);
  r.set_reward(0.75);
  r.set_outcome(api::REWARDED);
  return r;
}

TEST(StoredRecordsTest, FullDecisionRecordRoundTripsThroughDecisionLogRecord) {
  const api::DecisionRecord original = FullDecisionRecord();
  ExpectFullyPopulated(original);
  // A stored value is these bytes (format version 1 wrote the API message itself).
  records::DecisionLogRecord stored;
  ASSERT_TRUE(stored.ParseFromString(original.SerializeAsString()));
  EXPECT_TRUE(stored.GetReflection()->GetUnknownFields(stored).empty());
  EXPECT_EQ(stored.outcome(), records::REWARDED);
  std::string diff;
  MessageDifferencer d;
  d.ReportDifferencesToString(&diff);
  EXPECT_TRUE(d.Compare(ToApiDecisionRecord(stored), original)) << diff;
}

TEST(StoredRecordsTest, DecisionLogRecordOfAPendingDecisionHasEveryFieldOfTheDecision) {
  const api::DecisionRecord expected = FullDecisionRecord();
  records::PendingDecision p;
  p.set_model_id(4);
  p.set_model("full");
  p.set_event_id("ev-1");
  p.set_decision_time_us(1'700'000'000'000'001);
  p.set_deadline_us(1'700'000'120'000'001);
  for (double v : expected.context()) p.add_context(v);
  for (const std::string& a : expected.candidate_arms()) p.add_candidate_arms(a);
  for (double v : expected.arm_features()) p.add_arm_features(v);
  p.set_chosen_index(1);
  p.set_propensity(0.625);
  p.set_policy(ToStoredPolicy(api::LINEAR_TS));
  p.set_model_version(3);
  const records::DecisionLogRecord record =
      MakeDecisionLogRecord(p, 0.75, records::REWARDED, 1'700'000'060'000'002);
  std::string diff;
  MessageDifferencer d;
  d.ReportDifferencesToString(&diff);
  EXPECT_TRUE(d.Compare(ToApiDecisionRecord(record), expected)) << diff;

  const records::DecisionLogRecord defaulted = MakeDecisionLogRecord(p, -0.5, records::DEFAULTED, 5);
  EXPECT_EQ(ToApiDecisionRecord(defaulted).outcome(), api::DEFAULTED);
  EXPECT_EQ(ToApiDecisionRecord(defaulted).reward(), -0.5);
}

TEST(StoredRecordsTest, TimestampMicrosRoundTripsIncludingBeforeTheEpoch) {
  for (int64_t us : {int64_t{0}, int64_t{1}, int64_t{-1}, int64_t{-1'000'001},
                     int64_t{1'700'000'000'123'456}}) {
    google::protobuf::Timestamp ts;
    SetTimestampMicros(us, &ts);
    EXPECT_GE(ts.nanos(), 0) << us;
    EXPECT_LT(ts.nanos(), 1'000'000'000) << us;
    EXPECT_EQ(TimestampMicros(ts), us);
  }
}

}  // namespace
}  // namespace server
