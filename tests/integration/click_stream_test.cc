// A simulated click stream against the real server, as production sends it: only clicks are
// reported (reward 1), asynchronously, out of order and a little delayed, from another thread;
// non-clicks are never sent and learn default_reward 0 when the 200 ms window expires.
//
// The truth (known to the test only) is logistic: P(click | x, a) = sigmoid(theta_a^T x) with
// x = [1, z / sqrt(15)], z ~ N(0, I_15), theta_a = [-1.5 + N(0, 0.5^2), N(0, I_15)] for K = 20
// arms and d = 16, the same family as bandit/simulator.h's kLogisticBernoulli. The server sees the
// 15 context values (context_dim 15, its bias supplies the 1).
//
// For LinUCB and linear Thompson sampling the test checks that
//   - the true expected regret grows sublinearly: regret(20k) <= 1.5 regret(10k), i.e. the
//     second half costs at most half of the first;
//   - GetRegret's cumulative estimate, once every decision is finalised, is within 30% of the
//     true regret.
// Both bounds come from the task. An offline run of the same policies (bandit::Posterior, same
// truth family, feedback delayed by ~250 decisions for non-clicks and 50-200 for clicks, three
// environment seeds) gave regret ratios 1.05-1.13 for LinUCB (alpha 1) and 1.18-1.26 for LinTS
// (v 0.3), so a ratio above 1.5 points at the server, not at noise. Without the flow control
// below (delay ~1000 decisions) LinUCB's ratio rose to 1.4-1.8.
//
// Feedback delay: a deterministic policy like LinUCB repeats its choice until feedback arrives,
// so its regret depends on the delay measured in decisions, i.e. on how fast the loop runs.
// To make the run independent of machine speed the decision loop never runs more than
// kMaxFinalizationLag decisions ahead of what the posteriors have learned (flow control on a
// counter, not a timing assumption), and clicks are released within kMaxClickDelay decisions or
// half a window, whichever comes first, so they arrive before their window closes.
//
// The long-window variant (LongWindow/...) sets a 1-hour window, far more than the 20,000
// decisions take, so no decision is finalised during the run: the posteriors learn each decision
// at once with the imputed default reward and the clicks as corrections. It checks the issue's
// acceptance bounds: regret(20k) <= 1.5 regret(10k), and total true regret within 1.3x of the
// same policy (bandit/ library, same hyperparameters) run in-process on the same contexts and
// truth, learning every outcome the moment it happens. BANDIT_CLICK_WINDOW_MS overrides the
// long window (to measure, e.g., 400 or 10000 ms).
#include <algorithm>
#include <atomic>
#include <cstdlib>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <deque>
#include <iostream>
#include <mutex>
#include <string>
#include <thread>
#include <unordered_map>
#include <vector>

#include <Eigen/Core>
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "bandit/features.h"
#include "bandit/policy.h"
#include "bandit/posterior.h"
#include "bandit/random.h"
#include "tests/integration/server_harness.h"
#include "tests/testutil/status_matchers.h"

namespace integration {
namespace {

namespace v1 = ::bandit::v1;
using ::testutil::IsOk;
using Clock = std::chrono::steady_clock;

constexpr int kArms = 20;
constexpr int kDim = 16;  // with the bias
constexpr int kDecisions = 20000;
constexpr int kWindowMs = 200;
constexpr int kMaxFinalizationLag = 250;
constexpr int kMinClickDelay = 20;
constexpr int kMaxClickDelay = 120;
// Long window: clicks reported 20-300 decisions late (the measurement).
constexpr int64_t kLongWindowMs = 3600 * 1000;
constexpr int kLongMaxClickDelay = 300;

struct Truth {
  Eigen::MatrixXd theta;  // kDim x kArms

