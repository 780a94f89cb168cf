#include "bandit/regret.h"

#include <cmath>
#include <cstring>
#include <map>
#include <string>
#include <vector>

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "bandit/posterior.h"
#include "bandit/random.h"
#include "tests/testutil/status_matchers.h"

namespace bandit {
namespace {

using testutil::IsOk;
using testutil::StatusIs;

RegretSample MakeSample(int64_t index, int arms, const Eigen::MatrixXd& features, int chosen,
                        double reward = 0.0) {
  RegretSample s;
  s.index = index;
  s.time = 1000.0 + static_cast<double>(index);
  for (int k = 0; k < arms; ++k) s.arms.push_back("arm" + std::to_string(k));
  s.features = features;
  s.chosen = chosen;
  s.propensity = 0.5;
  s.reward = reward;
  return s;
}

// Posteriors whose means equal `theta` to ~1e-9: noiseless data with a tiny ridge (bias
// ~ lambda / n), and a count of updates that ends on a refactorisation, so A^-1 comes from a
// Cholesky solve rather than Sherman-Morrison steps started from the ill-conditioned I / lambda.
std::vector<Posterior> ExactPosteriors(const Eigen::MatrixXd& theta, uint64_t seed) {
  PosteriorOptions opts;
  opts.ridge_lambda = 1e-9;
  Rng rng(seed);
  std::vector<Posterior> out;
  for (int a = 0; a < theta.cols(); ++a) {
    Posterior p(static_cast<int>(theta.rows()), opts);
    Eigen::VectorXd x(theta.rows());
    for (int i = 0; i < 2 * Posterior::kRefactorInterval; ++i) {
      for (int j = 0; j < x.size(); ++j) x(j) = rng.Normal();
      p.Update(x, theta.col(a).dot(x));
    }
    out.push_back(p);
  }
  return out;
}

RegretEstimator::PosteriorLookup LookupOf(const std::vector<Posterior>& posteriors) {
  return [&posteriors](std::string_view arm) -> const Posterior* {
    // Arm ids are "arm<k>".
    const int k = std::stoi(std::string(arm.substr(3)));
    return k < static_cast<int>(posteriors.size()) ? &posteriors[k] : nullptr;
  };
}

TEST(ReservoirSlotTest, FirstSizeIndicesFillTheirOwnSlot) {
  for (int64_t i = 0; i < 50; ++i) EXPECT_EQ(RegretEstimator::ReservoirSlot(9, i, 50), i);
  EXPECT_EQ(RegretEstimator::ReservoirSlot(9, 0, 0), std::nullopt);
}

TEST(ReservoirSlotTest, IsAPureFunctionOfSeedAndIndex) {
  int differ = 0;
  for (int64_t i = 100; i < 1100; ++i) {
    EXPECT_EQ(RegretEstimator::ReservoirSlot(3, i, 40), RegretEstimator::ReservoirSlot(3, i, 40));
    differ += RegretEstimator::ReservoirSlot(3, i, 40) != RegretEstimator::ReservoirSlot(4, i, 40);
  }
  // Other seeds give other streams: about 2 * (40 / i) of the 1000 indices are kept by one seed
  // only, so at least a few differ.
  EXPECT_GT(differ, 10);
}

// After T decisions every index must be in the reservoir with probability size / T. Over S
// independent seeds the count for one index is Binomial(S, p): each must lie within 4 sigma of
// S p, and the chi-square over all T indices (T - 1 = 199 degrees of freedom, approximately,
// since per-seed totals are fixed) must be below its 99.99% point (~ 199 + 4.3 sqrt(2 * 199)).
TEST(ReservoirSlotTest, KeepsEveryIndexWithProbabilitySizeOverT) {
  constexpr int kSize = 16;
  constexpr int kT = 200;
  constexpr int kSeeds = 4000;
  std::vector<int> kept(kT, 0);
  for (int seed = 0; seed < kSeeds; ++seed) {
    std::vector<int64_t> slots(kSize, -1);
    for (int64_t i = 0; i < kT; ++i) {
      const std::optional<int> j = RegretEstimator::ReservoirSlot(seed, i, kSize);
      if (j.has_value()) slots[*j] = i;
    }
    for (int64_t i : slots) {
      ASSERT_GE(i, 0);
      ++kept[i];
    }
  }
  const double p = static_cast<double>(kSize) / kT;
  const double mean = kSeeds * p;
  const double sd = std::sqrt(kSeeds * p * (1 - p));
  double chi2 = 0.0;
  for (int i = 0; i < kT; ++i) {
    EXPECT_NEAR(kept[i], mean, 4 * sd) << "index " << i;
    chi2 += (kept[i] - mean) * (kept[i] - mean) / (mean * (1 - p));
  }
  EXPECT_LT(chi2, 199 + 4.3 * std::sqrt(2.0 * 199));
}

TEST(RegretSampleTest, EncodeDecodeRoundTrip) {
  Eigen::MatrixXd f(3, 2);
  f << 1, -2.5, 0.125, 1e300, -0.0, 3;
  RegretSample s = MakeSample(77, 2, f, 1, 0.75);
  s.arms[1] = std::string("with\0nul", 8);
  absl::StatusOr<RegretSample> d = RegretSample::Decode(s.Encode());
  ASSERT_THAT(d, IsOk());
  EXPECT_EQ(d->index, 77);
  EXPECT_EQ(d->time, s.time);
  EXPECT_EQ(d->arms, s.arms);
  EXPECT_EQ(d->features, s.features);
  EXPECT_EQ(d->chosen, 1);
  EXPECT_EQ(d->propensity, 0.5);
  EXPECT_EQ(d->reward, 0.75);

  // Shared column.
  RegretSample shared = MakeSample(3, 5, Eigen::MatrixXd::Constant(4, 1, 2.0), 4);
  d = RegretSample::Decode(shared.Encode());
  ASSERT_THAT(d, IsOk());
  EXPECT_EQ(d->features, shared.features);
  EXPECT_EQ(d->arms.size(), 5u);
}

TEST(RegretSampleTest, RejectsEveryTruncation) {
  const std::string bytes = MakeSample(5, 3, Eigen::MatrixXd::Ones(2, 3), 2).Encode();
  for (size_t n = 0; n < bytes.size(); ++n) {
    EXPECT_THAT(RegretSample::Decode(std::string_view(bytes).substr(0, n)),
                StatusIs(absl::StatusCode::kInvalidArgument, testing::_))
        << "prefix " << n;
  }
  EXPECT_THAT(RegretSample::Decode(bytes + "x"),
              StatusIs(absl::StatusCode::kInvalidArgument, testing::_));
}

TEST(RegretSampleTest, RejectsCorruptFields) {
  const RegretSample good = MakeSample(5, 3, Eigen::MatrixXd::Ones(2, 3), 2);
  auto decode_with = [](RegretSample s) { return RegretSample::Decode(s.Encode()); };
  const auto invalid = StatusIs(absl::StatusCode::kInvalidArgument, testing::_);

  std::string bytes = good.Encode();
  bytes[0] = 9;  // version
  EXPECT_THAT(RegretSample::Decode(bytes), invalid);

  RegretSample s = good;
  s.chosen = 3;
  EXPECT_THAT(decode_with(s), invalid);
  s.chosen = -1;
  EXPECT_THAT(decode_with(s), invalid);
  s = good;
  s.features = Eigen::MatrixXd::Ones(2, 2);  // neither 1 nor K columns
  EXPECT_THAT(decode_with(s), invalid);
  s = good;
  s.features(1, 1) = std::nan("");
  EXPECT_THAT(decode_with(s), invalid);
  s = good;
  s.reward = INFINITY;
  EXPECT_THAT(decode_with(s), invalid);
  s = good;
  s.propensity = 0.0;
  EXPECT_THAT(decode_with(s), invalid);
  s = good;
  s.arms.clear();
  s.features = Eigen::MatrixXd::Ones(2, 1);
  s.chosen = 0;
  EXPECT_THAT(decode_with(s), invalid);

  // A huge arm count in a short buffer must fail without allocating for it.
  bytes = good.Encode();
  const uint32_t huge = 0xFFFFFFF0u;
  std::memcpy(&bytes[17], &huge, 4);
  EXPECT_THAT(RegretSample::Decode(bytes), invalid);
}

// Random byte flips: Decode either rejects or returns a sample that re-encodes to the same
// bytes (the format has no redundancy to detect every flip); it never crashes.
TEST(RegretSampleTest, SurvivesRandomCorruption) {
  const std::string bytes = MakeSample(123, 4, Eigen::MatrixXd::Ones(3, 4), 1, 1.0).Encode();
  Rng rng(5);
  int rejected = 0;
  for (int trial = 0; trial < 5000; ++trial) {
    std::string b = bytes;
    const int flips = 1 + static_cast<int>(rng.Below(4));
    for (int f = 0; f < flips; ++f) b[rng.Below(b.size())] ^= static_cast<char>(1 + rng.Below(255));
    absl::StatusOr<RegretSample> d = RegretSample::Decode(b);
    if (d.ok()) {
      EXPECT_EQ(d->Encode(), b);
    } else {
      ++rejected;
    }
  }
  EXPECT_GT(rejected, 0);
}

// A hand-built case whose gaps are known exactly: posteriors fitted to noiseless data (means
// exact to ~1e-9) and every decision kept, so the estimate is the exact sum of gaps, the
// sampling term vanishes (n = T) and the model term is ~0.
TEST(RegretEstimatorTest, EstimateIsExactWhenEveryDecisionIsKeptAndMeansAreExact) {
  Eigen::MatrixXd theta(2, 3);
  theta << 1.0, 0.0, -1.0,  //
      0.0, 1.0, 0.5;
  const std::vector<Posterior> posteriors = ExactPosteriors(theta, 1);
  const Posterior prior(2, PosteriorOptions{});

  RegretOptions opts;
  // Rewards here are placeholders, not draws from the posteriors' model, so the residual
  // bias term (which trusts them) is off; regret_calibration_test covers it.
  opts.residual_bias = false;
  opts.reservoir_size = 1000;
  opts.recent_window = 50;
  opts.buckets = 4;
  RegretEstimator est(opts);
  Rng rng(2);
  std::vector<double> gaps;
  double reward_sum = 0.0;
  for (int64_t t = 0; t < 200; ++t) {
    Eigen::MatrixXd x(2, 1);
    x << rng.Normal(), rng.Normal();
    const int chosen = static_cast<int>(rng.Below(3));
    const Eigen::VectorXd means = theta.transpose() * x.col(0);
    gaps.push_back(means.maxCoeff() - means(chosen));
    reward_sum += 0.5 * t;
    ASSERT_TRUE(est.Observe(MakeSample(t, 3, x, chosen, 0.5 * t)).ok());
  }
  double total = 0.0;
  for (double g : gaps) total += g;
  const RegretEstimate e = est.Estimate(LookupOf(posteriors), prior);
  EXPECT_EQ(e.decisions, 200);
  EXPECT_DOUBLE_EQ(e.reward_sum, reward_sum);
  EXPECT_NEAR(e.cumulative, total, 1e-6);
  EXPECT_LE(e.cumulative_lo, total);
  EXPECT_GE(e.cumulative_hi, total);
  EXPECT_LT(e.cumulative_hi - e.cumulative_lo, 1e-3);

  double recent = 0.0;
  for (int t = 150; t < 200; ++t) recent += gaps[t];
  EXPECT_EQ(e.recent_count, 50);
  EXPECT_NEAR(e.recent_rate, recent / 50, 1e-9);
  EXPECT_LE(e.recent_lo, e.recent_rate);
  EXPECT_GE(e.recent_hi, e.recent_rate);

  ASSERT_EQ(e.series.size(), 4u);
  double partial = 0.0;
  for (int b = 0; b < 4; ++b) {
    for (int t = 50 * b; t < 50 * (b + 1); ++t) partial += gaps[t];
    EXPECT_EQ(e.series[b].decisions, 50 * (b + 1));
    EXPECT_NEAR(e.series[b].cumulative, partial, 1e-6);
  }
}

TEST(RegretEstimatorTest, UnknownArmsUseThePrior) {
  Eigen::MatrixXd theta(1, 1);
  theta << 2.0;
  const std::vector<Posterior> posteriors = ExactPosteriors(theta, 3);  // only arm0 known
  const Posterior prior(1, PosteriorOptions{});                         // mean 0
  RegretEstimator est(RegretOptions{});
  // Choosing arm1 (prior mean 0) at x = 1 when arm0 predicts 2: gap 2.
  ASSERT_TRUE(est.Observe(MakeSample(0, 2, Eigen::MatrixXd::Ones(1, 1), 1)).ok());
  // Choosing arm0 at x = -1: arm1's prior mean 0 beats -2, gap 2.
  ASSERT_TRUE(est.Observe(MakeSample(1, 2, -Eigen::MatrixXd::Ones(1, 1), 0)).ok());
  EXPECT_NEAR(est.Estimate(LookupOf(posteriors), prior).cumulative, 4.0, 1e-6);
  // All arms at the prior N(0, 1 / lambda = 1) with no data (residual variance defaults to 1):
  // each decision's expected regret is E[max of two N(0, 1)] - 0 = 1 / sqrt(pi).
  EXPECT_NEAR(est.Estimate(nullptr, prior).cumulative, 2.0 / std::sqrt(M_PI), 1e-6);
}

TEST(RegretEstimatorTest, EmptyEstimatorEstimatesNothing) {
  RegretEstimator est(RegretOptions{});
  const RegretEstimate e = est.Estimate(nullptr, Posterior(2, PosteriorOptions{}));
  EXPECT_EQ(e.decisions, 0);
  EXPECT_EQ(e.cumulative, 0.0);
  EXPECT_TRUE(e.series.empty());
}

// Subsampled, exact means: the interval is the sampling one, T^2 (1 - n/T) s^2 / n. Over 300
// independent seeds its coverage of the exact total is ~95%; the number of misses is then
// Binomial(300, 0.05) (mean 15, sd 3.8), so between 1 and 34 misses is a 4-sigma band.
TEST(RegretEstimatorTest, SamplingIntervalCoversTheTotalAtTheNominalRate) {
  Eigen::MatrixXd theta(2, 4);
  theta << 1.0, 0.0, -1.0, 0.3,  //
      0.0, 1.0, 0.5, -0.7;
  const std::vector<Posterior> posteriors = ExactPosteriors(theta, 4);
  const Posterior prior(2, PosteriorOptions{});
  constexpr int kSeeds = 300;
  constexpr int kT = 4000;
  int misses = 0;
  for (int seed = 0; seed < kSeeds; ++seed) {
    RegretOptions opts;
    // Rewards here are placeholders, not draws from the posteriors' model, so the residual
    // bias term (which trusts them) is off; regret_calibration_test covers it.
    opts.residual_bias = false;
    opts.reservoir_size = 200;
    opts.seed = 1000 + seed;
    RegretEstimator est(opts);
    Rng rng(seed);
    double total = 0.0;
    for (int64_t t = 0; t < kT; ++t) {
      Eigen::MatrixXd x(2, 1);
      x << rng.Normal(), rng.Normal();
      // Regret that falls over time, as in a learning policy: random arm early, best arm late.
      const Eigen::VectorXd means = theta.transpose() * x.col(0);
      int chosen;
      if (rng.Uniform() < 1.0 - static_cast<double>(t) / kT) {
        chosen = static_cast<int>(rng.Below(4));
      } else {
        means.maxCoeff(&chosen);
      }
      total += means.maxCoeff() - means(chosen);
      ASSERT_TRUE(est.Observe(MakeSample(t, 4, x, chosen)).ok());
    }
    const RegretEstimate e = est.Estimate(LookupOf(posteriors), prior);
    if (total < e.cumulative_lo || total > e.cumulative_hi) ++misses;
  }
  RecordProperty("misses", misses);
  EXPECT_GE(misses, 1);
  EXPECT_LE(misses, 34);
}

// Model term: arms' true parameters drawn from the prior the posteriors assume (N(0, I) with
// noise sd 1 and lambda 1), so theta | data ~ N(theta_hat, sigma^2 A^-1) exactly and the estimate
// (the posterior expected regret) is calibrated for the true regret. Every decision is kept, so
// the interval is the model one. If it were exact its coverage over 300 seeds would be 95%
// (misses ~ Binomial(300, 0.05): at most 34 at 4 sigma); it linearises around the plug-in
// argmaxes and estimates sigma^2, which this bound also checks is not far off.
TEST(RegretEstimatorTest, ModelIntervalCoversTheTrueRegret) {
  constexpr int kSeeds = 300;
  constexpr int kArms = 3;
  constexpr int kDim = 3;
  int misses = 0;
  double width_sum = 0.0;
  for (int seed = 0; seed < kSeeds; ++seed) {
    Rng rng(100 + seed);
    Eigen::MatrixXd theta(kDim, kArms);
    for (int i = 0; i < theta.size(); ++i) theta(i) = rng.Normal();
    std::vector<Posterior> posteriors;
    for (int a = 0; a < kArms; ++a) {
      Posterior p(kDim, PosteriorOptions{});
      Eigen::VectorXd x(kDim);
      for (int i = 0; i < 60; ++i) {
        for (int j = 0; j < kDim; ++j) x(j) = rng.Normal();
        p.Update(x, theta.col(a).dot(x) + rng.Normal());
      }
      posteriors.push_back(p);
    }
    RegretOptions opts;
    // Rewards here are placeholders, not draws from the posteriors' model, so the residual
    // bias term (which trusts them) is off; regret_calibration_test covers it.
    opts.residual_bias = false;
    opts.reservoir_size = 500;
    RegretEstimator est(opts);
    double target = 0.0;
    for (int64_t t = 0; t < 500; ++t) {
      Eigen::MatrixXd x(kDim, 1);
      for (int j = 0; j < kDim; ++j) x(j, 0) = rng.Normal();
      const int chosen = static_cast<int>(rng.Below(kArms));
      const Eigen::VectorXd truth = theta.transpose() * x.col(0);
      target += truth.maxCoeff() - truth(chosen);
      ASSERT_TRUE(est.Observe(MakeSample(t, kArms, x, chosen)).ok());
    }
    const RegretEstimate e = est.Estimate(LookupOf(posteriors), Posterior(kDim, {}));
    width_sum += e.cumulative_hi - e.cumulative_lo;
    if (target < e.cumulative_lo || target > e.cumulative_hi) ++misses;
  }
  RecordProperty("misses", misses);
  EXPECT_GT(width_sum, 0.0);
  EXPECT_LE(misses, 34);
  EXPECT_GE(misses, 1);
}

TEST(RegretEstimatorTest, RecentIsTheLastWindowOldestFirst) {
  RegretOptions opts;
  opts.recent_window = 7;
  RegretEstimator est(opts);
  for (int64_t t = 0; t < 5; ++t) ASSERT_TRUE(est.Observe(MakeSample(t, 1, Eigen::MatrixXd::Ones(1, 1), 0)).ok());
  std::vector<const RegretSample*> recent = est.Recent();
  ASSERT_EQ(recent.size(), 5u);
  for (int i = 0; i < 5; ++i) EXPECT_EQ(recent[i]->index, i);
  for (int64_t t = 5; t < 23; ++t) ASSERT_TRUE(est.Observe(MakeSample(t, 1, Eigen::MatrixXd::Ones(1, 1), 0)).ok());
  recent = est.Recent();
  ASSERT_EQ(recent.size(), 7u);
  for (int i = 0; i < 7; ++i) EXPECT_EQ(recent[i]->index, 16 + i);
}

void ExpectSameEstimate(const RegretEstimate& a, const RegretEstimate& b) {
  EXPECT_EQ(a.decisions, b.decisions);
  EXPECT_EQ(a.reward_sum, b.reward_sum);
  EXPECT_DOUBLE_EQ(a.cumulative, b.cumulative);
  EXPECT_DOUBLE_EQ(a.cumulative_lo, b.cumulative_lo);
  EXPECT_DOUBLE_EQ(a.cumulative_hi, b.cumulative_hi);
  EXPECT_DOUBLE_EQ(a.recent_rate, b.recent_rate);
  EXPECT_DOUBLE_EQ(a.recent_lo, b.recent_lo);
  EXPECT_DOUBLE_EQ(a.recent_hi, b.recent_hi);
  EXPECT_EQ(a.recent_count, b.recent_count);
  ASSERT_EQ(a.series.size(), b.series.size());
  for (size_t i = 0; i < a.series.size(); ++i) {
    EXPECT_EQ(a.series[i].decisions, b.series[i].decisions);
    EXPECT_DOUBLE_EQ(a.series[i].cumulative, b.series[i].cumulative);
  }
}

// Restoring from the persisted parts (through Encode/Decode, as the server does) gives the same
// estimate, and both copies keep agreeing as more decisions arrive (the ring and the reservoir
// continue where the original left off).
TEST(RegretEstimatorTest, RestoreGivesTheSameEstimate) {
  Eigen::MatrixXd theta(3, 3);
  Rng trng(8);
  for (int i = 0; i < theta.size(); ++i) theta(i) = trng.Normal();
  const std::vector<Posterior> posteriors = ExactPosteriors(theta, 9);
  const Posterior prior(3, PosteriorOptions{});
  RegretOptions opts;
  opts.reservoir_size = 64;
  opts.recent_window = 30;
  opts.buckets = 10;
  opts.seed = 11;
  RegretEstimator original(opts);
  Rng rng(10);
  auto observe = [&](RegretEstimator& e, int64_t t, Rng& r) {
    Eigen::MatrixXd x(3, 3);
    for (int i = 0; i < x.size(); ++i) x(i) = r.Normal();
    ASSERT_TRUE(e.Observe(MakeSample(t, 3, x, static_cast<int>(r.Below(3)), r.Uniform())).ok());
  };
  for (int64_t t = 0; t < 1000; ++t) observe(original, t, rng);

  auto round_trip = [](const RegretSample& s) { return *RegretSample::Decode(s.Encode()); };
  std::vector<RegretSample> reservoir, recent;
  for (const RegretSample& s : original.reservoir()) reservoir.push_back(round_trip(s));
  for (const RegretSample* s : original.Recent()) recent.push_back(round_trip(*s));
  RegretEstimator restored(opts);
  restored.Restore(original.decisions(), original.reward_sum(), reservoir, recent);
  ExpectSameEstimate(original.Estimate(LookupOf(posteriors), prior),
                     restored.Estimate(LookupOf(posteriors), prior));

  Rng rng_copy = rng;
  for (int64_t t = 1000; t < 1500; ++t) {
    observe(original, t, rng);
    observe(restored, t, rng_copy);
  }
  ExpectSameEstimate(original.Estimate(LookupOf(posteriors), prior),
                     restored.Estimate(LookupOf(posteriors), prior));
  ASSERT_EQ(original.Recent().size(), restored.Recent().size());
  for (size_t i = 0; i < original.Recent().size(); ++i) {
    EXPECT_EQ(original.Recent()[i]->index, restored.Recent()[i]->index);
  }
  for (size_t i = 0; i < original.reservoir().size(); ++i) {
    EXPECT_EQ(original.reservoir()[i].index, restored.reservoir()[i].index);
  }
}

}  // namespace
}  // namespace bandit
