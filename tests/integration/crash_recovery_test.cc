// Crash recovery against the real server: SIGKILL in the middle of reward ingestion, restart on
// the same RocksDB directory, and check that
//   - every acknowledged decision and reward survived and is applied exactly once,
//   - decisions still pending at the crash expire after the restart and learn default_reward,
//   - the final posteriors equal those of an uncrashed server fed the same events, and the
//     direct ridge solve of those events (the reference model).
// Rewards whose RPC failed because of the kill may or may not have been applied; they are resent
// after the restart (first reward wins makes that safe), so both runs end with the same events.
//
// Each decision has a single candidate chosen by the test (arm = i mod K), so which arm a
// decision updates does not depend on the posterior at decision time, i.e. on learner timing.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <condition_variable>
#include <iostream>
#include <map>
#include <mutex>
#include <numeric>
#include <string>
#include <thread>
#include <vector>

#include <Eigen/Dense>
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "bandit/random.h"
#include "tests/integration/server_harness.h"
#include "tests/testutil/status_matchers.h"

namespace integration {
namespace {

namespace v1 = ::bandit::v1;
using ::testutil::IsOk;

constexpr int kArms = 5;
constexpr int kContextDim = 6;  // + bias = 7 posterior dimensions
constexpr int kDecisions = 1500;
constexpr double kRewardedFraction = 0.75;
constexpr double kDefaultReward = 0.25;
// The rewarded decisions are made with a window no run of the test can outlast, so the crash, the
// restart and the resends happen inside it however slow the machine (a sanitizer build runs
// several times slower); the test checks that no reward was late.
constexpr int kWindowSeconds = 3600;
// The never-rewarded decisions are made last, after UpdateModel shortens the window (a decision
// keeps the window it was made with), just before the rewards and the kill: they are still
// pending at the crash and expire after the restart, which is what they test. The test waits for
// this window (on the server's counters) and checks that some of them survived the kill pending.
constexpr int kExpiryWindowSeconds = 20;
// Kill once this fraction of the rewards has been acknowledged.
constexpr double kKillAfterFraction = 0.4;

// Sums of at most ~1500 terms of magnitude <= 1 and a well-conditioned 7x7 solve (A >= I): the
// accumulated rounding is ~1e-13 relative; 1e-9 leaves ample margin while still catching any
// event applied twice or lost (which changes the sums by O(1e-3) relative or more).
constexpr double kRelTol = 1e-9;

struct Event {
  std::string id;
  int arm = 0;
  std::vector<double> context;
  bool rewarded = false;
  double reward = 0.0;
};

std::vector<Event> MakeEvents() {
  bandit::Rng rng(20240611);
  std::vector<Event> events(kDecisions);
  for (int i = 0; i < kDecisions; ++i) {
    Event& e = events[i];
    e.id = "crash-" + std::to_string(i);
    e.arm = i % kArms;
    for (int j = 0; j < kContextDim; ++j) e.context.push_back(rng.Normal());
    e.rewarded = rng.Uniform() < kRewardedFraction;
    e.reward = rng.Uniform();
  }
  return events;
}

std::string ArmId(int a) { return "arm-" + std::to_string(a); }

v1::ModelSpec Spec(int window_seconds) {
  v1::ModelSpec spec;
  spec.set_name("crash");
  spec.set_policy(v1::LINUCB);
  spec.set_context_dim(kContextDim);
  spec.mutable_reward_window()->set_seconds(window_seconds);
  spec.set_default_reward(kDefaultReward);
  spec.set_seed(5);
  return spec;
}

absl::Status CreateModel(ServerHarness& server) {
  v1::CreateModelRequest req;
  *req.mutable_spec() = Spec(kWindowSeconds);
  v1::Model resp;
  return ToAbsl(server.stub().CreateModel(MakeContext().get(), req, &resp));
}

absl::Status ShortenWindow(ServerHarness& server) {
  v1::UpdateModelRequest req;
  *req.mutable_spec() = Spec(kExpiryWindowSeconds);
  v1::Model resp;
  return ToAbsl(server.stub().UpdateModel(MakeContext().get(), req, &resp));
}

absl::Status Choose(ServerHarness& server, const Event& e) {
  v1::ChooseRequest req;
  req.set_model("crash");
  req.set_event_id(e.id);
  for (double v : e.context) req.mutable_context()->add_dense(v);
  req.add_candidates()->set_arm_id(ArmId(e.arm));
  v1::ChooseResponse resp;
  absl::Status s = ToAbsl(server.stub().Choose(MakeContext().get(), req, &resp));
  if (s.ok() && resp.arm_id() != ArmId(e.arm)) {
    return absl::InternalError("Choose returned arm " + resp.arm_id() + " for single candidate " +
                               ArmId(e.arm));
  }
  return s;
}

// The decisions of every event: the rewarded ones with the long window, then the others with the
// short one (kExpiryWindowSeconds).
absl::Status ChooseAll(ServerHarness& server, const std::vector<Event>& events) {
  for (const Event& e : events) {
    if (!e.rewarded) continue;
    if (absl::Status s = Choose(server, e); !s.ok()) return s;
  }
  if (absl::Status s = ShortenWindow(server); !s.ok()) return s;
  for (const Event& e : events) {
    if (e.rewarded) continue;
    if (absl::Status s = Choose(server, e); !s.ok()) return s;
  }
  return absl::OkStatus();
}

absl::Status Reward(ServerHarness& server, const std::string& id, double reward, bool* duplicate,
                    int timeout_ms = 10000) {
  v1::RewardRequest req;
  req.set_event_id(id);
  req.set_reward(reward);
  v1::RewardResponse resp;
  absl::Status s = ToAbsl(server.stub().Reward(MakeContext(timeout_ms).get(), req, &resp));
  *duplicate = resp.duplicate();
  return s;
}

v1::GetRegretResponse Regret(ServerHarness& server) {
  v1::GetRegretRequest req;
  req.set_model("crash");
  v1::GetRegretResponse resp;
  EXPECT_THAT(ToAbsl(server.stub().GetRegret(MakeContext().get(), req, &resp)), IsOk());
  return resp;
}

std::vector<v1::GetArmResponse> Arms(ServerHarness& server) {
  std::vector<v1::GetArmResponse> arms(kArms);
  for (int a = 0; a < kArms; ++a) {
    v1::GetArmRequest req;
    req.set_model("crash");
    req.set_arm_id(ArmId(a));
    EXPECT_THAT(ToAbsl(server.stub().GetArm(MakeContext().get(), req, &arms[a])), IsOk());
  }
  return arms;
}

std::vector<std::string> ArmIds() {
  std::vector<std::string> ids;
  for (int a = 0; a < kArms; ++a) ids.push_back(ArmId(a));
  return ids;
}

// Waits (a bounded number of polls) until the server reports every decision finalised and every
// arm has learned from all of its decisions (the learner may trail the finalisation counters).
// The never-rewarded decisions wait for their reward window, which is wall-clock time on the
// server, so this can take up to kExpiryWindowSeconds.
absl::Status WaitUntilAllLearned(ServerHarness& server) {
  absl::StatusOr<v1::GetRegretResponse> regret =
      WaitForRegret(server, "crash", "every decision finalised", [](const v1::GetRegretResponse& r) {
        return r.pending() == 0 && r.finalized() == kDecisions;
      });
  if (!regret.ok()) return regret.status();
  return WaitForArms(server, "crash", ArmIds(), "the arms learned from every decision",
                     [](const std::vector<v1::GetArmResponse>& arms) {
                       return TotalUpdates(arms) >= kDecisions;
                     })
      .status();
}

double MaxAbs(const google::protobuf::RepeatedField<double>& v) {
  double m = 0;
  for (double x : v) m = std::max(m, std::abs(x));
  return m;
}

// The reference model: per arm, theta = (lambda I + X^T X)^-1 X^T r over x = [1, context]
// (the bias first), every decision with its received reward or the default.
std::vector<Eigen::VectorXd> ReferenceTheta(const std::vector<Event>& events) {
  const int d = kContextDim + 1;
  std::vector<Eigen::MatrixXd> a(kArms, Eigen::MatrixXd::Identity(d, d));  // ridge_lambda 1
  std::vector<Eigen::VectorXd> b(kArms, Eigen::VectorXd::Zero(d));
  for (const Event& e : events) {
    Eigen::VectorXd x(d);
    x(0) = 1.0;
    for (int j = 0; j < kContextDim; ++j) x(j + 1) = e.context[j];
    a[e.arm] += x * x.transpose();
    b[e.arm] += (e.rewarded ? e.reward : kDefaultReward) * x;
  }
  std::vector<Eigen::VectorXd> theta;
  for (int k = 0; k < kArms; ++k) theta.push_back(a[k].llt().solve(b[k]));
  return theta;
}

void ExpectThetaNear(const v1::GetArmResponse& got, const Eigen::VectorXd& want,
                     const std::string& what) {
  ASSERT_EQ(got.theta_size(), want.size()) << what << " " << got.arm_id();
  double diff = 0;
  for (int j = 0; j < want.size(); ++j) diff = std::max(diff, std::abs(got.theta(j) - want(j)));
  EXPECT_LE(diff, kRelTol * want.cwiseAbs().maxCoeff())
      << what << ": arm " << got.arm_id() << " theta differs by " << diff;
}

class CrashRecoveryTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ServerOptions options;
    options.expiry_interval_ms = 20;
    options_ = options;
    auto server = ServerHarness::Start(options);
    if (!server.ok() && server.status().code() == absl::StatusCode::kFailedPrecondition) {
      GTEST_SKIP() << server.status().ToString();
    }
    ASSERT_THAT(server.status(), IsOk());
    crashed_ = std::move(*server);
  }

