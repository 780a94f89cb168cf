// The replay engine over synthetic logs and over the Open Bandit Dataset sample.
#include "replay/replay.h"

#include <cmath>
#include <cstdio>
#include <filesystem>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "bandit/random.h"
#include "replay/obd_reader.h"
#include "tests/testutil/data_dir.h"
#include "tests/testutil/status_matchers.h"

namespace bandit::replay {
namespace {

using testing::HasSubstr;
using testutil::IsOk;
using testutil::StatusIs;

// A uniform log over K = 3 arms with 2-d contexts x = [s, 1 - s], s in {0, 1}, and Bernoulli
// rewards: arm a pays 0.8 in its "own" context (a == s) and 0.2 otherwise; arm 2 always 0.3.
// The best policy earns 0.8; uniform earns (0.8 + 0.2 + 0.3) / 3 = 0.4333.
std::vector<LoggedEvent> UniformLog(int n, uint64_t seed) {
  Rng rng(seed);
  auto actions = std::make_shared<const std::vector<std::string>>(
      std::vector<std::string>{"a0", "a1", "a2"});
  std::vector<LoggedEvent> log;
  for (int i = 0; i < n; ++i) {
    LoggedEvent e;
    const int s = static_cast<int>(rng.Below(2));
    e.context = Eigen::Vector2d(s, 1 - s);
    e.actions = actions;
    e.logged_index = static_cast<int>(rng.Below(3));
    e.propensity = 1.0 / 3;
    const double mu = e.logged_index == 2 ? 0.3 : (e.logged_index == s ? 0.8 : 0.2);
    e.reward = rng.Uniform() < mu ? 1.0 : 0.0;
    e.line = i + 1;
    log.push_back(std::move(e));
  }
  return log;
}

TEST(ReplayEngineTest, EvaluatesBaselinesAndALearningPolicy) {
  const auto log = UniformLog(6000, 3);
  double mean_reward = 0.0;
  for (const auto& e : log) mean_reward += e.reward / log.size();
  VectorLogReader reader(log, 2, 0);
  ReplayOptions options;
  auto linucb = ParseReplayTarget("linucb:alpha=0.5");
  ASSERT_THAT(linucb.status(), IsOk());
  options.targets.push_back(*linucb);
  options.bias = false;
  auto engine = ReplayEngine::Create(options, 2, 0);
  ASSERT_THAT(engine.status(), IsOk());
  ASSERT_THAT((*engine)->Run(reader), IsOk());
  const ReplayResult r = (*engine)->Result();
  ASSERT_EQ(r.targets.size(), 3u);
  EXPECT_EQ(r.events, 6000);
  EXPECT_EQ(r.passes, 2);  // doubly robust: DM fit pass + evaluation pass
  EXPECT_EQ(r.targets[0].name, "logged");
  EXPECT_EQ(r.targets[1].name, "uniform");
  EXPECT_EQ(r.targets[2].name, "linucb:alpha=0.5");

  // "logged" has w = 1: every estimator is the observed mean reward (DR's model terms cancel).
  for (OffPolicyEstimator est : kAllOffPolicyEstimators) {
    EXPECT_NEAR(r.targets[0].estimate(est).value, mean_reward, 1e-12) << OffPolicyEstimatorName(est);
  }
  // "uniform" on a uniform log: w = 1 too, so IPS is the mean reward exactly.
  EXPECT_NEAR(r.targets[1].estimate(OffPolicyEstimator::kIps).value, mean_reward, 1e-12);

  // LinUCB learns the context -> arm map within a few hundred events, so its value over the
  // log is close to 0.8 and far above uniform's 0.433. The intervals (se ~ 0.01 for IPS with
  // w <= 3, ~0.01 for replay with ~2000 matches) are tight enough that > 0.6 cannot pass by luck.
  for (OffPolicyEstimator est : kAllOffPolicyEstimators) {
    const auto& e = r.targets[2].estimate(est);
    EXPECT_GT(e.value, 0.6) << OffPolicyEstimatorName(est);
    EXPECT_LT(e.value, 0.85) << OffPolicyEstimatorName(est);
    EXPECT_LT(e.lo, e.hi);
  }
  // The replay learner learns from matched events only.
  EXPECT_EQ(r.targets[2].replay_updates, r.targets[2].estimate(OffPolicyEstimator::kReplay).events);
  EXPECT_GT(r.targets[2].replay_updates, 1500);

  // Warm start: the full learner saw every logged event.
  auto learned = (*engine)->LearnedPosteriors(2);
  ASSERT_THAT(learned.status(), IsOk());
  ASSERT_EQ(learned->size(), 3u);
  int64_t updates = 0;
  for (const auto& [id, p] : *learned) updates += p.update_count();
  EXPECT_EQ(updates, 6000);
  EXPECT_EQ((*learned)[0].first, "a0");
  // Arm a0 pays 0.8 in its own context s = 0, i.e. x = [0, 1].
  EXPECT_NEAR((*learned)[0].second.Mean(Eigen::Vector2d(0, 1)), 0.8, 0.05);
  EXPECT_THAT((*engine)->LearnedPosteriors(0).status(),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("not a policy target")));

