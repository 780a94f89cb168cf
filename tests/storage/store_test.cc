// storage::Store against a real RocksDB in a fresh temporary directory: every value round trip,
// the scan orders and bounds, range deletes, batch atomicity across reopen, corrupt values and
// the directory lock.
#include "storage/store.h"

#include <rocksdb/db.h>
#include <rocksdb/options.h>

#include <cstdint>
#include <cstdlib>
#include <filesystem>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "tests/testutil/status_matchers.h"

namespace storage {
namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;
using ::testutil::IsOk;
using ::testutil::StatusIs;

constexpr int64_t kMin = std::numeric_limits<int64_t>::min();
constexpr int64_t kMax = std::numeric_limits<int64_t>::max();

class StoreTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/store_test-XXXXXX";
    ASSERT_NE(mkdtemp(tmpl), nullptr);
    root_ = tmpl;
    path_ = root_ + "/db";
    Reopen();
  }
  void TearDown() override {
    store_.reset();
    std::error_code ec;
    std::filesystem::remove_all(root_, ec);
  }

  // Closes the store (if open) and opens it again on the same directory.
  void Reopen() {
    store_.reset();
    absl::StatusOr<std::unique_ptr<Store>> s = Store::Open(StoreOptions{.path = path_});
    ASSERT_THAT(s, IsOk());
    store_ = *std::move(s);
  }

  void Commit(Batch& batch) { ASSERT_THAT(store_->Commit(batch), IsOk()); }

  std::vector<std::pair<int64_t, std::string>> Deadlines(int64_t before_us, int limit = 1000) {
    std::vector<std::pair<int64_t, std::string>> out;
    absl::StatusOr<int> n =
        store_->ScanDeadlines(before_us, limit, [&](int64_t us, std::string_view id) {
          out.emplace_back(us, std::string(id));
          return true;
        });
    EXPECT_THAT(n, IsOk());
    if (n.ok()) {
      EXPECT_EQ(*n, static_cast<int>(out.size()));
    }
    return out;
  }

  std::vector<std::string> Decisions(uint64_t model_id, int64_t start_us, int64_t end_us) {
    std::vector<std::string> ids;
    EXPECT_THAT(store_->ScanDecisions(model_id, start_us, end_us,
                                      [&](const bandit::storage::v1::DecisionLogRecord& r) {
                                        ids.push_back(r.event_id());
                                        return true;
                                      }),
                IsOk());
    return ids;
  }

  std::string root_;
  std::string path_;
  std::unique_ptr<Store> store_;
};

StoredModel MakeModel(const std::string& name, uint64_t id) {
  StoredModel m;
  m.set_model_id(id);
  m.mutable_model()->mutable_spec()->set_name(name);
  m.mutable_model()->mutable_spec()->set_policy(bandit::storage::v1::LINUCB);
  m.mutable_model()->mutable_spec()->set_context_dim(7);
  m.mutable_model()->set_version(3);
  return m;
}

PendingDecision MakePending(const std::string& event_id, uint64_t model_id, int64_t deadline_us) {
  PendingDecision p;
  p.set_model_id(model_id);
  p.set_model("m");
  p.set_event_id(event_id);
  // 1 ms before the deadline, but not below int64's minimum (the deadline scan test uses it).
  p.set_decision_time_us(deadline_us >= std::numeric_limits<int64_t>::min() + 1000
                             ? deadline_us - 1000
                             : deadline_us);
  p.set_deadline_us(deadline_us);
  p.add_context(0.5);
  p.add_context(-2.25);
  p.add_candidate_arms("a");
  p.add_candidate_arms("b");
  p.set_chosen_index(1);
  p.set_propensity(0.75);
  p.set_policy(bandit::storage::v1::LINEAR_TS);
  return p;
}

bandit::storage::v1::DecisionLogRecord MakeRecord(const std::string& event_id) {
  bandit::storage::v1::DecisionLogRecord r;
  r.set_model("m");
  r.set_event_id(event_id);
  r.add_context(1.5);
  r.set_chosen_arm("a");
  r.set_reward(1.0);
  r.set_outcome(bandit::storage::v1::REWARDED);
  return r;
}

bandit::Posterior MakePosterior(double scale) {
  bandit::Posterior p(3, bandit::PosteriorOptions{.ridge_lambda = 2.0, .forgetting_half_life = 0.0});
  for (int i = 0; i < 5; ++i) {
    Eigen::Vector3d x(1.0, scale * i, -0.5 * i);
    p.Update(x, 0.1 * i + scale, 1.0, static_cast<double>(i));
  }
  return p;
}