  ServerOptions options_;
  std::unique_ptr<ServerHarness> crashed_;
};

TEST_F(CrashRecoveryTest, KillDuringRewardIngestionLosesAndDuplicatesNothing) {
  const std::vector<Event> events = MakeEvents();
  ServerHarness& server = *crashed_;
  ASSERT_THAT(CreateModel(server), IsOk());
  ASSERT_THAT(ChooseAll(server, events), IsOk());

  // Rewards in a shuffled order from four threads; kill the server once 40% are acknowledged.
  std::vector<int> order;
  for (int i = 0; i < kDecisions; ++i) {
    if (events[i].rewarded) order.push_back(i);
  }
  const int rewarded = static_cast<int>(order.size());
  bandit::Rng shuffle_rng(99);
  std::shuffle(order.begin(), order.end(), shuffle_rng);

  enum class Fate { kUnsent, kAcked, kUnknown };
  std::vector<Fate> fate(kDecisions, Fate::kUnsent);
  std::mutex mu;
  std::condition_variable cv;
  int acked = 0;
  std::vector<std::string> errors;  // failures before the kill: server bugs
  std::atomic<bool> killed{false};
  std::atomic<int> next{0};
  auto sender = [&] {
    // Keeps sending until an RPC fails, so the kill lands on requests in flight.
    for (;;) {
      const int k = next.fetch_add(1);
      if (k >= rewarded) return;
      const Event& e = events[order[k]];
      bool duplicate = false;
      const bool was_killed = killed.load();
      absl::Status s = Reward(server, e.id, e.reward, &duplicate, 3000);
      std::lock_guard<std::mutex> lock(mu);
      if (s.ok()) {
        fate[order[k]] = Fate::kAcked;
        ++acked;
        if (duplicate) errors.push_back("first Reward(" + e.id + ") answered duplicate=true");
        cv.notify_all();
      } else {
        fate[order[k]] = Fate::kUnknown;
        if (!was_killed && !killed.load()) errors.push_back("Reward(" + e.id + "): " + s.ToString());
        return;
      }
    }
  };
  std::vector<std::thread> threads;
  for (int i = 0; i < 4; ++i) threads.emplace_back(sender);
  {
    std::unique_lock<std::mutex> lock(mu);
    cv.wait(lock, [&] {
      return acked >= static_cast<int>(kKillAfterFraction * rewarded) || !errors.empty() ||
             next.load() >= rewarded;
    });
  }
  killed.store(true);
  ASSERT_THAT(server.Kill(), IsOk());
  for (std::thread& t : threads) t.join();
  for (const std::string& err : errors) ADD_FAILURE() << err;
  int unknown = 0, unsent = 0;
  for (int i = 0; i < kDecisions; ++i) {
    unknown += fate[i] == Fate::kUnknown;
    unsent += events[i].rewarded && fate[i] == Fate::kUnsent;
  }
  std::cout << "[crash] rewards: " << rewarded << " to send, " << acked
            << " acknowledged before SIGKILL, " << unknown << " in flight (unknown), " << unsent
            << " unsent" << std::endl;
  ASSERT_GT(unsent, 0) << "the kill came after ingestion finished; nothing was tested";

  ASSERT_THAT(server.Restart(), IsOk());
  // Every acknowledged decision survived the crash.
  v1::GetRegretResponse after_restart = Regret(server);
  EXPECT_EQ(after_restart.decisions(), kDecisions);
  EXPECT_LE(after_restart.rewards_received(), acked + unknown);
  const int never_rewarded = static_cast<int>(
      std::count_if(events.begin(), events.end(), [](const Event& e) { return !e.rewarded; }));
  std::cout << "[crash] after restart: " << after_restart.defaulted() << " of " << never_rewarded
            << " never-rewarded decisions already expired" << std::endl;
  ASSERT_LT(after_restart.defaulted(), never_rewarded)
      << "every never-rewarded decision expired before the kill, so expiry after a restart was "
         "not tested (raise kExpiryWindowSeconds)";

  // First reward wins across the restart: an acknowledged reward resent with another value is a
  // duplicate, and the final sums below prove the original value stayed.
  int resent_acked = 0;
  for (int i = 0; i < kDecisions && resent_acked < 50; ++i) {
    if (fate[i] != Fate::kAcked) continue;
    bool duplicate = false;
    EXPECT_THAT(Reward(server, events[i].id, 1.0 - events[i].reward, &duplicate), IsOk());
    EXPECT_TRUE(duplicate) << "acknowledged reward for " << events[i].id << " was lost in the crash";
    ++resent_acked;
  }
  int unknown_applied = 0;
  for (int i = 0; i < kDecisions; ++i) {
    if (!events[i].rewarded || fate[i] == Fate::kAcked) continue;
    bool duplicate = false;
    EXPECT_THAT(Reward(server, events[i].id, events[i].reward, &duplicate), IsOk()) << events[i].id;
    if (fate[i] == Fate::kUnsent) {
      EXPECT_FALSE(duplicate) << "never-sent reward " << events[i].id << " reported duplicate";
    }
    unknown_applied += duplicate;
  }
  std::cout << "[crash] after restart: " << unknown_applied << " of " << unknown
            << " in-flight rewards had been applied before the kill" << std::endl;
  // Every reward reached its decision inside the window (as the server counts it); otherwise the
  // reference below would be wrong.
  const v1::GetRegretResponse after_resend = Regret(server);
  ASSERT_EQ(after_resend.late_rewards(), 0)
      << "rewards arrived after their window closed (the crash, the restart and the resends took "
         "longer than the reward window, kWindowSeconds): "
      << RegretCounters(after_resend);

  // The decisions without a reward were pending at the crash: they must expire after the
  // restart and learn the default.
  ASSERT_THAT(WaitUntilAllLearned(server), IsOk());
  const v1::GetRegretResponse regret = Regret(server);
  const int expected_rewarded = static_cast<int>(
      std::count_if(events.begin(), events.end(), [](const Event& e) { return e.rewarded; }));
  EXPECT_EQ(regret.decisions(), kDecisions);
  EXPECT_EQ(regret.rewards_received(), expected_rewarded);
  EXPECT_EQ(regret.defaulted(), kDecisions - expected_rewarded);
  EXPECT_EQ(regret.finalized(), kDecisions);
  EXPECT_EQ(regret.pending(), 0);

  // Per arm: each decision applied exactly once, with its first reward or the default.
  std::vector<int64_t> count(kArms, 0);
  std::vector<double> reward_sum(kArms, 0.0);
  for (const Event& e : events) {
    ++count[e.arm];
    reward_sum[e.arm] += e.rewarded ? e.reward : kDefaultReward;
  }
  const std::vector<v1::GetArmResponse> crashed_arms = Arms(server);
  for (int a = 0; a < kArms; ++a) {
    EXPECT_EQ(crashed_arms[a].update_count(), count[a]) << ArmId(a);
    EXPECT_NEAR(crashed_arms[a].weight_sum(), static_cast<double>(count[a]), kRelTol * count[a])
        << ArmId(a);
    EXPECT_NEAR(crashed_arms[a].reward_sum(), reward_sum[a], kRelTol * reward_sum[a]) << ArmId(a);
  }

  // The reference model: a direct ridge solve over the same events.
  const std::vector<Eigen::VectorXd> reference = ReferenceTheta(events);
  for (int a = 0; a < kArms; ++a) ExpectThetaNear(crashed_arms[a], reference[a], "crashed vs reference");

  // A clean shutdown (SIGTERM) and restart keeps the learned state exactly.
  ASSERT_THAT(server.Stop(), IsOk());
  ASSERT_THAT(server.Restart(), IsOk());
  const std::vector<v1::GetArmResponse> reopened = Arms(server);
  for (int a = 0; a < kArms; ++a) {
    EXPECT_EQ(reopened[a].update_count(), crashed_arms[a].update_count()) << ArmId(a);
    EXPECT_EQ(reopened[a].reward_sum(), crashed_arms[a].reward_sum()) << ArmId(a);
    ASSERT_EQ(reopened[a].theta_size(), crashed_arms[a].theta_size());
    for (int j = 0; j < reopened[a].theta_size(); ++j) {
      EXPECT_NEAR(reopened[a].theta(j), crashed_arms[a].theta(j),
                  kRelTol * MaxAbs(crashed_arms[a].theta()))
          << ArmId(a) << " theta[" << j << "] changed across SIGTERM + restart";
    }
  }
  EXPECT_EQ(Regret(server).finalized(), kDecisions);

  // An uncrashed server over the same events, rewards in another order, ends in the same state.
  auto fresh = ServerHarness::Start(options_);
  ASSERT_THAT(fresh.status(), IsOk());
  ServerHarness& clean = **fresh;
  ASSERT_THAT(CreateModel(clean), IsOk());
  ASSERT_THAT(ChooseAll(clean, events), IsOk());
  std::reverse(order.begin(), order.end());
  for (int i : order) {
    bool duplicate = true;
    ASSERT_THAT(Reward(clean, events[i].id, events[i].reward, &duplicate), IsOk()) << events[i].id;
    EXPECT_FALSE(duplicate);
  }
  const v1::GetRegretResponse clean_after_send = Regret(clean);
  ASSERT_EQ(clean_after_send.late_rewards(), 0)
      << "rewards arrived after their window closed (sending them took longer than the reward "
         "window, kWindowSeconds): "
      << RegretCounters(clean_after_send);
  ASSERT_THAT(WaitUntilAllLearned(clean), IsOk());
  const v1::GetRegretResponse clean_regret = Regret(clean);
  EXPECT_EQ(clean_regret.rewards_received(), regret.rewards_received());
  EXPECT_EQ(clean_regret.defaulted(), regret.defaulted());
  const std::vector<v1::GetArmResponse> clean_arms = Arms(clean);
  for (int a = 0; a < kArms; ++a) {
    EXPECT_EQ(clean_arms[a].update_count(), crashed_arms[a].update_count()) << ArmId(a);
    EXPECT_NEAR(clean_arms[a].reward_sum(), crashed_arms[a].reward_sum(),
                kRelTol * clean_arms[a].reward_sum())
        << ArmId(a);
    ASSERT_EQ(clean_arms[a].theta_size(), crashed_arms[a].theta_size()) << ArmId(a);
    const double scale = MaxAbs(clean_arms[a].theta());
    for (int j = 0; j < clean_arms[a].theta_size(); ++j) {
      EXPECT_NEAR(crashed_arms[a].theta(j), clean_arms[a].theta(j), kRelTol * scale)
          << ArmId(a) << " theta[" << j << "]: crashed run vs uncrashed run";
    }
  }
}

}  // namespace
}  // namespace integration
