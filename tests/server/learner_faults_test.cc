// The learner never persists a posterior it did not load: with the store's SST reads failing
// (a disk error under RocksDB), a learner batch fails whole (nothing committed, the cursor stays),
// Choose and GetArm answer UNAVAILABLE instead of serving the prior, and once the fault clears
// the same events are applied and every arm ends exactly where a run without faults ends.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <rocksdb/db.h>
#include <rocksdb/options.h>

#include <cstdlib>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "server/bandit_core.h"
#include "server/clock.h"
#include "server/config.h"
#include "tests/testutil/fault_env.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

namespace v1 = ::bandit::v1;
using ::testutil::IsOk;
using ::testutil::StatusIs;

bandit::server::v1::ServerConfig Config(const std::string& dir) {
  bandit::server::v1::ServerConfig c;
  c.set_data_dir(dir);
  c.set_expiry_interval_ms(3600 * 1000);  // expiry only by hand (ExpireDue)
  ApplyConfigDefaults(&c);
  return c;
}

// Flushes every column family to SST files, so later reads go to disk, not the memtable.
void FlushToSst(const std::string& dir) {
  std::vector<std::string> names;
  ASSERT_TRUE(rocksdb::DB::ListColumnFamilies(rocksdb::DBOptions(), dir, &names).ok());
  std::vector<rocksdb::ColumnFamilyDescriptor> cfs;
  for (const auto& n : names) cfs.emplace_back(n, rocksdb::ColumnFamilyOptions());
  std::vector<rocksdb::ColumnFamilyHandle*> handles;
  rocksdb::DB* db = nullptr;
  ASSERT_TRUE(rocksdb::DB::Open(rocksdb::DBOptions(), dir, cfs, &handles, &db).ok());
  ASSERT_TRUE(db->Flush(rocksdb::FlushOptions(), handles).ok());
  for (auto* h : handles) db->DestroyColumnFamilyHandle(h);
  delete db;
}

class LearnerFaultsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/learner_faults-XXXXXX";
    ASSERT_NE(mkdtemp(tmpl), nullptr);
    root_ = tmpl;
  }
  void TearDown() override {
    std::error_code ec;
    std::filesystem::remove_all(root_, ec);
  }

  // A model with history: 40 decisions over arms a, b, c, half rewarded.
  static void MakeHistory(BanditCore& core, const std::string& prefix) {
    v1::CreateModelRequest create;
    create.mutable_spec()->set_name("m");
    create.mutable_spec()->set_context_dim(2);
    create.mutable_spec()->mutable_reward_window()->set_seconds(60);
    if (prefix == "a") {
      ASSERT_THAT(core.admin().CreateModel(create).status(), IsOk());
    }
    for (int t = 0; t < 40; ++t) {
      v1::ChooseRequest req;
      req.set_model("m");
      req.set_event_id(prefix + std::to_string(t));
      req.mutable_context()->add_dense(0.1 * t);
      req.mutable_context()->add_dense(t % 3 == 0 ? 1.0 : -0.5);
      for (const char* arm : {"a", "b", "c"}) req.add_candidates()->set_arm_id(arm);
      v1::ChooseResponse resp;
      ASSERT_THAT(core.decisions().Choose(req, &resp), IsOk());
      if (t % 2 == 0) {
        v1::RewardRequest r;
        r.set_event_id(resp.event_id());
        r.set_reward(0.75);
        ASSERT_THAT(core.rewards().Reward(r).status(), IsOk());
      }
    }
  }

  static std::vector<v1::GetArmResponse> Arms(BanditCore& core) {
    std::vector<v1::GetArmResponse> out;
    for (const char* arm : {"a", "b", "c"}) {
      v1::GetArmRequest req;
      req.set_model("m");
      req.set_arm_id(arm);
      absl::StatusOr<v1::GetArmResponse> r = core.reports().GetArm(req);
      EXPECT_THAT(r.status(), IsOk());
      out.push_back(r.ok() ? *r : v1::GetArmResponse());
    }
    return out;
  }

  std::string root_;
};