// S, b and the counters are the stored state (derived A^-1 and theta are recomputed by Decode),
// and the encoding stores them as raw doubles, so they must come back bit-identical.
void ExpectSamePosterior(const bandit::Posterior& got, const bandit::Posterior& want) {
  EXPECT_EQ(got.dim(), want.dim());
  EXPECT_EQ(got.options().ridge_lambda, want.options().ridge_lambda);
  EXPECT_EQ(got.options().forgetting_half_life, want.options().forgetting_half_life);
  EXPECT_EQ(got.stats_xx(), want.stats_xx());
  EXPECT_EQ(got.stats_xr(), want.stats_xr());
  EXPECT_EQ(got.weight_sum(), want.weight_sum());
  EXPECT_EQ(got.reward_sum(), want.reward_sum());
  EXPECT_EQ(got.update_count(), want.update_count());
  EXPECT_EQ(got.as_of_time(), want.as_of_time());
}

bandit::RegretSample MakeSample(int64_t index) {
  bandit::RegretSample s;
  s.index = index;
  s.time = 12.5 + index;
  s.arms = {"x", "y"};
  s.features = Eigen::MatrixXd::Constant(2, 2, 0.25 * index);
  s.chosen = 1;
  s.propensity = 0.5;
  s.reward = 1.0;
  return s;
}

LogEvent MakeEvent(const std::string& id) {
  LogEvent e;
  e.set_type(bandit::storage::v1::REWARD);
  e.set_event_id(id);
  e.set_reward(0.5);
  return e;
}

std::vector<uint64_t> EventSeqs(Store& store, uint64_t from, int limit) {
  std::vector<uint64_t> seqs;
  EXPECT_THAT(store.ScanEvents(from, limit,
                               [&](uint64_t seq, const LogEvent&) {
                                 seqs.push_back(seq);
                                 return true;
                               }),
              IsOk());
  return seqs;
}

TEST_F(StoreTest, EmptyStoreDefaults) {
  EXPECT_THAT(*store_->ListModels(), ::testing::IsEmpty());
  EXPECT_EQ(*store_->GetModel("nope"), std::nullopt);
  EXPECT_FALSE(store_->GetArm(1, "a")->has_value());
  EXPECT_EQ(*store_->CountArms(1), 0);
  EXPECT_FALSE(store_->GetPending("e")->has_value());
  EXPECT_FALSE(store_->GetOutcome("e")->has_value());
  EXPECT_EQ(store_->GetCounters(1)->decisions(), 0);
  EXPECT_EQ(*store_->GetLearnerCursor(), 0u);
  EXPECT_EQ(*store_->GetNextModelId(), 1u);
  EXPECT_EQ(*store_->EndOfEvents(), 0u);
  EXPECT_THAT(Deadlines(kMax), ::testing::IsEmpty());
}

TEST_F(StoreTest, ModelRoundTripListAndDelete) {
  Batch b = store_->NewBatch();
  b.PutModel(MakeModel("beta", 2));
  b.PutModel(MakeModel("alpha", 1));
  b.SetNextModelId(3);
  EXPECT_EQ(b.Count(), 3u);
  Commit(b);

  absl::StatusOr<std::optional<StoredModel>> got = store_->GetModel("alpha");
  ASSERT_THAT(got, IsOk());
  ASSERT_TRUE(got->has_value());
  EXPECT_EQ((*got)->SerializeAsString(), MakeModel("alpha", 1).SerializeAsString());
  absl::StatusOr<std::vector<StoredModel>> all = store_->ListModels();
  ASSERT_THAT(all, IsOk());
  ASSERT_EQ(all->size(), 2u);
  EXPECT_EQ((*all)[0].model().spec().name(), "alpha");  // key (name) order
  EXPECT_EQ((*all)[1].model().spec().name(), "beta");
  EXPECT_EQ(*store_->GetNextModelId(), 3u);

  Batch d = store_->NewBatch();
  d.DeleteModelRow("alpha");
  Commit(d);
  EXPECT_FALSE(store_->GetModel("alpha")->has_value());
  EXPECT_TRUE(store_->GetModel("beta")->has_value());
}

TEST_F(StoreTest, ArmRoundTripCountAndScan) {
  const bandit::Posterior p1 = MakePosterior(1.0), p2 = MakePosterior(-3.0);
  Batch b = store_->NewBatch();
  b.PutArm(7, "arm-b", p2);
  b.PutArm(7, "arm-a", p1);
  b.PutArm(8, "arm-a", p2);  // same arm id under another model id
  Commit(b);

  absl::StatusOr<std::optional<bandit::Posterior>> got = store_->GetArm(7, "arm-a");
  ASSERT_THAT(got, IsOk());
  ASSERT_TRUE(got->has_value());
  ExpectSamePosterior(**got, p1);
  ExpectSamePosterior(**store_->GetArm(8, "arm-a"), p2);
  EXPECT_FALSE(store_->GetArm(7, "arm-c")->has_value());
  EXPECT_EQ(*store_->CountArms(7), 2);
  EXPECT_EQ(*store_->CountArms(8), 1);
  EXPECT_EQ(*store_->CountArms(9), 0);

  std::vector<std::string> names;
  ASSERT_THAT(store_->ScanArms(7,
                               [&](std::string_view arm, bandit::Posterior p) {
                                 names.emplace_back(arm);
                                 ExpectSamePosterior(p, arm == "arm-a" ? p1 : p2);
                                 return true;
                               }),
              IsOk());
  EXPECT_THAT(names, ElementsAre("arm-a", "arm-b"));
}