  explicit Truth(uint64_t seed) : theta(kDim, kArms) {
    bandit::Rng rng(seed);
    for (int a = 0; a < kArms; ++a) {
      theta(0, a) = -1.5 + 0.5 * rng.Normal();
      for (int j = 1; j < kDim; ++j) theta(j, a) = rng.Normal();
    }
  }
  double ClickRate(const Eigen::VectorXd& x, int a) const {
    return 1.0 / (1.0 + std::exp(-theta.col(a).dot(x)));
  }
};

struct PolicyCase {
  const char* name;
  v1::Policy policy;
  double alpha;
  double ts_scale;
};

void PrintTo(const PolicyCase& c, std::ostream* os) { *os << c.name; }

// Sends clicks from its own thread, each when it becomes due, in shuffled order.
class ClickSender {
 public:
  explicit ClickSender(ServerHarness* server) : server_(server), thread_([this] { Run(); }) {}
  ~ClickSender() { Finish(); }

  void Add(std::string event_id, int64_t due_decision, Clock::time_point due_time) {
    std::lock_guard<std::mutex> lock(mu_);
    queue_.push_back({std::move(event_id), due_decision, due_time});
    cv_.notify_all();
  }
  void SetDecision(int64_t decision) {
    std::lock_guard<std::mutex> lock(mu_);
    decision_ = decision;
    cv_.notify_all();
  }
  // Sends everything still queued and joins the thread.
  void Finish() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      finishing_ = true;
      cv_.notify_all();
    }
    if (thread_.joinable()) thread_.join();
  }

  int64_t accepted() const { return accepted_; }
  int64_t duplicate() const { return duplicate_; }
  int64_t late() const { return late_; }
  const std::vector<std::string>& errors() const { return errors_; }

 private:
  struct Click {
    std::string event_id;
    int64_t due_decision;
    Clock::time_point due_time;
  };

  void Run() {
    bandit::Rng rng(4242);
    std::vector<Click> batch;
    for (;;) {
      {
        std::unique_lock<std::mutex> lock(mu_);
        for (;;) {
          const auto now = Clock::now();
          auto next_due = Clock::time_point::max();
          for (size_t i = 0; i < queue_.size();) {
            if (finishing_ || queue_[i].due_decision <= decision_ || queue_[i].due_time <= now) {
              batch.push_back(std::move(queue_[i]));
              queue_[i] = std::move(queue_.back());
              queue_.pop_back();
            } else {
              next_due = std::min(next_due, queue_[i].due_time);
              ++i;
            }
          }
          if (!batch.empty() || (finishing_ && queue_.empty())) break;
          cv_.wait_until(lock, next_due);
        }
      }
      if (batch.empty()) return;
      std::shuffle(batch.begin(), batch.end(), rng);
      for (const Click& c : batch) Send(c.event_id);
      batch.clear();
    }
  }

  void Send(const std::string& event_id) {
    v1::RewardRequest req;
    req.set_event_id(event_id);
    req.set_reward(1.0);
    v1::RewardResponse resp;
    grpc::Status s = server_->stub().Reward(MakeContext().get(), req, &resp);
    if (s.ok()) {
      ++(resp.duplicate() ? duplicate_ : accepted_);
    } else if (s.error_code() == grpc::StatusCode::FAILED_PRECONDITION) {
      ++late_;
    } else if (errors_.size() < 10) {
      errors_.push_back("Reward(" + event_id + "): " + ToAbsl(s).ToString());
    }
  }

  ServerHarness* server_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::vector<Click> queue_;
  int64_t decision_ = 0;
  bool finishing_ = false;
  // Written by the sender thread only; read after Finish.
  int64_t accepted_ = 0, duplicate_ = 0, late_ = 0;
  std::vector<std::string> errors_;
  std::thread thread_;  // last: starts after the members it uses
};

class ClickStreamTest : public ::testing::TestWithParam<PolicyCase> {};

// The contexts of the stream (shared by the server run and the in-process reference).
std::vector<Eigen::VectorXd> Contexts(uint64_t seed) {
  bandit::Rng rng(seed);
  std::vector<Eigen::VectorXd> xs(kDecisions, Eigen::VectorXd(kDim));
  for (Eigen::VectorXd& x : xs) {
    x(0) = 1.0;
    for (int j = 1; j < kDim; ++j) x(j) = rng.Normal() / std::sqrt(kDim - 1.0);
  }
  return xs;
}