  const std::string table = FormatReplayTable(r);
  EXPECT_THAT(table, HasSubstr("linucb:alpha=0.5  snips"));
  EXPECT_THAT(FormatReplayJson(r), HasSubstr("\"clipped_ips\""));
}

TEST(ReplayEngineTest, SameSeedSameResult) {
  const auto log = UniformLog(1000, 9);
  ReplayOptions options;
  options.targets.push_back(*ParseReplayTarget("linear_ts"));
  VectorLogReader a(log, 2, 0), b(log, 2, 0);
  auto ra = Replay(a, options);
  auto rb = Replay(b, options);
  ASSERT_THAT(ra.status(), IsOk());
  ASSERT_THAT(rb.status(), IsOk());
  for (size_t t = 0; t < ra->targets.size(); ++t) {
    for (OffPolicyEstimator est : kAllOffPolicyEstimators) {
      EXPECT_EQ(ra->targets[t].estimate(est).value, rb->targets[t].estimate(est).value);
    }
  }
}

TEST(ReplayEngineTest, RejectsADimensionMismatch) {
  auto log = UniformLog(10, 1);
  log[4].context = Eigen::VectorXd::Constant(3, 1.0);
  VectorLogReader reader(log, 2, 0);
  EXPECT_THAT(Replay(reader, {}).status(),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("line 5: context has 3 values")));
}

TEST(ParseReplayTargetTest, ParsesAndRejects) {
  auto t = ParseReplayTarget("epsilon_greedy:epsilon=0.2,exploration_floor=0.05");
  ASSERT_THAT(t.status(), IsOk());
  EXPECT_EQ(t->policy.kind, PolicyKind::kEpsilonGreedy);
  EXPECT_DOUBLE_EQ(t->policy.epsilon, 0.2);
  EXPECT_DOUBLE_EQ(t->policy.exploration_floor, 0.05);
  EXPECT_EQ(ParseReplayTarget("uniform")->kind, ReplayTarget::Kind::kUniform);
  // Keys are the ModelSpec field names, as banditctl's flags.
  EXPECT_THAT(ParseReplayTarget("linucb:floor=0.05").status(),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("unknown key \"floor\"")));
  EXPECT_THAT(ParseReplayTarget("linucb:beta=1").status(),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("unknown key \"beta\"")));
  EXPECT_THAT(ParseReplayTarget("linucb:alpha=-1").status(),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("alpha")));
  EXPECT_FALSE(ParseReplayTarget("nonsense").ok());
}

// OBD campaign men: the uniform-random policy evaluated off-policy from the Bernoulli-TS log,
// against the CTR the random log observed (both logs ran side by side on the same traffic).
TEST(ObdReplayTest, UniformPolicyFromBtsLogAgreesWithRandomLog) {
  REQUIRE_DATA_FILE(bts, "obd/bts/men/men.csv");
  REQUIRE_DATA_FILE(random, "obd/random/men/men.csv");

  // Observed CTR of the random log ("logged" target: the mean click).
  auto random_reader = ObdReader::Open(random.string(), {});
  ASSERT_THAT(random_reader.status(), IsOk());
  ReplayOptions plain;
  plain.doubly_robust = false;
  auto random_result = Replay(**random_reader, plain);
  ASSERT_THAT(random_result.status(), IsOk());
  const OffPolicyEstimate random_ctr = random_result->targets[0].estimate(OffPolicyEstimator::kIps);
  EXPECT_EQ(random_result->events, 10000);
  EXPECT_NEAR(random_ctr.value, 0.0046, 1e-12);  // 46 clicks (README)

  auto bts_reader = ObdReader::Open(bts.string(), {});
  ASSERT_THAT(bts_reader.status(), IsOk());
  ReplayOptions options;
  options.targets.push_back(*ParseReplayTarget("linucb:alpha=1"));
  auto result = Replay(**bts_reader, options);
  ASSERT_THAT(result.status(), IsOk());
  std::printf("%s", FormatReplayTable(*result).c_str());
  std::printf("random log CTR %.6f (se %.6f)\n", random_ctr.value, random_ctr.std_error);
  EXPECT_NEAR(result->targets[0].estimate(OffPolicyEstimator::kIps).value, 0.0069, 1e-12);

  const TargetResult& uniform = result->targets[1];
  const OffPolicyEstimate snips = uniform.estimate(OffPolicyEstimator::kSnips);
  const OffPolicyEstimate ips = uniform.estimate(OffPolicyEstimator::kIps);
  std::printf(
      "uniform from BTS: IPS %.6f CLT [%.6f, %.6f] gamma [%.6f, %.6f]; "
      "SNIPS %.6f [%.6f, %.6f]\n",
      ips.value, ips.lo, ips.hi, ips.gamma_lo, ips.gamma_hi, snips.value, snips.lo, snips.hi);
  // The requirement: the random log's CTR lies strictly inside the SNIPS interval and
  // the IPS gamma (Fay-Feuer) interval. The IPS CLT interval ends at 0.004526, just below 0.0046;
  // the gamma interval is the one meant for a weighted sum of 69 rare clicks. Its upper limit is
  // dominated by one hypothetical extra click at the largest weight of the log (w = 178 at
  // propensity 1.65e-4, so w_M = 0.0178): it ends near 0.067, so containment on the upper side
  // is nearly automatic; its lower limit (0.00169) is the informative side.
  ASSERT_EQ(ips.gamma_method, IntervalMethod::kGamma);
  EXPECT_LT(ips.gamma_lo, random_ctr.value);
  EXPECT_GT(ips.gamma_hi, random_ctr.value);
  EXPECT_LT(snips.lo, random_ctr.value);
  EXPECT_GT(snips.hi, random_ctr.value);
  // The random log's CTR is itself an estimate (se 0.00068), so the comparison that accounts for
  // both sources of noise is the two-sample one: |IPS - CTR| <= 1.96 sqrt(se_ips^2 + se_ctr^2).
  const double combined = std::hypot(ips.std_error, random_ctr.std_error);
  EXPECT_LE(std::abs(ips.value - random_ctr.value), 1.959963984540054 * combined);
}

}  // namespace
}  // namespace bandit::replay