// GetArms (one MultiGet) against GetArm one by one: stored arms, absent ones, another model's
// arm of the same name and a repeated id, from the memtable and after a reopen.
TEST_F(StoreTest, GetArmsReadsWhatGetArmReadsInOrder) {
  Batch b = store_->NewBatch();
  b.PutArm(7, "arm-a", MakePosterior(1.0));
  b.PutArm(7, "arm-b", MakePosterior(-3.0));
  b.PutArm(8, "arm-c", MakePosterior(2.0));
  Commit(b);
  const std::vector<std::string_view> arms = {"arm-b", "arm-c", "arm-a", "nope", "arm-b"};
  for (int round = 0; round < 2; ++round) {
    std::vector<std::optional<bandit::Posterior>> got;
    ASSERT_THAT(store_->GetArms(7, arms, &got), IsOk());
    ASSERT_EQ(got.size(), arms.size());
    for (size_t i = 0; i < arms.size(); ++i) {
      absl::StatusOr<std::optional<bandit::Posterior>> one = store_->GetArm(7, arms[i]);
      ASSERT_THAT(one, IsOk());
      ASSERT_EQ(got[i].has_value(), one->has_value()) << arms[i];
      if (got[i].has_value()) ExpectSamePosterior(*got[i], **one);
    }
    EXPECT_FALSE(got[1].has_value()) << "arm-c belongs to model 8";
    EXPECT_FALSE(got[3].has_value());
    Reopen();
  }
  std::vector<std::optional<bandit::Posterior>> none;
  ASSERT_THAT(store_->GetArms(7, {}, &none), IsOk());
  EXPECT_TRUE(none.empty());
}

// A clean close flushes the memtables, so a reopen has no WAL to replay: the commits are in
// SST files and every WAL left is empty.
TEST_F(StoreTest, CleanCloseLeavesNoWalToReplay) {
  Batch b = store_->NewBatch();
  b.PutArm(1, "a", MakePosterior(1.0));
  b.PutPending(MakePending("ev", 1, 77));
  Commit(b);
  store_.reset();
  int ssts = 0;
  for (const auto& e : std::filesystem::directory_iterator(path_)) {
    if (e.path().extension() == ".sst") ++ssts;
    if (e.path().extension() == ".log") EXPECT_EQ(e.file_size(), 0u) << e.path();
  }
  EXPECT_GT(ssts, 0);
  Reopen();
  ExpectSamePosterior(**store_->GetArm(1, "a"), MakePosterior(1.0));
  EXPECT_TRUE(store_->GetPending("ev")->has_value());
}

TEST_F(StoreTest, PendingAndDeadlineIndex) {
  const PendingDecision p = MakePending("ev1", 4, 5'000'000);
  Batch b = store_->NewBatch();
  b.PutPending(p);
  b.PutPending(MakePending("ev2", 4, 6'000'000));
  Commit(b);

  absl::StatusOr<std::optional<PendingDecision>> got = store_->GetPending("ev1");
  ASSERT_THAT(got, IsOk());
  ASSERT_TRUE(got->has_value());
  EXPECT_EQ((*got)->SerializeAsString(), p.SerializeAsString());
  EXPECT_THAT(Deadlines(kMax), ElementsAre(std::pair<int64_t, std::string>(5'000'000, "ev1"),
                                           std::pair<int64_t, std::string>(6'000'000, "ev2")));
  int pending = 0;
  ASSERT_THAT(store_->ScanPending([&](const PendingDecision&) { return ++pending, true; }), IsOk());
  EXPECT_EQ(pending, 2);

  // DeletePending removes both the row and its index entry.
  Batch d = store_->NewBatch();
  d.DeletePending(p);
  Commit(d);
  EXPECT_FALSE(store_->GetPending("ev1")->has_value());
  EXPECT_TRUE(store_->GetPending("ev2")->has_value());
  EXPECT_THAT(Deadlines(kMax), ElementsAre(std::pair<int64_t, std::string>(6'000'000, "ev2")));
}

