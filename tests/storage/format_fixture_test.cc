// The storage format is deliberate: tests/storage/testdata/format_v1.txt holds one raw value
// of every kind (column family, key and value bytes in hex) as format version 1 writes them,
// and this test loads those bytes into a fresh database and reads each back through the Store
// API. A change that stops old values decoding fails here; bump the format (FORMAT.md) and add
// a fixture instead of editing this one.
//
// To see what the current code writes (e.g. for a new fixture), run the disabled test:
//   build/tests/storage_format_fixture_test --gtest_also_run_disabled_tests \
//     --gtest_filter='*PrintCurrentEncoding*'
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <rocksdb/db.h>
#include <rocksdb/options.h>

#include <array>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <memory>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "bandit/posterior.h"
#include "bandit/regret.h"
#include "storage/store.h"
#include "tests/testutil/status_matchers.h"

namespace storage {
namespace {

using ::testutil::IsOk;
namespace records = ::bandit::storage::v1;

constexpr uint64_t kModelId = 7;
constexpr int64_t kTime = 1'700'000'000'123'456;

// Hex of the bytes; "-" for none (deadline entries have empty values).
std::string Hex(std::string_view bytes) {
  static const char* digits = "0123456789abcdef";
  if (bytes.empty()) return "-";
  std::string out;
  for (unsigned char c : bytes) {
    out.push_back(digits[c >> 4]);
    out.push_back(digits[c & 15]);
  }
  return out;
}

std::string Unhex(const std::string& hex) {
  std::string out;
  if (hex == "-") return out;
  for (size_t i = 0; i + 1 < hex.size(); i += 2) {
    out.push_back(static_cast<char>(std::stoi(hex.substr(i, 2), nullptr, 16)));
  }
  return out;
}

// The values the fixture holds, built with the current API.
void WriteEveryKind(Store& store) {
  Batch b = store.NewBatch();
  records::StoredModel m;
  m.set_model_id(kModelId);
  records::SpecRecord* spec = m.mutable_model()->mutable_spec();
  spec->set_name("ads");
  spec->set_policy(records::LINEAR_TS);
  spec->set_context_dim(2);
  spec->set_bias(true);
  spec->set_alpha(0.5);
  spec->set_ts_scale(0.25);
  spec->set_ridge_lambda(2.0);
  spec->mutable_reward_window()->set_seconds(60);
  spec->set_reward_min(0.0);
  spec->set_reward_max(1.0);
  spec->set_max_candidates(100);
  spec->set_seed(42);
  m.mutable_model()->set_version(3);
  m.mutable_model()->mutable_create_time()->set_seconds(1'700'000'000);
  b.PutModel(m);

  bandit::Posterior p(3, bandit::PosteriorOptions{.ridge_lambda = 2.0});
  Eigen::Vector3d x(1.0, 0.5, -0.25);
  p.Update(x, 1.0, 1.0, 10.0);
  b.PutArm(kModelId, "arm-a", p);

  records::PendingDecision pending;
  pending.set_model_id(kModelId);
  pending.set_model("ads");
  pending.set_event_id("ev-1");
  pending.set_decision_time_us(kTime);
  pending.set_deadline_us(kTime + 60'000'000);
  pending.add_context(0.5);
  pending.add_context(-0.25);
  pending.add_candidate_arms("arm-a");
  pending.add_candidate_arms("arm-b");
  pending.set_chosen_index(1);
  pending.set_propensity(0.75);
  pending.set_policy(records::LINEAR_TS);
  pending.set_model_version(3);
  b.PutPending(pending);  // also the deadline entry

  records::LogEvent event;
  event.set_type(records::REWARD);
  event.set_event_id("ev-0");
  event.set_model_id(kModelId);
  event.set_reward(1.0);
  event.set_time_us(kTime);
  b.PutEvent(5, event);

  records::OutcomeRecord outcome;
  outcome.set_model_id(kModelId);
  outcome.set_outcome(records::REWARDED);
  outcome.set_finalize_time_us(kTime + 1);
  outcome.set_decision_time_us(kTime);
  b.PutOutcome("ev-0", outcome);

  records::DecisionLogRecord record;
  record.set_model("ads");
  record.set_event_id("ev-0");
  record.mutable_decision_time()->set_seconds(1'700'000'000);
  record.mutable_finalize_time()->set_seconds(1'700'000'001);
  record.add_context(0.5);
  record.add_candidate_arms("arm-a");
  record.set_chosen_index(0);
  record.set_chosen_arm("arm-a");
  record.set_propensity(0.5);
  record.set_policy(records::LINEAR_TS);
  record.set_model_version(3);
  record.set_reward(1.0);
  record.set_outcome(records::REWARDED);
  b.PutDecisionRecord(kModelId, 1'700'000'001'000'000, record);

  records::ModelCounters counters;
  counters.set_decisions(10);
  counters.set_rewarded(4);
  counters.set_defaulted(5);
  counters.set_reward_sum(4.0);
  b.PutCounters(kModelId, counters);

  bandit::RegretSample sample;
  sample.index = 0;
  sample.time = 10.0;
  sample.arms = {"arm-a", "arm-b"};
  sample.features = Eigen::MatrixXd::Ones(3, 1);
  sample.chosen = 1;
  sample.propensity = 0.75;
  sample.reward = 1.0;
  b.PutRegretSlot(kModelId, RegretPart::kReservoir, 0, sample);

  b.SetLearnerCursor(6);
  b.SetNextModelId(8);
  ASSERT_THAT(store.Commit(b), IsOk());
}

std::string FixturePath() {
  return std::string(BANDIT_SOURCE_DIR) + "/tests/storage/testdata/format_v1.txt";
}

class FormatFixtureTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/format_fixture-XXXXXX";
    ASSERT_NE(mkdtemp(tmpl), nullptr);
    root_ = tmpl;
    path_ = root_ + "/db";
  }
  void TearDown() override {
    std::error_code ec;
    std::filesystem::remove_all(root_, ec);
  }

  // Every (cf, key, value) of the database at path_.
  std::vector<std::array<std::string, 3>> DumpRaw() {
    std::vector<std::string> names;
    EXPECT_TRUE(rocksdb::DB::ListColumnFamilies(rocksdb::DBOptions(), path_, &names).ok());
    std::vector<rocksdb::ColumnFamilyDescriptor> cfs;
    for (const auto& n : names) cfs.emplace_back(n, rocksdb::ColumnFamilyOptions());
    std::vector<rocksdb::ColumnFamilyHandle*> handles;
    rocksdb::DB* db = nullptr;
    EXPECT_TRUE(rocksdb::DB::OpenForReadOnly(rocksdb::DBOptions(), path_, cfs, &handles, &db).ok());
    std::vector<std::array<std::string, 3>> out;
    for (size_t i = 0; i < handles.size(); ++i) {
      std::unique_ptr<rocksdb::Iterator> it(db->NewIterator(rocksdb::ReadOptions(), handles[i]));
      for (it->SeekToFirst(); it->Valid(); it->Next()) {
        out.push_back({names[i], it->key().ToString(), it->value().ToString()});
      }
    }
    for (auto* h : handles) db->DestroyColumnFamilyHandle(h);
    delete db;
    return out;
  }

  // Writes raw rows into the column families of a database Store::Open created.
  void LoadRaw(const std::vector<std::array<std::string, 3>>& rows) {
    { ASSERT_THAT(Store::Open(StoreOptions{.path = path_}).status(), IsOk()); }
    std::vector<std::string> names;
    ASSERT_TRUE(rocksdb::DB::ListColumnFamilies(rocksdb::DBOptions(), path_, &names).ok());
    std::vector<rocksdb::ColumnFamilyDescriptor> cfs;
    std::map<std::string, int> index;
    for (const auto& n : names) {
      index[n] = static_cast<int>(cfs.size());
      cfs.emplace_back(n, rocksdb::ColumnFamilyOptions());
    }
    std::vector<rocksdb::ColumnFamilyHandle*> handles;
    rocksdb::DB* db = nullptr;
    ASSERT_TRUE(rocksdb::DB::Open(rocksdb::DBOptions(), path_, cfs, &handles, &db).ok());
    for (const auto& [cf, key, value] : rows) {
      ASSERT_TRUE(index.contains(cf)) << "fixture names an unknown column family " << cf;
      ASSERT_TRUE(db->Put(rocksdb::WriteOptions(), handles[index[cf]], key, value).ok());
    }
    for (auto* h : handles) db->DestroyColumnFamilyHandle(h);
    delete db;
  }

  std::string root_, path_;
};

TEST_F(FormatFixtureTest, DISABLED_PrintCurrentEncoding) {
  {
    absl::StatusOr<std::unique_ptr<Store>> store = Store::Open(StoreOptions{.path = path_});
    ASSERT_THAT(store, IsOk());
    WriteEveryKind(**store);
  }
  for (const auto& [cf, key, value] : DumpRaw()) {
    std::printf("%s %s %s\n", cf.c_str(), Hex(key).c_str(), Hex(value).c_str());
  }
}

TEST_F(FormatFixtureTest, VersionOneValuesOfEveryKindStillDecode) {
  std::ifstream in(FixturePath());
  ASSERT_TRUE(in) << "missing fixture " << FixturePath();
  std::vector<std::array<std::string, 3>> rows;
  std::set<std::string> kinds;
  for (std::string line; std::getline(in, line);) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream fields(line);
    std::string cf, key, value;
    fields >> cf >> key >> value;
    rows.push_back({cf, Unhex(key), Unhex(value)});
    kinds.insert(cf);
  }
  EXPECT_EQ(kinds, (std::set<std::string>{"models", "arms", "pending", "deadlines", "events",
                                          "outcomes", "decisions", "counters", "regret", "meta"}));
  LoadRaw(rows);
  absl::StatusOr<std::unique_ptr<Store>> opened = Store::Open(StoreOptions{.path = path_});
  ASSERT_THAT(opened, IsOk());
  Store& store = **opened;

  absl::StatusOr<std::optional<StoredModel>> model = store.GetModel("ads");
  ASSERT_THAT(model, IsOk());
  ASSERT_TRUE(model->has_value());
  EXPECT_EQ((*model)->model_id(), kModelId);
  EXPECT_EQ((*model)->model().spec().policy(), records::LINEAR_TS);
  EXPECT_EQ((*model)->model().spec().context_dim(), 2);
  EXPECT_DOUBLE_EQ((*model)->model().spec().ts_scale(), 0.25);
  EXPECT_DOUBLE_EQ((*model)->model().spec().ridge_lambda(), 2.0);
  EXPECT_EQ((*model)->model().spec().reward_window().seconds(), 60);
  EXPECT_EQ((*model)->model().version(), 3);

  absl::StatusOr<std::optional<bandit::Posterior>> arm = store.GetArm(kModelId, "arm-a");
  ASSERT_THAT(arm, IsOk());
  ASSERT_TRUE(arm->has_value());
  EXPECT_EQ((*arm)->dim(), 3);
  EXPECT_EQ((*arm)->update_count(), 1);
  EXPECT_DOUBLE_EQ((*arm)->reward_sum(), 1.0);

  absl::StatusOr<std::optional<PendingDecision>> pending = store.GetPending("ev-1");
  ASSERT_THAT(pending, IsOk());
  ASSERT_TRUE(pending->has_value());
  EXPECT_EQ((*pending)->chosen_index(), 1);
  EXPECT_EQ((*pending)->candidate_arms_size(), 2);
  EXPECT_EQ((*pending)->policy(), records::LINEAR_TS);

  std::vector<std::string> due;
  ASSERT_THAT(store
                  .ScanDeadlines(kTime + 60'000'001, 10,
                                 [&](int64_t us, std::string_view id) {
                                   EXPECT_EQ(us, kTime + 60'000'000);
                                   due.emplace_back(id);
                                   return true;
                                 })
                  .status(),
              IsOk());
  EXPECT_EQ(due, std::vector<std::string>{"ev-1"});

  int events = 0;
  ASSERT_THAT(store
                  .ScanEvents(0, 10,
                              [&](uint64_t seq, const LogEvent& e) {
                                EXPECT_EQ(seq, 5u);
                                EXPECT_EQ(e.type(), records::REWARD);
                                EXPECT_EQ(e.event_id(), "ev-0");
                                ++events;
                                return true;
                              })
                  .status(),
              IsOk());
  EXPECT_EQ(events, 1);

  absl::StatusOr<std::optional<OutcomeRecord>> outcome = store.GetOutcome("ev-0");
  ASSERT_THAT(outcome, IsOk());
  ASSERT_TRUE(outcome->has_value());
  EXPECT_EQ((*outcome)->outcome(), records::REWARDED);

  int decisions = 0;
  ASSERT_THAT(store.ScanDecisions(kModelId, 0, std::numeric_limits<int64_t>::max(),
                                  [&](const DecisionLogRecord& r) {
                                    EXPECT_EQ(r.event_id(), "ev-0");
                                    EXPECT_EQ(r.chosen_arm(), "arm-a");
                                    EXPECT_EQ(r.outcome(), records::REWARDED);
                                    ++decisions;
                                    return true;
                                  }),
              IsOk());
  EXPECT_EQ(decisions, 1);

  absl::StatusOr<ModelCounters> counters = store.GetCounters(kModelId);
  ASSERT_THAT(counters, IsOk());
  EXPECT_EQ(counters->decisions(), 10);
  EXPECT_EQ(counters->defaulted(), 5);

  int samples = 0;
  ASSERT_THAT(store.ScanRegretSlots(kModelId, RegretPart::kReservoir,
                                    [&](int slot, bandit::RegretSample s) {
                                      EXPECT_EQ(slot, 0);
                                      EXPECT_EQ(s.arms.size(), 2u);
                                      EXPECT_EQ(s.chosen, 1);
                                      ++samples;
                                      return true;
                                    }),
              IsOk());
  EXPECT_EQ(samples, 1);

  absl::StatusOr<uint64_t> cursor = store.GetLearnerCursor();
  ASSERT_THAT(cursor, IsOk());
  EXPECT_EQ(*cursor, 6u);
  absl::StatusOr<uint64_t> next = store.GetNextModelId();
  ASSERT_THAT(next, IsOk());
  EXPECT_EQ(*next, 8u);
}

// The current code writes exactly the fixture's bytes: a format change cannot slip in unnoticed.
TEST_F(FormatFixtureTest, CurrentCodeWritesTheFixtureBytes) {
  {
    absl::StatusOr<std::unique_ptr<Store>> store = Store::Open(StoreOptions{.path = path_});
    ASSERT_THAT(store, IsOk());
    WriteEveryKind(**store);
  }
  std::ifstream in(FixturePath());
  ASSERT_TRUE(in);
  std::set<std::string> expected;
  for (std::string line; std::getline(in, line);) {
    if (!line.empty() && line[0] != '#') expected.insert(line);
  }
  std::set<std::string> written;
  for (const auto& [cf, key, value] : DumpRaw()) {
    written.insert(cf + " " + Hex(key) + " " + Hex(value));
  }
  EXPECT_EQ(written, expected);
}

}  // namespace
}  // namespace storage
