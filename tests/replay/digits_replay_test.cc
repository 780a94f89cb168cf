// Acceptance test of the replay method's guarantee (Li, Chu, Langford, Wang, WSDM 2011) on a real
// data set: digits (1797 rows, 64 pixel features, 10 classes) turned into a bandit problem the
// bake-off way (arm = class, reward = 1 when the arm is the label; replay/simulate_multiclass.h).
//
// The guarantee: with a uniformly random log, the events where the target's own draw matches the
// logged action are distributed like rounds of the target run online on the log's rows. Here
// that is exact and needs no assumption on the rows: the logged action is uniform and independent
// of everything before it, so every event matches with probability 1/K whatever the policy has
// learned, and the matched events are a Bernoulli(1/K) thinning of the row stream, rewarded as if
// the target had chosen online. Comparing with "the first N rows in file order" additionally
// needs the rows to be exchangeable (Li et al. assume i.i.d. contexts), and the digits file is
// not: it comes in blocks of ~180 rows by writer, and neighbouring rows look alike, which helps an
// online learner. Measured with the DISABLED_ calibration test below (60 seeds each, alpha 0.1,
// lambda 5, N ~ 1797; the standard error of each mean is sd / sqrt(60)):
//   replay estimate (file-order log)                 mean 0.8441, sd 0.0112
//   online on a Bernoulli(1/10) thinning, file order mean 0.8479, sd 0.0140  (the exact law;
//                                                    -0.0038 is z = 1.65 on 2 x 60 runs)
//   online on a random permutation of the rows       mean 0.8389, sd 0.0134  (i.i.d. rows)
//   online on the first rows in file order           mean 0.8600, sd 0.0100  (+0.016: file order)
// So the acceptance comparison with an online run over the first N rows is made on the rows in a
// fixed random order (the i.i.d. premise), and a second test checks the exact law in file order.
//
// The agreement criterion. Let R be the replay estimate (mean of the N matched rewards) and A the
// online accuracy (mean of N online rewards). By the guarantee E[R] = E[A]. Each is a mean of 0/1
// rewards whose centred terms r_t - E[r_t | past] form a martingale difference sequence, so by
// the martingale CLT Var(R) ~ se_R^2 (the engine's s_r^2 / N) and Var(A) ~ se_A^2 = A (1 - A) / N.
// The online run is itself one random path (its ties, its row order), independent of the log's
// actions and the replay's ties, so Var(R - A) = se_R^2 + se_A^2 and agreement at 95% is
//   |R - A| <= z sqrt(se_R^2 + se_A^2),   z = 1.96.
// Asking A to lie in R's own interval (R +- z se_R) ignores Var(A): with se_A ~ se_R a correct
// engine would fail that with probability P(|Z| > 1.96 / sqrt 2) ~ 17%. Both runs see the same
// 1797 rows; that shared data correlates R and A positively, which only shrinks Var(R - A).
// Caveat: se^2 = s^2 / N measures the rewards' noise around one path's conditional means, not
// how much those means vary from path to path (early ties steer LinUCB's learning curve): runs
// spread with sd 0.011-0.014 above, against se ~ 0.008. So the criterion is, if anything, tight.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "bandit/random.h"
#include "replay/replay.h"
#include "replay/simulate_multiclass.h"
#include "tests/testutil/data_dir.h"
#include "tests/testutil/status_matchers.h"

