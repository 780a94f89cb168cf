// The server core over a failing disk: with the WAL's appends failing (I/O error, ENOSPC) or its
// syncs failing (sync_writes), Choose, Reward and the learner answer UNAVAILABLE, the
// storage_write error counter says so, reads keep being served, nothing acknowledged is lost and
// nothing is applied twice; once the fault clears the same process writes again (one resume of
// the store, no restart) and, after the failed calls are retried as a client would, every arm,
// counter and choice equals a run on a healthy disk, also after a restart.
//
// Both runs stop the learner thread (Shutdown) and apply the log with Drain at the same points,
// so decisions see the same posteriors and the event order is the same: equal state means equal
// bits.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include "server/bandit_core.h"
#include "server/clock.h"
#include "server/config.h"
#include "server/metrics.h"
#include "tests/testutil/fault_env.h"
#include "tests/testutil/status_matchers.h"

namespace server {
namespace {

namespace v1 = ::bandit::v1;
using ::testutil::IsOk;
using ::testutil::StatusIs;
using ::testutil::WriteFault;

struct FaultCase {
  const char* name;
  WriteFault write;  // appends fail
  bool sync;         // syncs fail (the store runs with sync_writes)
};

class StorageFaultsTest : public ::testing::TestWithParam<FaultCase> {
 protected:
  void SetUp() override {
    char tmpl[] = "/tmp/storage_faults-XXXXXX";
    ASSERT_NE(mkdtemp(tmpl), nullptr);
    root_ = tmpl;
  }
  void TearDown() override {
    std::error_code ec;
    std::filesystem::remove_all(root_, ec);
  }

  bandit::server::v1::ServerConfig Config(const std::string& dir) const {
    bandit::server::v1::ServerConfig c;
    c.set_data_dir(dir);
    c.set_expiry_interval_ms(3600 * 1000);  // no expiry during the test
    c.set_sync_writes(GetParam().sync);
    ApplyConfigDefaults(&c);
    return c;
  }

  // A core on `dir` (with `faults` under its store when given), learner thread stopped.
  std::unique_ptr<BanditCore> Open(const std::string& dir, testutil::FaultInjectionEnv* faults) {
    storage::StoreOptions so = StoreOptionsOf(Config(dir));
    if (faults != nullptr) so.env = faults->env();
    absl::StatusOr<std::unique_ptr<BanditCore>> core =
        BanditCore::Create(Config(dir), clock_.AsClock(), &so);
    EXPECT_THAT(core.status(), IsOk());
    if (!core.ok()) return nullptr;
    (*core)->Shutdown();  // Drain applies the log, at the same points in both runs
    return *std::move(core);
  }

  static absl::StatusOr<std::string> Choose(BanditCore& core, const std::string& id, double x) {
    v1::ChooseRequest req;
    req.set_model("m");
    req.set_event_id(id);
    req.mutable_context()->add_dense(x);
    req.mutable_context()->add_dense(x > 0.5 ? 1.0 : -0.5);
    for (const char* arm : {"a", "b", "c"}) req.add_candidates()->set_arm_id(arm);
    v1::ChooseResponse resp;
    if (absl::Status s = core.decisions().Choose(req, &resp); !s.ok()) return s;
    return resp.arm_id();
  }
  static absl::Status Reward(BanditCore& core, const std::string& id, double r) {
    v1::RewardRequest req;
    req.set_event_id(id);
    req.set_reward(r);
    absl::StatusOr<RewardVerdict> v = core.rewards().Reward(req);
    if (!v.ok()) return v.status();
    return v->kind == RewardVerdictKind::kAccepted
               ? absl::OkStatus()
               : absl::InternalError(absl::StrCat("verdict ", static_cast<int>(v->kind)));
  }

  // Model m, decisions a0..a9 (even ones rewarded) applied, then b0..b4 logged, not applied.
  static void Prologue(BanditCore& core, std::vector<std::string>* choices) {
    v1::CreateModelRequest create;
    create.mutable_spec()->set_name("m");
    create.mutable_spec()->set_context_dim(2);
    create.mutable_spec()->set_seed(7);
    create.mutable_spec()->mutable_reward_window()->set_seconds(60);
    ASSERT_THAT(core.admin().CreateModel(create).status(), IsOk());
    for (int t = 0; t < 10; ++t) {
      absl::StatusOr<std::string> arm = Choose(core, "a" + std::to_string(t), 0.1 * t);
      ASSERT_THAT(arm.status(), IsOk());
      choices->push_back(*arm);
      if (t % 2 == 0) ASSERT_THAT(Reward(core, "a" + std::to_string(t), 0.25 * (t % 4 + 1)), IsOk());
    }
    ASSERT_THAT(core.Drain(), IsOk());
    for (int t = 0; t < 5; ++t) {
      absl::StatusOr<std::string> arm = Choose(core, "b" + std::to_string(t), 0.2 * t);
      ASSERT_THAT(arm.status(), IsOk());
      choices->push_back(*arm);
    }
  }