// The same policy, in-process, learning every outcome at once: the reference regret.
double InProcessRegret(const PolicyCase& pc, const Truth& truth,
                       const std::vector<Eigen::VectorXd>& xs) {
  bandit::PolicyConfig config;
  config.kind = pc.policy == v1::LINEAR_TS ? bandit::PolicyKind::kLinearTs
                                           : bandit::PolicyKind::kLinUcb;
  config.alpha = pc.alpha;
  config.ts_scale = pc.ts_scale;
  std::unique_ptr<bandit::Policy> policy = bandit::MakePolicy(config);
  std::vector<bandit::Posterior> arms(kArms, bandit::Posterior(kDim, bandit::PosteriorOptions{}));
  std::vector<const bandit::Posterior*> ptrs;
  for (const auto& a : arms) ptrs.push_back(&a);
  bandit::Rng clicks(99);
  bandit::Decision d;
  double regret = 0.0;
  for (int t = 0; t < kDecisions; ++t) {
    Eigen::MatrixXd x = xs[t];
    bandit::Candidates c{x, ptrs, t};
    bandit::Rng rng(17, "ref-" + std::to_string(t));
    policy->Choose(c, rng, &d);
    double best = 0.0;
    for (int a = 0; a < kArms; ++a) best = std::max(best, truth.ClickRate(xs[t], a));
    const double p = truth.ClickRate(xs[t], d.chosen);
    regret += best - p;
    arms[d.chosen].Update(xs[t], clicks.Uniform() < p ? 1.0 : 0.0);
  }
  return regret;
}

struct StreamFigures {
  double true_regret = 0.0, true_regret_half = 0.0;
  int64_t accepted = 0, late = 0;
};