TEST_F(LearnerFaultsTest, ReadErrorFailsTheBatchAndNothingIsOverwritten) {
  const std::string faulty_dir = root_ + "/faulty", clean_dir = root_ + "/clean";
  ManualClock clock;
  // Both directories get the same first history, flushed to SST.
  for (const std::string& dir : {faulty_dir, clean_dir}) {
    absl::StatusOr<std::unique_ptr<BanditCore>> core =
        BanditCore::Create(Config(dir), clock.AsClock());
    ASSERT_THAT(core.status(), IsOk());
    // Decisions must see the same posteriors in both runs: no background learner.
    (*core)->Shutdown();
    ASSERT_NO_FATAL_FAILURE(MakeHistory(**core, "a"));
    ASSERT_THAT((*core)->Drain(), IsOk());
    core->reset();
    ASSERT_NO_FATAL_FAILURE(FlushToSst(dir));
  }

  // The clean run: a second history on top.
  std::vector<v1::GetArmResponse> expected;
  {
    absl::StatusOr<std::unique_ptr<BanditCore>> core =
        BanditCore::Create(Config(clean_dir), clock.AsClock());
    ASSERT_THAT(core.status(), IsOk());
    (*core)->Shutdown();
    ASSERT_NO_FATAL_FAILURE(MakeHistory(**core, "b"));
    ASSERT_THAT((*core)->Drain(), IsOk());
    expected = Arms(**core);
  }

  // The faulty run: restart on the flushed directory (cold caches), then make SST reads fail.
  testutil::FaultInjectionEnv faults;
  storage::StoreOptions so = StoreOptionsOf(Config(faulty_dir));
  so.env = faults.env();
  so.block_cache_bytes = 0;  // every SST read reaches the (faulty) file system
  absl::StatusOr<std::unique_ptr<BanditCore>> core =
      BanditCore::Create(Config(faulty_dir), clock.AsClock(), &so);
  ASSERT_THAT(core.status(), IsOk());
  BanditCore& c = **core;
  c.Shutdown();  // stop the learner thread: this test applies batches itself with Drain
  faults.FailSstReads(true);

  // Choose cannot read the arms: UNAVAILABLE, not a decision on the prior.
  v1::ChooseRequest req;
  req.set_model("m");
  req.mutable_context()->add_dense(0.5);
  req.mutable_context()->add_dense(0.5);
  for (const char* arm : {"a", "b", "c"}) req.add_candidates()->set_arm_id(arm);
  v1::ChooseResponse resp;
  EXPECT_THAT(c.decisions().Choose(req, &resp),
              StatusIs(absl::StatusCode::kUnavailable, ::testing::_));
  v1::GetArmRequest arm_req;
  arm_req.set_model("m");
  arm_req.set_arm_id("a");
  EXPECT_THAT(c.reports().GetArm(arm_req).status(),
              StatusIs(absl::StatusCode::kUnavailable, ::testing::_));
  EXPECT_GT(faults.read_faults(), 0);
  // And the error counter by kind says so (every failed store read counts once).
  EXPECT_GE(c.counters().error_count(ErrorKind::kStorageRead), 2);

  // Decisions and rewards still log (writes are healthy); the learner's batch fails on reading
  // the arms and commits nothing.
  faults.FailSstReads(false);
  ASSERT_NO_FATAL_FAILURE(MakeHistory(c, "b"));  // Choose reads the arms into the cache first
  // The readers' cache now holds every arm; the learner must not trust it and reads the store,
  // which fails.
  faults.FailSstReads(true);
  const absl::Status failed = c.Drain();
  EXPECT_THAT(failed, StatusIs(absl::StatusCode::kUnavailable, ::testing::_));
  const uint64_t lag_after_failure = c.learner_lag();
  EXPECT_GT(lag_after_failure, 0u) << "the failed batch must not advance the cursor";

  // The fault clears: the same events apply, and every arm equals the clean run's.
  faults.ClearFaults();
  ASSERT_THAT(c.Drain(), IsOk());
  EXPECT_EQ(c.learner_lag(), 0u);
  const std::vector<v1::GetArmResponse> got = Arms(c);
  ASSERT_EQ(got.size(), expected.size());
  for (size_t i = 0; i < got.size(); ++i) {
    EXPECT_EQ(got[i].update_count(), expected[i].update_count()) << got[i].arm_id();
    EXPECT_DOUBLE_EQ(got[i].reward_sum(), expected[i].reward_sum()) << got[i].arm_id();
    ASSERT_EQ(got[i].theta_size(), expected[i].theta_size());
    for (int j = 0; j < got[i].theta_size(); ++j) {
      EXPECT_NEAR(got[i].theta(j), expected[i].theta(j), 1e-12) << got[i].arm_id();
    }
  }
}

}  // namespace
}  // namespace server