  // What a client does once the disk is healthy: its failed calls again, then the learner.
  static void Epilogue(BanditCore& core, std::vector<std::string>* choices) {
    for (int t = 0; t < 3; ++t) {
      absl::StatusOr<std::string> arm = Choose(core, "f" + std::to_string(t), 0.3 * t + 0.05);
      ASSERT_THAT(arm.status(), IsOk());
      choices->push_back(*arm);
    }
    ASSERT_THAT(Reward(core, "b0", 1.0), IsOk());
    ASSERT_THAT(Reward(core, "b2", 0.5), IsOk());
    ASSERT_THAT(Reward(core, "f1", 0.75), IsOk());
    ASSERT_THAT(core.Drain(), IsOk());
    EXPECT_EQ(core.learner_lag(), 0u);
  }

  struct State {
    std::vector<v1::GetArmResponse> arms;
    v1::GetRegretResponse regret;
  };
  static State Observe(BanditCore& core) {
    State s;
    for (const char* arm : {"a", "b", "c"}) {
      v1::GetArmRequest req;
      req.set_model("m");
      req.set_arm_id(arm);
      absl::StatusOr<v1::GetArmResponse> r = core.reports().GetArm(req);
      EXPECT_THAT(r.status(), IsOk());
      s.arms.push_back(r.ok() ? *r : v1::GetArmResponse());
    }
    v1::GetRegretRequest req;
    req.set_model("m");
    absl::StatusOr<v1::GetRegretResponse> r = core.reports().GetRegret(req);
    EXPECT_THAT(r.status(), IsOk());
    if (r.ok()) s.regret = *r;
    return s;
  }
  static void ExpectSame(const State& got, const State& want, const std::string& when) {
    SCOPED_TRACE(when);
    ASSERT_EQ(got.arms.size(), want.arms.size());
    for (size_t i = 0; i < got.arms.size(); ++i) {
      const v1::GetArmResponse &g = got.arms[i], &w = want.arms[i];
      EXPECT_EQ(g.update_count(), w.update_count()) << g.arm_id();
      EXPECT_EQ(g.weight_sum(), w.weight_sum()) << g.arm_id();
      EXPECT_EQ(g.reward_sum(), w.reward_sum()) << g.arm_id();
      ASSERT_EQ(g.theta_size(), w.theta_size()) << g.arm_id();
      for (int j = 0; j < g.theta_size(); ++j) EXPECT_EQ(g.theta(j), w.theta(j)) << g.arm_id();
    }
    EXPECT_EQ(got.regret.decisions(), want.regret.decisions());
    EXPECT_EQ(got.regret.rewards_received(), want.regret.rewards_received());
    EXPECT_EQ(got.regret.pending(), want.regret.pending());
    EXPECT_EQ(got.regret.finalized(), want.regret.finalized());
    EXPECT_EQ(got.regret.duplicate_rewards(), want.regret.duplicate_rewards());
    EXPECT_EQ(got.regret.unknown_rewards(), want.regret.unknown_rewards());
    EXPECT_EQ(got.regret.mean_reward(), want.regret.mean_reward());
  }