// Runs the stream against a fresh server; `long_window` selects the 1-hour window (no decision
// finalised during the run) and clicks 20-300 decisions late.
void RunStream(const PolicyCase& pc, bool long_window, StreamFigures* figures) {
  int64_t window_ms = kWindowMs;
  int max_click_delay = kMaxClickDelay;
  if (long_window) {
    window_ms = kLongWindowMs;
    if (const char* env = std::getenv("BANDIT_CLICK_WINDOW_MS"); env != nullptr) {
      window_ms = std::atoll(env);
    }
    max_click_delay = kLongMaxClickDelay;
  }
  ServerOptions options;
  options.expiry_interval_ms = 10;
  auto started = ServerHarness::Start(options);
  if (!started.ok() && started.status().code() == absl::StatusCode::kFailedPrecondition) {
    GTEST_SKIP() << started.status().ToString();
  }
  ASSERT_THAT(started.status(), IsOk());
  ServerHarness& server = **started;

  const std::string model = std::string(long_window ? "long-" : "clicks-") + pc.name;
  v1::CreateModelRequest create;
  v1::ModelSpec& spec = *create.mutable_spec();
  spec.set_name(model);
  spec.set_policy(pc.policy);
  spec.set_context_dim(kDim - 1);
  spec.set_alpha(pc.alpha);
  spec.set_ts_scale(pc.ts_scale);
  spec.mutable_reward_window()->set_seconds(window_ms / 1000);
  spec.mutable_reward_window()->set_nanos(static_cast<int32_t>(window_ms % 1000) * 1000 * 1000);
  spec.set_default_reward(0.0);
  spec.set_seed(17);
  v1::Model created;
  ASSERT_THAT(ToAbsl(server.stub().CreateModel(MakeContext().get(), create, &created)), IsOk());

  const Truth truth(11);
  const std::vector<Eigen::VectorXd> contexts = Contexts(5);
  bandit::Rng rng(7);  // clicks and click delays
  std::vector<std::string> arm_ids;
  std::unordered_map<std::string, int> arm_index;
  for (int a = 0; a < kArms; ++a) {
    arm_ids.push_back("arm-" + std::to_string(a));
    arm_index[arm_ids.back()] = a;
  }

  ClickSender sender(&server);
  double true_regret = 0.0, true_regret_half = 0.0;
  int64_t clicks = 0;
  int64_t finalized = 0;  // decisions learned from, as last polled
  int64_t learned_polls = 0;  // flow-control polls of the learned count, printed
  // Flow control polls the learned count (the sum of the arms' update counts: GetArm is cheap,
  // GetRegret re-scores the reservoir on every call) with short pauses; the bound is generous
  // because a loaded machine may make the learner slow, and only a stalled learner should fail.
  PollPolicy flow_policy;
  flow_policy.max_polls = 20000;
  flow_policy.max_wait = std::chrono::milliseconds(20);
  Eigen::VectorXd x(kDim);
  v1::ChooseRequest req;
  req.set_model(model);
  for (const std::string& a : arm_ids) req.add_candidates()->set_arm_id(a);
  req.set_top_n(1);
  for (int t = 0; t < kDecisions; ++t) {
    if (t % 25 == 0 && t - finalized > kMaxFinalizationLag) {
      // Flow control: stay within kMaxFinalizationLag decisions of what the posteriors learned.
      absl::StatusOr<std::vector<v1::GetArmResponse>> learned = WaitForArms(
          server, model, arm_ids, "the posteriors learned within kMaxFinalizationLag decisions",
          [&](const std::vector<v1::GetArmResponse>& arms) {
            ++learned_polls;
            return t - TotalUpdates(arms) <= kMaxFinalizationLag;
          },
          flow_policy);
      ASSERT_THAT(learned.status(), IsOk()) << "decisions stopped finalising at decision " << t;
      finalized = TotalUpdates(*learned);
    }
    x = contexts[t];
    req.mutable_context()->clear_dense();
    for (int j = 1; j < kDim; ++j) req.mutable_context()->add_dense(x(j));
    req.set_event_id(model + "-" + std::to_string(t));
    v1::ChooseResponse resp;
    ASSERT_THAT(ToAbsl(server.stub().Choose(MakeContext().get(), req, &resp)), IsOk()) << "decision " << t;
    const auto decided = Clock::now();
    auto it = arm_index.find(resp.arm_id());
    ASSERT_NE(it, arm_index.end()) << "Choose returned a non-candidate arm " << resp.arm_id();
    double best = 0.0;
    for (int a = 0; a < kArms; ++a) best = std::max(best, truth.ClickRate(x, a));
    const double p = truth.ClickRate(x, it->second);
    true_regret += best - p;
    if (t + 1 == kDecisions / 2) true_regret_half = true_regret;
    sender.SetDecision(t);
    if (rng.Uniform() < p) {
      ++clicks;
      const int delay =
          kMinClickDelay + static_cast<int>(rng.Below(max_click_delay - kMinClickDelay + 1));
      sender.Add(resp.event_id(), t + delay, decided + std::chrono::milliseconds(window_ms / 2));
    }
  }
  sender.Finish();
  for (const std::string& err : sender.errors()) ADD_FAILURE() << err;
  EXPECT_EQ(sender.duplicate(), 0) << "each click is sent once";
  figures->true_regret = true_regret;
  figures->true_regret_half = true_regret_half;
  figures->accepted = sender.accepted();
  figures->late = sender.late();
  if (long_window) {
    // Nothing is finalised for an hour: every decision is learned (imputed 0, clicks corrected)
    // and pending. The estimate covers the pending decisions.
    absl::StatusOr<v1::GetRegretResponse> learned = WaitForRegret(
        server, model, "every click applied", [&](const v1::GetRegretResponse& r) {
          return r.decisions() == kDecisions &&
                 r.rewards_received() + r.late_rewards() == sender.accepted() + sender.late();
        });
    ASSERT_THAT(learned.status(), IsOk());
    std::cout << "[long " << pc.name << "] window " << window_ms << " ms; " << kDecisions
              << " decisions; clicks " << clicks << " (accepted " << sender.accepted() << ", late "
              << sender.late() << "); pending " << learned->pending() << "\n"
              << "[long " << pc.name << "] true regret: 10k " << true_regret_half << ", 20k "
              << true_regret << ", ratio " << true_regret / true_regret_half << "\n"
              << "[long " << pc.name << "] GetRegret estimate " << learned->cumulative_regret()
              << " [" << learned->cumulative_regret_lo() << ", " << learned->cumulative_regret_hi()
              << "]; learner lag p50 " << learned->learner_lag_p50_ms() << " ms, p99 "
              << learned->learner_lag_p99_ms() << " ms" << std::endl;
    return;
  }

  // Wait until the server reports every decision finalised (the last non-clicks wait for their
  // window), then read the estimate.
  absl::StatusOr<v1::GetRegretResponse> finalised = WaitForRegret(
      server, model, "every decision finalised", [](const v1::GetRegretResponse& r) {
        return r.pending() == 0 && r.finalized() == kDecisions;
      });
  ASSERT_THAT(finalised.status(), IsOk());
  const v1::GetRegretResponse regret = *finalised;

  std::cout << "[clicks " << pc.name << "] " << kDecisions << " decisions; clicks " << clicks
            << " (accepted " << sender.accepted() << ", late " << sender.late() << "); "
            << learned_polls << " learned-count polls\n"
            << "[clicks " << pc.name << "] true regret: 10k " << true_regret_half << ", 20k "
            << true_regret << ", ratio " << true_regret / true_regret_half << "\n"
            << "[clicks " << pc.name << "] GetRegret estimate " << regret.cumulative_regret()
            << " [" << regret.cumulative_regret_lo() << ", " << regret.cumulative_regret_hi()
            << "], relative error " << (regret.cumulative_regret() - true_regret) / true_regret
            << "; recent rate " << regret.recent_regret_rate() << " ["
            << regret.recent_regret_rate_lo() << ", " << regret.recent_regret_rate_hi() << "]\n"
            << "[clicks " << pc.name << "] counters: decisions " << regret.decisions()
            << ", rewards_received " << regret.rewards_received() << ", defaulted "
            << regret.defaulted() << ", late " << regret.late_rewards() << ", mean_reward "
            << regret.mean_reward() << std::endl;

  EXPECT_EQ(regret.decisions(), kDecisions);
  EXPECT_EQ(regret.rewards_received(), sender.accepted());
  EXPECT_EQ(regret.defaulted(), kDecisions - sender.accepted());
  EXPECT_EQ(regret.late_rewards(), sender.late());
  EXPECT_NEAR(regret.mean_reward(), static_cast<double>(sender.accepted()) / kDecisions, 1e-9);

  EXPECT_NEAR(regret.cumulative_regret(), true_regret, 0.3 * true_regret)
      << "GetRegret's estimate is more than 30% off the true regret";
}

