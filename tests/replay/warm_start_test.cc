// Warm start: posteriors learned along a logged stream (ReplayEngine::LearnedPosteriors) make a
// live policy continued on the same traffic regret less than a cold start, and the ModelSnapshot
// built from them (replay/model_snapshot.h) parses and decodes back to the same posteriors.
#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <unistd.h>

#include <cmath>
#include <filesystem>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "bandit/policy.h"
#include "bandit/posterior.h"
#include "bandit/random.h"
#include "bandit/simulator.h"
#include "replay/logged_event.h"
#include "replay/model_snapshot.h"
#include "replay/replay.h"
#include "tests/testutil/status_matchers.h"

namespace bandit::replay {
namespace {

constexpr int kArms = 5;
constexpr int kDim = 8;
constexpr double kNoiseSd = 0.5;
// lambda = v^2 makes the ridge prior N(0, I), the environment's prior on theta.
constexpr double kLambda = kNoiseSd * kNoiseSd;

Environment MakeEnv(uint64_t seed) {
  EnvironmentOptions o;
  o.kind = EnvironmentKind::kLinearGaussian;
  o.arms = kArms;
  o.dim = kDim;
  o.noise_sd = kNoiseSd;
  o.seed = seed;
  return Environment(o);
}

// A log of `n` decisions of a uniform logging policy on `env` (propensity 1/K). The
// environment's context already starts with a constant 1, so the replay runs without bias.
std::vector<LoggedEvent> UniformLog(const Environment& env, int n, uint64_t seed) {
  auto actions = std::make_shared<std::vector<std::string>>();
  for (int a = 0; a < kArms; ++a) actions->push_back(std::to_string(a));
  Rng rng(seed);
  std::vector<LoggedEvent> log;
  Eigen::VectorXd x(kDim);
  for (int i = 0; i < n; ++i) {
    env.SampleContext(rng, &x);
    LoggedEvent e;
    e.context = x;
    e.actions = actions;
    e.logged_index = static_cast<int>(rng.Below(kArms));
    e.propensity = 1.0 / kArms;
    e.reward = env.SampleReward(x, e.logged_index, rng);
    e.line = i + 1;
    log.push_back(std::move(e));
  }
  return log;
}

ReplayOptions LinUcbReplay() {
  ReplayOptions o;
  ReplayTarget t;
  t.kind = ReplayTarget::Kind::kPolicy;
  t.name = "linucb";
  t.policy.kind = PolicyKind::kLinUcb;
  t.policy.alpha = 1.0;
  o.targets = {t};
  o.include_baselines = false;
  o.bias = false;
  o.doubly_robust = false;
  o.posterior.ridge_lambda = kLambda;
  return o;
}

// Learned posteriors indexed by arm (the ids are "0".."K-1").
std::vector<Posterior> Learn(const Environment& env, int n, uint64_t seed,
                             std::vector<std::pair<std::string, Posterior>>* named = nullptr) {
  VectorLogReader reader(UniformLog(env, n, seed), kDim, 0);
  auto engine = ReplayEngine::Create(LinUcbReplay(), kDim, 0);
  EXPECT_THAT(engine.status(), testutil::IsOk());
  EXPECT_THAT((*engine)->Run(reader), testutil::IsOk());
  auto learned = (*engine)->LearnedPosteriors(0);
  EXPECT_THAT(learned.status(), testutil::IsOk());
  std::vector<Posterior> by_arm(kArms, Posterior(kDim, LinUcbReplay().posterior));
  for (const auto& [id, p] : *learned) by_arm[std::stoi(id)] = p;
  if (named != nullptr) *named = *learned;
  return by_arm;
}

// bandit::Simulate's loop (context, choose, reward, update the chosen arm) from the given
// posteriors; returns the cumulative true expected regret over `rounds`.
double ContinueOnline(const Environment& env, std::vector<Posterior> posteriors, int rounds,
                      uint64_t seed) {
  PolicyConfig config;
  config.kind = PolicyKind::kLinUcb;
  config.alpha = 1.0;
  const std::unique_ptr<Policy> policy = MakePolicy(config);
  std::vector<const Posterior*> ptrs(kArms);
  for (int a = 0; a < kArms; ++a) ptrs[a] = &posteriors[a];
  Rng run_rng(seed);
  Eigen::MatrixXd x(kDim, 1);
  Eigen::VectorXd context(kDim);
  Decision decision;
  double regret = 0.0;
  for (int round = 0; round < rounds; ++round) {
    env.SampleContext(run_rng, &context);
    x.col(0) = context;
    Rng decision_rng(seed ^ 0xD1CEull, std::to_string(round));
    policy->Choose(Candidates{x, ptrs, round}, decision_rng, &decision);
    const double reward = env.SampleReward(context, decision.chosen, run_rng);
    posteriors[decision.chosen].Update(context, reward);
    regret += env.BestExpectedReward(context) - env.ExpectedReward(context, decision.chosen);
  }
  return regret;
}

TEST(WarmStartTest, LearnedPosteriorsCountEveryLoggedEvent) {
  const Environment env = MakeEnv(3);
  const std::vector<Posterior> learned = Learn(env, 1000, 17);
  // The full learner updates on every logged (action, reward), so the counts add up exactly.
  int64_t total = 0;
  for (const Posterior& p : learned) total += p.update_count();
  EXPECT_EQ(total, 1000);
}

TEST(WarmStartTest, WarmStartedLinUcbRegretsLessThanColdOnTheSameTraffic) {
  constexpr int kLogged = 2000;  // first log: uniform, ~400 events per arm
  constexpr int kNext = 1000;    // rounds compared
  for (uint64_t env_seed : {3u, 5u, 8u}) {
    SCOPED_TRACE(env_seed);
    const Environment env = MakeEnv(env_seed);
    const std::vector<Posterior> warm = Learn(env, kLogged, 100 + env_seed);
    const std::vector<Posterior> cold(kArms, Posterior(kDim, LinUcbReplay().posterior));
    // Same run seed: the same contexts and reward noise draws for both.
    const double warm_regret = ContinueOnline(env, warm, kNext, 1000 + env_seed);
    const double cold_regret = ContinueOnline(env, cold, kNext, 1000 + env_seed);
    RecordProperty("warm_regret_" + std::to_string(env_seed), std::to_string(warm_regret));
    RecordProperty("cold_regret_" + std::to_string(env_seed), std::to_string(cold_regret));
    std::printf("env seed %d: regret over %d rounds: warm %.2f, cold %.2f\n",
                static_cast<int>(env_seed), kNext, warm_regret, cold_regret);
    EXPECT_LT(warm_regret, cold_regret);
  }
}

TEST(WarmStartTest, SnapshotRoundTripsThroughTheWireFormat) {
  const Environment env = MakeEnv(3);
  std::vector<std::pair<std::string, Posterior>> named;
  Learn(env, 1500, 21, &named);
  SnapshotSpec spec;
  spec.name = "warm-start";
  spec.policy.kind = PolicyKind::kLinUcb;
  spec.policy.alpha = 0.5;
  spec.layout = {.bias = false, .context_dim = kDim, .arm_feature_dim = 0};
  spec.posterior.ridge_lambda = kLambda;
  auto snap = MakeModelSnapshot(spec, named);
  ASSERT_THAT(snap.status(), testutil::IsOk());

  const std::string path = (std::filesystem::temp_directory_path() /
                            ("warm_start_test_" + std::to_string(getpid()) + ".pb"))
                               .string();
  ASSERT_THAT(WriteModelSnapshot(*snap, path), testutil::IsOk());
  auto read = ReadModelSnapshot(path);
  std::filesystem::remove(path);
  ASSERT_THAT(read.status(), testutil::IsOk());

  EXPECT_EQ(read->format_version(), 1u);
  EXPECT_EQ(read->spec().name(), "warm-start");
  EXPECT_EQ(read->spec().policy(), bandit::v1::LINUCB);
  EXPECT_EQ(read->spec().context_dim(), kDim);
  EXPECT_EQ(read->spec().arm_feature_dim(), 0);
  EXPECT_TRUE(read->spec().has_bias());
  EXPECT_FALSE(read->spec().bias());
  EXPECT_EQ(read->spec().alpha(), 0.5);
  EXPECT_EQ(read->spec().ridge_lambda(), kLambda);
  ASSERT_EQ(read->arms_size(), kArms);
  for (int i = 0; i < kArms; ++i) {
    const auto& [id, original] = named[i];
    EXPECT_EQ(read->arms(i).arm_id(), id);
    auto p = Posterior::Decode(read->arms(i).posterior());
    ASSERT_THAT(p.status(), testutil::IsOk());
    ASSERT_EQ(p->dim(), kDim);
    EXPECT_EQ(p->options().ridge_lambda, kLambda);
    EXPECT_EQ(p->update_count(), original.update_count());
    // S and b are stored as raw doubles: exact.
    EXPECT_EQ(p->stats_xx(), original.stats_xx());
    EXPECT_EQ(p->stats_xr(), original.stats_xr());
    // theta is re-derived by a Cholesky solve, the original went through Sherman-Morrison
    // steps since its last refactorisation: both are backward stable, so they agree to about
    // cond(A) * eps. A = 0.25 I + ~300 samples of |x|^2 ~ 2 has cond(A) < 1e4, so 1e-9 is slack.
    EXPECT_LT((p->theta() - original.theta()).norm(), 1e-9 * (1 + original.theta().norm()));
  }
}

TEST(WarmStartTest, SnapshotRejectsPosteriorsThatDoNotMatchTheSpec) {
  const Environment env = MakeEnv(3);
  std::vector<std::pair<std::string, Posterior>> named;
  Learn(env, 200, 21, &named);
  SnapshotSpec spec;
  spec.layout = {.bias = true, .context_dim = kDim};  // dim 9, the posteriors have 8
  spec.posterior.ridge_lambda = kLambda;
  EXPECT_THAT(
      MakeModelSnapshot(spec, named).status(),
      testutil::StatusIs(absl::StatusCode::kInvalidArgument, testing::HasSubstr("dimension")));
  spec.layout.bias = false;
  spec.posterior.ridge_lambda = 1.0;  // the posteriors were learned with 0.25
  EXPECT_THAT(MakeModelSnapshot(spec, named).status(),
              testutil::StatusIs(absl::StatusCode::kInvalidArgument, testing::HasSubstr("lambda")));
  spec.posterior.ridge_lambda = kLambda;
  spec.name = "Bad Name";
  EXPECT_THAT(MakeModelSnapshot(spec, named).status(),
              testutil::StatusIs(absl::StatusCode::kInvalidArgument, testing::HasSubstr("name")));
}

}  // namespace
}  // namespace bandit::replay