  std::string root_;
  ManualClock clock_;
};

TEST_P(StorageFaultsTest, CallsFailUnavailableThenTheSameProcessRecoversToTheReferenceState) {
  const std::string clean_dir = root_ + "/clean", faulty_dir = root_ + "/faulty";

  // The reference: the same calls on a healthy disk.
  std::vector<std::string> want_choices;
  State want;
  {
    std::unique_ptr<BanditCore> core = Open(clean_dir, nullptr);
    ASSERT_NE(core, nullptr);
    ASSERT_NO_FATAL_FAILURE(Prologue(*core, &want_choices));
    ASSERT_NO_FATAL_FAILURE(Epilogue(*core, &want_choices));
    want = Observe(*core);
  }
  ASSERT_EQ(want.regret.decisions(), 18);
  ASSERT_EQ(want.regret.rewards_received(), 8);

  testutil::FaultInjectionEnv faults;
  std::vector<std::string> got_choices;
  {
    std::unique_ptr<BanditCore> core = Open(faulty_dir, &faults);
    ASSERT_NE(core, nullptr);
    ASSERT_NO_FATAL_FAILURE(Prologue(*core, &got_choices));
    const State before = Observe(*core);
    const ServerCounters& c = core->counters();

    if (GetParam().sync) faults.FailSyncs(true);
    if (GetParam().write != WriteFault::kNone) faults.FailWrites(GetParam().write);
    for (int t = 0; t < 3; ++t) {
      EXPECT_THAT(Choose(*core, "f" + std::to_string(t), 0.3 * t + 0.05).status(),
                  StatusIs(absl::StatusCode::kUnavailable, ::testing::_));
    }
    EXPECT_THAT(Reward(*core, "b0", 1.0), StatusIs(absl::StatusCode::kUnavailable, ::testing::_));
    // The learner cannot commit b0..b4: the batch fails whole, the cursor stays.
    EXPECT_THAT(core->Drain(), StatusIs(absl::StatusCode::kUnavailable, ::testing::_));
    EXPECT_GT(core->learner_lag(), 0u);
    EXPECT_GE(c.error_count(ErrorKind::kStorageWrite), 5);
    EXPECT_EQ(c.storage_resumes.load(), 0);
    EXPECT_EQ(c.rewards_accepted.load(), 5) << "a reward that was not logged was counted";
    // Reads are served, and show nothing of the failed calls.
    ExpectSame(Observe(*core), before, "during the fault");
    std::cout << "[fault] " << GetParam().name << ": storage_write errors "
              << c.error_count(ErrorKind::kStorageWrite) << ", injected write faults "
              << faults.write_faults() << ", sync faults " << faults.sync_faults() << std::endl;

    faults.ClearFaults();
    ASSERT_NO_FATAL_FAILURE(Epilogue(*core, &got_choices));
    EXPECT_EQ(c.storage_resumes.load(), 1) << "one resume of the store, on the first commit";
    // ... and /metrics exports it.
    EXPECT_THAT(MetricsExporter(core.get()).Render(),
                ::testing::HasSubstr("\nbandit_storage_resumes_total 1\n"));
    EXPECT_EQ(got_choices, want_choices);
    ExpectSame(Observe(*core), want, "after the fault cleared");
  }

  // Both directories hold the same state across a restart: nothing acknowledged was lost,
  // nothing failed came back. (Compared with each other: a restart decodes the posteriors, whose
  // theta is then a direct solve rather than the incremental one held in memory before.)
  State restarted[2];
  for (int i = 0; i < 2; ++i) {
    std::unique_ptr<BanditCore> core = Open(i == 0 ? clean_dir : faulty_dir,
                                            i == 0 ? nullptr : &faults);
    ASSERT_NE(core, nullptr);
    restarted[i] = Observe(*core);
  }
  ExpectSame(restarted[1], restarted[0], "both restarted");
  EXPECT_EQ(restarted[0].regret.decisions(), want.regret.decisions());
  EXPECT_EQ(restarted[0].regret.rewards_received(), want.regret.rewards_received());
  EXPECT_EQ(restarted[0].regret.pending(), want.regret.pending());
}

// A store that does not open (here: the directory is locked by another core) fails Create with
// the store's status; it used to crash tearing down the half-built core (no learner yet).
TEST(StorageOpenFailureTest, CreateFailsWithTheStoresStatusAndDoesNotCrash) {
  char tmpl[] = "/tmp/storage_faults-XXXXXX";
  ASSERT_NE(mkdtemp(tmpl), nullptr);
  const std::string dir = std::string(tmpl) + "/db";
  bandit::server::v1::ServerConfig config;
  config.set_data_dir(dir);
  ApplyConfigDefaults(&config);
  ManualClock clock;
  {
    absl::StatusOr<std::unique_ptr<BanditCore>> first = BanditCore::Create(config, clock.AsClock());
    ASSERT_THAT(first.status(), IsOk());
    absl::StatusOr<std::unique_ptr<BanditCore>> second =
        BanditCore::Create(config, clock.AsClock());
    EXPECT_THAT(second.status(), StatusIs(absl::StatusCode::kUnavailable, ::testing::HasSubstr(dir)));
  }
  std::error_code ec;
  std::filesystem::remove_all(tmpl, ec);
}

INSTANTIATE_TEST_SUITE_P(
    Faults, StorageFaultsTest,
    ::testing::Values(FaultCase{"WalIOError", WriteFault::kIOError, false},
                      FaultCase{"WalNoSpace", WriteFault::kNoSpace, false},
                      FaultCase{"WalSyncFails", WriteFault::kNone, true}),
    [](const ::testing::TestParamInfo<FaultCase>& info) { return std::string(info.param.name); });

}  // namespace
}  // namespace server