TEST_F(StoreTest, ScanDeadlinesOrdersSignedTimesAndBoundIsExclusive) {
  // Inserted out of order, including negative times (plain two's-complement big-endian keys
  // would sort them after the positive ones) and the int64 extremes.
  const std::vector<int64_t> times = {5, -1, kMax - 1, 0, kMin, -5'000'000'000'000, 1,
                                      4'102'444'800'000'000 /* year 2100 */, kMin + 1};
  Batch b = store_->NewBatch();
  for (size_t i = 0; i < times.size(); ++i) {
    b.PutPending(MakePending("e" + std::to_string(i), 1, times[i]));
  }
  // Two entries at the same deadline: ordered by event id.
  b.PutPending(MakePending("z-same", 1, 5));
  b.PutPending(MakePending("a-same", 1, 5));
  Commit(b);

  std::vector<int64_t> got;
  for (const auto& [us, id] : Deadlines(kMax)) got.push_back(us);
  EXPECT_THAT(got, ElementsAre(kMin, kMin + 1, -5'000'000'000'000, -1, 0, 1, 5, 5, 5,
                               4'102'444'800'000'000, kMax - 1));
  std::vector<std::string> at5;
  for (const auto& [us, id] : Deadlines(kMax)) {
    if (us == 5) at5.push_back(id);
  }
  EXPECT_THAT(at5, ElementsAre("a-same", "e0", "z-same"));

  // before_us is exclusive: an entry at exactly before_us is not visited.
  EXPECT_EQ(Deadlines(5).size(), 6u);   // kMin .. 1
  EXPECT_EQ(Deadlines(6).size(), 9u);   // ... and the three at 5
  EXPECT_EQ(Deadlines(0).size(), 4u);   // the negative ones
  EXPECT_EQ(Deadlines(-1).size(), 3u);
  EXPECT_EQ(Deadlines(kMin + 1).size(), 1u);
  EXPECT_TRUE(Deadlines(kMin).empty());
  EXPECT_EQ(Deadlines(kMax - 1).size(), 10u);
  EXPECT_EQ(Deadlines(kMax).size(), 11u);

  // limit and early stop.
  EXPECT_EQ(Deadlines(kMax, 3).size(), 3u);
  int calls = 0;
  absl::StatusOr<int> n = store_->ScanDeadlines(kMax, 100, [&](int64_t, std::string_view) {
    return ++calls < 2;
  });
  ASSERT_THAT(n, IsOk());
  EXPECT_EQ(*n, 2);
  EXPECT_EQ(calls, 2);
}

TEST_F(StoreTest, EventsScanFromLimitStopEndAndTrim) {
  Batch b = store_->NewBatch();
  for (uint64_t seq : {0u, 1u, 2u, 3u, 255u, 256u, 1000u}) {
    b.PutEvent(seq, MakeEvent("ev" + std::to_string(seq)));
  }
  Commit(b);

  EXPECT_EQ(*store_->EndOfEvents(), 1001u);
  EXPECT_THAT(EventSeqs(*store_, 0, 100), ElementsAre(0, 1, 2, 3, 255, 256, 1000));
  EXPECT_THAT(EventSeqs(*store_, 2, 3), ElementsAre(2, 3, 255));  // big-endian: 255 < 256
  EXPECT_THAT(EventSeqs(*store_, 4, 100), ElementsAre(255, 256, 1000));
  EXPECT_THAT(EventSeqs(*store_, 1001, 100), ::testing::IsEmpty());
  EXPECT_THAT(EventSeqs(*store_, 0, 0), ::testing::IsEmpty());

  // The event itself round-trips; early stop counts the visit that stopped.
  std::vector<std::string> ids;
  absl::StatusOr<int> n = store_->ScanEvents(1, 100, [&](uint64_t, const LogEvent& e) {
    ids.push_back(e.event_id());
    EXPECT_EQ(e.SerializeAsString(), MakeEvent(e.event_id()).SerializeAsString());
    return ids.size() < 2;
  });
  ASSERT_THAT(n, IsOk());
  EXPECT_EQ(*n, 2);
  EXPECT_THAT(ids, ElementsAre("ev1", "ev2"));

  // TrimEvents(0, 0) is an empty range: a no-op that must not fail the batch it is in.
  Batch none = store_->NewBatch();
  none.TrimEvents(0, 0);
  none.SetNextModelId(5);
  Commit(none);
  EXPECT_EQ(*store_->GetNextModelId(), 5u);
  EXPECT_EQ(EventSeqs(*store_, 0, 100).size(), 7u);

  // TrimEvents(0, end) deletes seq < end only.
  Batch t = store_->NewBatch();
  t.TrimEvents(0, 256);
  t.SetLearnerCursor(256);
  Commit(t);
  EXPECT_THAT(EventSeqs(*store_, 0, 100), ElementsAre(256, 1000));
  EXPECT_EQ(*store_->GetLearnerCursor(), 256u);
  EXPECT_EQ(*store_->EndOfEvents(), 1001u);

  // Trimming everything empties the log; EndOfEvents is then 0, so the server must take
  // max(cursor, EndOfEvents) as its next sequence number (server/event_log.cc does).
  Batch all = store_->NewBatch();
  all.TrimEvents(0, 1001);
  Commit(all);
  EXPECT_THAT(EventSeqs(*store_, 0, 100), ::testing::IsEmpty());
  EXPECT_EQ(*store_->EndOfEvents(), 0u);
}

TEST_F(StoreTest, OutcomeCountersCursorRoundTrip) {
  OutcomeRecord o;
  o.set_model_id(3);
  o.set_outcome(bandit::storage::v1::DEFAULTED);
  o.set_finalize_time_us(-77);
  o.set_decision_time_us(-99);
  ModelCounters c;
  c.set_decisions(10);
  c.set_rewarded(4);
  c.set_defaulted(5);
  c.set_duplicate_rewards(1);
  c.set_unknown_rewards(2);
  c.set_late_rewards(3);
  c.set_reward_sum(3.5);
  Batch b = store_->NewBatch();
  b.PutOutcome("ev", o);
  b.PutCounters(3, c);
  b.SetLearnerCursor(0x0102030405060708ULL);
  b.SetNextModelId(42);
  Commit(b);

  EXPECT_EQ((*store_->GetOutcome("ev"))->SerializeAsString(), o.SerializeAsString());
  EXPECT_EQ(store_->GetCounters(3)->SerializeAsString(), c.SerializeAsString());
  EXPECT_EQ(store_->GetCounters(4)->decisions(), 0);
  EXPECT_EQ(*store_->GetLearnerCursor(), 0x0102030405060708ULL);
  EXPECT_EQ(*store_->GetNextModelId(), 42u);

  Batch d = store_->NewBatch();
  d.DeleteOutcome("ev");
  Commit(d);
  EXPECT_FALSE(store_->GetOutcome("ev")->has_value());
}

TEST_F(StoreTest, RegretSlotsRoundTripByPartInSlotOrder) {
  Batch b = store_->NewBatch();
  b.PutRegretSlot(5, RegretPart::kReservoir, 300, MakeSample(3));
  b.PutRegretSlot(5, RegretPart::kReservoir, 2, MakeSample(2));
  b.PutRegretSlot(5, RegretPart::kRecent, 0, MakeSample(9));
  b.PutRegretSlot(6, RegretPart::kReservoir, 1, MakeSample(1));
  Commit(b);

  std::vector<int> slots;
  std::vector<int64_t> indices;
  ASSERT_THAT(store_->ScanRegretSlots(5, RegretPart::kReservoir,
                                      [&](int slot, bandit::RegretSample s) {
                                        slots.push_back(slot);
                                        indices.push_back(s.index);
                                        const bandit::RegretSample want = MakeSample(s.index);
                                        EXPECT_EQ(s.time, want.time);
                                        EXPECT_EQ(s.arms, want.arms);
                                        EXPECT_EQ(s.features, want.features);
                                        EXPECT_EQ(s.chosen, want.chosen);
                                        EXPECT_EQ(s.propensity, want.propensity);
                                        EXPECT_EQ(s.reward, want.reward);
                                        return true;
                                      }),
              IsOk());
  EXPECT_THAT(slots, ElementsAre(2, 300));
  EXPECT_THAT(indices, ElementsAre(2, 3));
  indices.clear();
  ASSERT_THAT(store_->ScanRegretSlots(5, RegretPart::kRecent,
                                      [&](int, bandit::RegretSample s) {
                                        indices.push_back(s.index);
                                        return true;
                                      }),
              IsOk());
  EXPECT_THAT(indices, ElementsAre(9));
}

TEST_F(StoreTest, ScanDecisionsHalfOpenRangeInTimeOrder) {
  Batch b = store_->NewBatch();
  b.PutDecisionRecord(1, 300, MakeRecord("t300"));
  b.PutDecisionRecord(1, -50, MakeRecord("tneg50"));
  b.PutDecisionRecord(1, 100, MakeRecord("t100b"));
  b.PutDecisionRecord(1, 100, MakeRecord("t100a"));
  b.PutDecisionRecord(1, 200, MakeRecord("t200"));
  b.PutDecisionRecord(2, 150, MakeRecord("other-model"));
  Commit(b);

  EXPECT_THAT(Decisions(1, kMin, kMax), ElementsAre("tneg50", "t100a", "t100b", "t200", "t300"));
  EXPECT_THAT(Decisions(1, 100, 300), ElementsAre("t100a", "t100b", "t200"));  // [100, 300)
  EXPECT_THAT(Decisions(1, 101, 301), ElementsAre("t200", "t300"));
  EXPECT_THAT(Decisions(1, -50, 0), ElementsAre("tneg50"));
  EXPECT_THAT(Decisions(1, 100, 100), ::testing::IsEmpty());
  EXPECT_THAT(Decisions(1, 300, 100), ::testing::IsEmpty());
  EXPECT_THAT(Decisions(2, kMin, kMax), ElementsAre("other-model"));
  EXPECT_THAT(Decisions(3, kMin, kMax), ::testing::IsEmpty());

  // The record itself round-trips, and a deleted one disappears.
  std::string bytes;
  ASSERT_THAT(store_->ScanDecisions(1, 200, 201,
                                    [&](const bandit::storage::v1::DecisionLogRecord& r) {
                                      bytes = r.SerializeAsString();
                                      return true;
                                    }),
              IsOk());
  EXPECT_EQ(bytes, MakeRecord("t200").SerializeAsString());
  Batch d = store_->NewBatch();
  d.DeleteDecisionRecord(1, 100, "t100a");
  Commit(d);
  EXPECT_THAT(Decisions(1, kMin, kMax), ElementsAre("tneg50", "t100b", "t200", "t300"));
}

TEST_F(StoreTest, DeleteModelDataRemovesOnlyThatModel) {
  // Model ids 1 and 2 are adjacent, so an off-by-one in the range end would delete model 2's
  // counters row (key exactly Be64(2)).
  ModelCounters c;
  c.set_decisions(5);
  Batch b = store_->NewBatch();
  for (uint64_t id : {1u, 2u}) {
    b.PutArm(id, "a", MakePosterior(1.0));
    b.PutArm(id, "b", MakePosterior(2.0));
    b.PutDecisionRecord(id, 10, MakeRecord("d" + std::to_string(id)));
    b.PutCounters(id, c);
    b.PutRegretSlot(id, RegretPart::kReservoir, 0, MakeSample(0));
    b.PutRegretSlot(id, RegretPart::kRecent, 0, MakeSample(1));
  }
  b.PutModel(MakeModel("one", 1));
  b.PutPending(MakePending("p1", 1, 100));
  Commit(b);

  Batch d = store_->NewBatch();
  d.DeleteModelData(1);
  Commit(d);

  auto count_regret = [&](uint64_t id, RegretPart part) {
    int n = 0;
    EXPECT_THAT(store_->ScanRegretSlots(id, part, [&](int, bandit::RegretSample) {
      return ++n, true;
    }),
                IsOk());
    return n;
  };
  EXPECT_EQ(*store_->CountArms(1), 0);
  EXPECT_THAT(Decisions(1, kMin, kMax), ::testing::IsEmpty());
  EXPECT_EQ(store_->GetCounters(1)->decisions(), 0);
  EXPECT_EQ(count_regret(1, RegretPart::kReservoir), 0);
  EXPECT_EQ(count_regret(1, RegretPart::kRecent), 0);

  EXPECT_EQ(*store_->CountArms(2), 2);
  EXPECT_THAT(Decisions(2, kMin, kMax), ElementsAre("d2"));
  EXPECT_EQ(store_->GetCounters(2)->decisions(), 5);
  EXPECT_EQ(count_regret(2, RegretPart::kReservoir), 1);
  EXPECT_EQ(count_regret(2, RegretPart::kRecent), 1);

  // Not keyed by model id, so untouched (the caller deletes them separately).
  EXPECT_TRUE(store_->GetModel("one")->has_value());
  EXPECT_TRUE(store_->GetPending("p1")->has_value());

  // The range deletes persist across a reopen (WAL replay) like point writes.
  Reopen();
  EXPECT_EQ(*store_->CountArms(1), 0);
  EXPECT_EQ(store_->GetCounters(1)->decisions(), 0);
  EXPECT_EQ(*store_->CountArms(2), 2);
  EXPECT_EQ(store_->GetCounters(2)->decisions(), 5);
}

TEST_F(StoreTest, CommittedBatchSurvivesReopenWhole) {
  {
    Batch b = store_->NewBatch();
    b.PutModel(MakeModel("m", 1));
    b.PutArm(1, "a", MakePosterior(1.0));
    b.PutPending(MakePending("ev", 1, 77));
    b.PutEvent(0, MakeEvent("ev"));
    b.SetLearnerCursor(0);
    b.SetNextModelId(2);
    Commit(b);
  }
  Reopen();
  EXPECT_TRUE(store_->GetModel("m")->has_value());
  ExpectSamePosterior(**store_->GetArm(1, "a"), MakePosterior(1.0));
  EXPECT_TRUE(store_->GetPending("ev")->has_value());
  EXPECT_THAT(Deadlines(kMax), ElementsAre(std::pair<int64_t, std::string>(77, "ev")));
  EXPECT_EQ(*store_->EndOfEvents(), 1u);
  EXPECT_EQ(*store_->GetNextModelId(), 2u);
}

TEST_F(StoreTest, UncommittedBatchLeavesNothing) {
  {
    Batch b = store_->NewBatch();
    b.PutModel(MakeModel("m", 1));
    b.PutArm(1, "a", MakePosterior(1.0));
    b.PutPending(MakePending("ev", 1, 77));
    b.PutEvent(0, MakeEvent("ev"));
    b.SetNextModelId(2);
    EXPECT_EQ(b.Count(), 6u);  // PutPending is two writes
    // Not visible before Commit either.
    EXPECT_FALSE(store_->GetModel("m")->has_value());
  }  // dropped without Commit
  Reopen();
  EXPECT_THAT(*store_->ListModels(), ::testing::IsEmpty());
  EXPECT_FALSE(store_->GetArm(1, "a")->has_value());
  EXPECT_FALSE(store_->GetPending("ev")->has_value());
  EXPECT_TRUE(Deadlines(kMax).empty());
  EXPECT_EQ(*store_->EndOfEvents(), 0u);
  EXPECT_EQ(*store_->GetNextModelId(), 1u);
}

TEST_F(StoreTest, LaterBatchOverwritesAndSurvivesReopen) {
  Batch b1 = store_->NewBatch();
  b1.PutArm(1, "a", MakePosterior(1.0));
  Commit(b1);
  Batch b2 = store_->NewBatch();
  b2.PutArm(1, "a", MakePosterior(5.0));
  b2.PutCounters(1, ModelCounters());
  Commit(b2);
  Reopen();
  ExpectSamePosterior(**store_->GetArm(1, "a"), MakePosterior(5.0));
  // And once more, after the memtable has been recovered from the WAL and reopened again.
  Reopen();
  ExpectSamePosterior(**store_->GetArm(1, "a"), MakePosterior(5.0));
}

// Writes `value` under `key` in column family `cf_name` through a raw RocksDB handle on the
// closed store's directory.
void RawPut(const std::string& path, const std::string& cf_name, const std::string& key,
            const std::string& value) {
  std::vector<std::string> names;
  ASSERT_TRUE(rocksdb::DB::ListColumnFamilies(rocksdb::DBOptions(), path, &names).ok());
  std::vector<rocksdb::ColumnFamilyDescriptor> cfs;
  for (const std::string& n : names) cfs.emplace_back(n, rocksdb::ColumnFamilyOptions());
  std::vector<rocksdb::ColumnFamilyHandle*> handles;
  rocksdb::DB* raw = nullptr;
  rocksdb::Status s = rocksdb::DB::Open(rocksdb::DBOptions(), path, cfs, &handles, &raw);
  ASSERT_TRUE(s.ok()) << s.ToString();
  std::unique_ptr<rocksdb::DB> db(raw);
  rocksdb::ColumnFamilyHandle* target = nullptr;
  for (size_t i = 0; i < names.size(); ++i) {
    if (names[i] == cf_name) target = handles[i];
  }
  ASSERT_NE(target, nullptr) << cf_name;
  s = db->Put(rocksdb::WriteOptions(), target, key, value);
  EXPECT_TRUE(s.ok()) << s.ToString();
  for (auto* h : handles) EXPECT_TRUE(db->DestroyColumnFamilyHandle(h).ok());
  EXPECT_TRUE(db->Close().ok());
}

std::string Be64ForTest(uint64_t v) {
  std::string s;
  for (int i = 7; i >= 0; --i) s.push_back(static_cast<char>((v >> (8 * i)) & 0xFF));
  return s;
}

TEST_F(StoreTest, CorruptArmValueIsDataLoss) {
  Batch b = store_->NewBatch();
  b.PutArm(1, "good", MakePosterior(1.0));
  Commit(b);
  store_.reset();
  // Garbage, a truncated encoding and an empty value: none may crash.
  RawPut(path_, "arms", Be64ForTest(1) + "bad", "\xff\x00garbage-bytes-here");
  const std::string truncated = MakePosterior(1.0).Encode().substr(0, 9);
  RawPut(path_, "arms", Be64ForTest(1) + "short", truncated);
  RawPut(path_, "arms", Be64ForTest(1) + "empty", "");
  Reopen();

  EXPECT_THAT(store_->GetArm(1, "bad"), StatusIs(absl::StatusCode::kDataLoss, ::testing::_));
  EXPECT_THAT(store_->GetArm(1, "short"), StatusIs(absl::StatusCode::kDataLoss, ::testing::_));
  EXPECT_THAT(store_->GetArm(1, "empty"), StatusIs(absl::StatusCode::kDataLoss, ::testing::_));
  EXPECT_THAT(store_->ScanArms(1, [](std::string_view, bandit::Posterior) { return true; }),
              StatusIs(absl::StatusCode::kDataLoss, ::testing::_));
  // The good row is still readable.
  ExpectSamePosterior(**store_->GetArm(1, "good"), MakePosterior(1.0));
}

TEST_F(StoreTest, CorruptProtoValuesAreDataLoss) {
  store_.reset();
  RawPut(path_, "models", "m", "\x07not-a-version");          // unknown version byte
  RawPut(path_, "pending", "ev", std::string("\x01\xff\xff\xff", 4));  // truncated varint tag
  RawPut(path_, "meta", "learner_cursor", "abc");             // not 8 bytes
  RawPut(path_, "regret", Be64ForTest(1) + std::string(1, '\0') + std::string(4, '\0'), "junk");
  Reopen();
  EXPECT_THAT(store_->GetModel("m"),
              StatusIs(absl::StatusCode::kDataLoss, HasSubstr("version")));
  EXPECT_THAT(store_->ListModels(), StatusIs(absl::StatusCode::kDataLoss, ::testing::_));
  EXPECT_THAT(store_->GetPending("ev"), StatusIs(absl::StatusCode::kDataLoss, ::testing::_));
  EXPECT_THAT(store_->ScanPending([](const PendingDecision&) { return true; }),
              StatusIs(absl::StatusCode::kDataLoss, ::testing::_));
  EXPECT_THAT(store_->GetLearnerCursor(), StatusIs(absl::StatusCode::kDataLoss, ::testing::_));
  EXPECT_THAT(store_->ScanRegretSlots(1, RegretPart::kReservoir,
                                      [](int, bandit::RegretSample) { return true; }),
              StatusIs(absl::StatusCode::kDataLoss, ::testing::_));
}

TEST_F(StoreTest, SecondOpenOnLockedDirectoryFails) {
  absl::StatusOr<std::unique_ptr<Store>> second = Store::Open(StoreOptions{.path = path_});
  EXPECT_THAT(second, StatusIs(absl::StatusCode::kUnavailable, HasSubstr("lock")));
  // The first store is unaffected, and once it is closed the directory opens again.
  Batch b = store_->NewBatch();
  b.SetNextModelId(9);
  Commit(b);
  Reopen();
  EXPECT_EQ(*store_->GetNextModelId(), 9u);
}

TEST_F(StoreTest, EmptyPathIsInvalidArgument) {
  EXPECT_THAT(Store::Open(StoreOptions{}),
              StatusIs(absl::StatusCode::kInvalidArgument, ::testing::_));
}

TEST_F(StoreTest, UnusableDirectoryFailsCleanly) {
  // A regular file where the directory should be.
  const std::string file = root_ + "/file";
  { std::FILE* f = std::fopen(file.c_str(), "w"); ASSERT_NE(f, nullptr); std::fclose(f); }
  EXPECT_THAT(Store::Open(StoreOptions{.path = file}),
              StatusIs(absl::StatusCode::kUnavailable, ::testing::_));
}

// A replica's per-model rejection totals (meta replica_rejections/<model id>): absent until
// written, stored whole across a reopen, per model, and removed with the model's data.
TEST_F(StoreTest, ReplicaRejectionTotalsRoundTripPerModelAndLeaveWithTheModel) {
  EXPECT_EQ(*store_->GetReplicaRejections(7), std::nullopt);
  Batch b = store_->NewBatch();
  b.PutReplicaRejections(7, {.duplicate = 1, .unknown = 1LL << 40, .late = 3});
  b.PutReplicaRejections(8, {.duplicate = 0, .unknown = 0, .late = 9});
  Commit(b);
  Reopen();
  absl::StatusOr<std::optional<Batch::RejectionTotals>> got = store_->GetReplicaRejections(7);
  ASSERT_THAT(got, IsOk());
  ASSERT_TRUE(got->has_value());
  EXPECT_EQ((*got)->duplicate, 1);
  EXPECT_EQ((*got)->unknown, 1LL << 40);
  EXPECT_EQ((*got)->late, 3);
  EXPECT_EQ((*store_->GetReplicaRejections(8))->late, 9);
  Batch d = store_->NewBatch();
  d.DeleteModelData(7);
  Commit(d);
  EXPECT_EQ(*store_->GetReplicaRejections(7), std::nullopt);
  EXPECT_TRUE(store_->GetReplicaRejections(8)->has_value());
}

}  // namespace
}  // namespace storage