namespace bandit::replay {
namespace {

using testutil::IsOk;

// The log cycles the rows this many times, each pass with fresh uniform actions. Every event
// matches with probability exactly 1/10, so N ~ Binomial(10 * 1797, 0.1), mean 1797: about one
// pass over the data, the horizon of the simulator's own run.
constexpr int kPasses = 10;
constexpr uint64_t kLogSeed = 2011;
constexpr uint64_t kReplaySeed = 1;
constexpr uint64_t kShuffleSeed = 17;
constexpr uint64_t kThinSeed = 23;

// The simulator's tuned digits settings (banditctl simulate usage text: --standardize
// --ridge_lambda=5 --alpha=0.1 gives LinUCB 0.87 over one pass, seed 7).
MulticlassOptions DigitsOptions() {
  MulticlassOptions o;
  o.standardize = true;
  o.ridge_lambda = 5.0;
  o.alpha = 0.1;
  o.seed = 7;
  return o;
}

// Digits with the simulator's z-scoring.
absl::StatusOr<MulticlassData> LoadDigits(const std::filesystem::path& path) {
  absl::StatusOr<MulticlassData> data = ReadMulticlassCsv(path.string());
  if (data.ok()) PreprocessMulticlass(DigitsOptions(), &*data);
  return data;
}

// The rows of `data` in `order` (indices may repeat).
MulticlassData Rows(const MulticlassData& data, const std::vector<int64_t>& order) {
  MulticlassData out;
  out.classes = data.classes;
  out.feature_names = data.feature_names;
  out.features.resize(data.features.rows(), static_cast<Eigen::Index>(order.size()));
  out.labels.resize(order.size());
  for (size_t t = 0; t < order.size(); ++t) {
    out.features.col(static_cast<Eigen::Index>(t)) = data.features.col(order[t]);
    out.labels[t] = data.labels[order[t]];
  }
  return out;
}

// 0, 1, ..., rows - 1, 0, 1, ...: n indices.
std::vector<int64_t> Cycled(int64_t rows, int64_t n) {
  std::vector<int64_t> order(static_cast<size_t>(n));
  for (int64_t t = 0; t < n; ++t) order[t] = t % rows;
  return order;
}

std::vector<int64_t> Shuffled(int64_t rows, uint64_t seed) {
  std::vector<int64_t> order = Cycled(rows, rows);
  Rng rng(seed);
  for (int64_t i = rows - 1; i > 0; --i) std::swap(order[i], order[rng.Below(i + 1)]);
  return order;
}

// The first n rows of a Bernoulli(1/k) thinning of the cycled stream: the law of the replay
// method's matched rows (see the top of the file).
std::vector<int64_t> Thinned(int64_t rows, int k, int64_t n, uint64_t seed) {
  Rng rng(seed);
  std::vector<int64_t> order;
  for (int64_t t = 0; static_cast<int64_t>(order.size()) < n; ++t) {
    if (rng.Below(k) == 0) order.push_back(t % rows);
  }
  return order;
}

// The uniformly random log of `stream`, one event per row in order: logged action uniform over
// the classes, propensity 1/K, reward = (action == label).
std::vector<LoggedEvent> UniformLog(const MulticlassData& stream, uint64_t seed) {
  const int k = stream.classes;
  std::vector<std::string> ids;
  for (int a = 0; a < k; ++a) ids.push_back(std::to_string(a));
  // One shared id vector: the engine maps ids once, and arm index a is class a.
  auto actions = std::make_shared<const std::vector<std::string>>(std::move(ids));
  Rng rng(seed);
  std::vector<LoggedEvent> log(stream.labels.size());
  for (size_t t = 0; t < log.size(); ++t) {
    LoggedEvent& e = log[t];
    e.context = stream.features.col(static_cast<Eigen::Index>(t));
    e.actions = actions;
    e.logged_index = static_cast<int>(rng.Below(k));
    e.propensity = 1.0 / k;
    e.reward = e.logged_index == stream.labels[t] ? 1.0 : 0.0;
    e.line = static_cast<int64_t>(t) + 1;
  }
  return log;
}

// Replays LinUCB (`config`, the simulator's lambda, x = [1 | features]) over the uniform log of
// `stream`; the replay estimate, whose `events` is N.
absl::StatusOr<OffPolicyEstimate> ReplayLinUcb(const MulticlassData& stream,
                                               const PolicyConfig& config, uint64_t log_seed,
                                               uint64_t replay_seed) {
  VectorLogReader reader(UniformLog(stream, log_seed), static_cast<int>(stream.features.rows()), 0);
  ReplayOptions ro;
  ro.include_baselines = false;
  ro.doubly_robust = false;  // only the replay estimator is under test: one pass
  ro.posterior.ridge_lambda = DigitsOptions().ridge_lambda;
  ro.bias = true;
  ro.seed = replay_seed;
  ro.targets.push_back({ReplayTarget::Kind::kPolicy, "linucb", config});
  absl::StatusOr<ReplayResult> result = Replay(reader, ro);
  if (!result.ok()) return result.status();
  const TargetResult& t = result->targets.at(0);
  OffPolicyEstimate e = t.estimate(OffPolicyEstimator::kReplay);
  if (e.events != t.replay_updates) return absl::InternalError("matched != replay updates");
  return e;
}

// Progressive accuracy of the same LinUCB run online over `stream` with the simulator's loop
// (same lambda, bias and per-round tie-breaking streams Rng(seed, round)).
double OnlineAccuracy(const MulticlassData& stream, const PolicyConfig& config, uint64_t seed) {
  MulticlassOptions o = DigitsOptions();
  o.seed = seed;
  return RunMulticlassPass(stream, config, "linucb", o).final_accuracy;
}

// |R - A| / sqrt(se_R^2 + se_A^2), the agreement statistic derived at the top of the file.
double AgreementZ(const OffPolicyEstimate& replay, double online, int64_t n) {
  const double se_online = std::sqrt(online * (1.0 - online) / static_cast<double>(n));
  return std::abs(replay.value - online) /
         std::sqrt(replay.std_error * replay.std_error + se_online * se_online);
}

void Report(const char* what, const OffPolicyEstimate& replay, double online) {
  const int64_t n = replay.events;
  const double z = AgreementZ(replay, online, n);
  std::printf(
      "%s\n  N = %lld matched; replay estimate %.4f, 95%% interval [%.4f, %.4f] (se %.4f)\n"
      "  online accuracy over %lld rounds %.4f (%s the replay interval); difference %+.4f, "
      "z = %.2f\n",
      what, static_cast<long long>(n), replay.value, replay.lo, replay.hi, replay.std_error,
      static_cast<long long>(n), online,
      online >= replay.lo && online <= replay.hi ? "inside" : "outside", online - replay.value, z);
}

// N ~ Binomial(n_log, 1/10): mean 1797, sd sqrt(17970 * 0.1 * 0.9) = 40.2. Five sd.
void ExpectMatchedCount(int64_t n, int64_t n_log, int k) {
  const double p = 1.0 / k;
  EXPECT_NEAR(static_cast<double>(n), n_log * p, 5.0 * std::sqrt(n_log * p * (1.0 - p)));
}

// The acceptance test, on the rows in one fixed random order (i.i.d. rows, the
// guarantee's premise): the replay estimate of LinUCB over its N matched events agrees with the
// accuracy LinUCB reaches in its first N rounds online over the full data in that order.
TEST(DigitsReplayTest, ReplayEstimateAgreesWithOnlineFirstNRoundsOnShuffledRows) {
  REQUIRE_DATA_FILE(path, "multiclass/digits.csv");
  absl::StatusOr<MulticlassData> data = LoadDigits(path);
  ASSERT_THAT(data.status(), IsOk());
  ASSERT_EQ(data->classes, 10);
  const int64_t rows = static_cast<int64_t>(data->labels.size());
  absl::StatusOr<PolicyConfig> config = MulticlassPolicyConfig("linucb", DigitsOptions());
  ASSERT_THAT(config.status(), IsOk());

  const MulticlassData shuffled = Rows(*data, Shuffled(rows, kShuffleSeed));
  absl::StatusOr<OffPolicyEstimate> replay =
      ReplayLinUcb(Rows(shuffled, Cycled(rows, kPasses * rows)), *config, kLogSeed, kReplaySeed);
  ASSERT_THAT(replay.status(), IsOk());
  const int64_t n = replay->events;
  ExpectMatchedCount(n, kPasses * rows, data->classes);
  const double online = OnlineAccuracy(Rows(shuffled, Cycled(rows, n)), *config, 7);

  Report("digits, rows shuffled once (seed 17), 10-pass uniform log, LinUCB alpha 0.1 lambda 5:",
         *replay, online);
  EXPECT_LE(AgreementZ(*replay, online, n), OffPolicyOptions().z);
}

// The exact finite-sample law in file order: the replay estimate agrees with LinUCB run online
// over an independent Bernoulli(1/10) thinning of the same 10-pass stream. Also prints the first
// N rows in file order, which the rows' writer blocks make easier (see the top of the file).
TEST(DigitsReplayTest, ReplayEstimateAgreesWithOnlineOnThinnedStreamInFileOrder) {
  REQUIRE_DATA_FILE(path, "multiclass/digits.csv");
  absl::StatusOr<MulticlassData> data = LoadDigits(path);
  ASSERT_THAT(data.status(), IsOk());
  ASSERT_EQ(data->classes, 10);
  const int64_t rows = static_cast<int64_t>(data->labels.size());
  absl::StatusOr<PolicyConfig> config = MulticlassPolicyConfig("linucb", DigitsOptions());
  ASSERT_THAT(config.status(), IsOk());

  absl::StatusOr<OffPolicyEstimate> replay =
      ReplayLinUcb(Rows(*data, Cycled(rows, kPasses * rows)), *config, kLogSeed, kReplaySeed);
  ASSERT_THAT(replay.status(), IsOk());
  const int64_t n = replay->events;
  ExpectMatchedCount(n, kPasses * rows, data->classes);
  const double thinned =
      OnlineAccuracy(Rows(*data, Thinned(rows, data->classes, n, kThinSeed)), *config, 7);
  const double first_rows = OnlineAccuracy(Rows(*data, Cycled(rows, n)), *config, 7);

  Report("digits, file order, online over a Bernoulli(1/10) thinning of the 10-pass stream:",
         *replay, thinned);
  Report("digits, file order, online over the first N rows (not exchangeable: not asserted):",
         *replay, first_rows);
  EXPECT_LE(AgreementZ(*replay, thinned, n), OffPolicyOptions().z);
}

// The calibration quoted at the top of the file: 60 seeds of each scheme (about 25 s).
// Run with --gtest_also_run_disabled_tests.
TEST(DigitsReplayTest, DISABLED_Calibration) {
  REQUIRE_DATA_FILE(path, "multiclass/digits.csv");
  absl::StatusOr<MulticlassData> data = LoadDigits(path);
  ASSERT_THAT(data.status(), IsOk());
  const int64_t rows = static_cast<int64_t>(data->labels.size());
  const int k = data->classes;
  absl::StatusOr<PolicyConfig> config = MulticlassPolicyConfig("linucb", DigitsOptions());
  ASSERT_THAT(config.status(), IsOk());
  const MulticlassData stream = Rows(*data, Cycled(rows, kPasses * rows));
  constexpr int kReps = 60;
  std::vector<std::pair<const char*, std::vector<double>>> series = {
      {"replay estimate (file-order log)", {}},
      {"replay N", {}},
      {"online, thinned stream, file order", {}},
      {"online, random permutation", {}},
      {"online, first rows in file order", {}}};
  for (int s = 0; s < kReps; ++s) {
    absl::StatusOr<OffPolicyEstimate> replay = ReplayLinUcb(stream, *config, 1000 + s, 50 + s);
    ASSERT_THAT(replay.status(), IsOk());
    const uint64_t tie_seed = 100 + s;
    series[0].second.push_back(replay->value);
    series[1].second.push_back(static_cast<double>(replay->events));
    series[2].second.push_back(
        OnlineAccuracy(Rows(*data, Thinned(rows, k, rows, 300 + s)), *config, tie_seed));
    series[3].second.push_back(
        OnlineAccuracy(Rows(*data, Shuffled(rows, 500 + s)), *config, tie_seed));
    series[4].second.push_back(OnlineAccuracy(*data, *config, tie_seed));
  }
  for (const auto& [name, v] : series) {
    double mean = 0.0, var = 0.0;
    for (double x : v) mean += x / kReps;
    for (double x : v) var += (x - mean) * (x - mean) / (kReps - 1);
    std::printf("%-36s mean %.4f sd %.4f\n", name, mean, std::sqrt(var));
  }
}

}  // namespace
}  // namespace bandit::replay