TEST_P(ClickStreamTest, RegretIsSublinearAndTheEstimateTracksTheTruth) {
  StreamFigures f;
  ASSERT_NO_FATAL_FAILURE(RunStream(GetParam(), /*long_window=*/false, &f));
  EXPECT_LE(f.true_regret, 1.5 * f.true_regret_half)
      << "regret is not sublinear: the second 10k decisions cost more than half the first 10k";
}

// A window far longer than the run: the posteriors must learn every decision at once.
TEST_P(ClickStreamTest, LongWindowLearnsAtOnceAsTheTextbookDoes) {
  const PolicyCase& pc = GetParam();
  StreamFigures f;
  ASSERT_NO_FATAL_FAILURE(RunStream(pc, /*long_window=*/true, &f));
  const double reference = InProcessRegret(pc, Truth(11), Contexts(5));
  std::cout << "[long " << pc.name << "] in-process (every outcome at once): " << reference
            << "; served / in-process " << f.true_regret / reference << std::endl;
  EXPECT_EQ(f.late, 0) << "a 1-hour window: no click can be late";
  EXPECT_LE(f.true_regret, 1.5 * f.true_regret_half)
      << "regret is not sublinear: with a long window the server stopped learning";
  EXPECT_LE(f.true_regret, 1.3 * reference)
      << "served regret is more than 1.3x the in-process policy learning every outcome at once";
}

INSTANTIATE_TEST_SUITE_P(Policies, ClickStreamTest,
                         ::testing::Values(PolicyCase{"linucb", v1::LINUCB, 1.0, 1.0},
                                           // v is the reward-noise scale; Bernoulli clicks have
                                           // sd <= 0.5, and v = 1 over-explores.
                                           PolicyCase{"linear_ts", v1::LINEAR_TS, 1.0, 0.3}),
                         [](const ::testing::TestParamInfo<PolicyCase>& info) {
                           return std::string(info.param.name);
                         });

}  // namespace
}  // namespace integration
