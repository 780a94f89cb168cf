// Posterior against a reference model: the closed-form ridge solve of the same (weighted,
// discounted) events, computed independently with Eigen's LDLT. Also the wire format (round trip,
// rejection of corrupt input) and option validation.
#include "bandit/posterior.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <numeric>
#include <string>
#include <vector>

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "absl/status/status.h"
#include "bandit/random.h"
#include "tests/testutil/status_matchers.h"

namespace bandit {
namespace {

using ::testutil::IsOk;
using ::testutil::StatusIs;
using ::testing::_;
using ::testing::HasSubstr;

struct Event {
  Eigen::VectorXd x;
  double r = 0.0;
  double w = 1.0;
  double t = 0.0;
};

// The reference model: A = lambda I + sum g_i w_i x_i x_i^T, b = sum g_i w_i r_i x_i with
// g_i = 2^{-(T - t_i) / h} (1 without forgetting), T = max t_i; solved by LDLT.
struct ClosedForm {
  Eigen::MatrixXd a;
  Eigen::VectorXd b;
  Eigen::VectorXd theta;
  Eigen::LDLT<Eigen::MatrixXd> ldlt;
  double weight_sum = 0.0;

  double Variance(const Eigen::VectorXd& x) const { return x.dot(ldlt.solve(x)); }
};

ClosedForm Solve(const std::vector<Event>& events, int d, const PosteriorOptions& opt) {
  double t_max = events.empty() ? 0.0 : events[0].t;
  for (const Event& e : events) t_max = std::max(t_max, e.t);
  ClosedForm cf;
  cf.a = opt.lambda * Eigen::MatrixXd::Identity(d, d);
  cf.b = Eigen::VectorXd::Zero(d);
  // X^T W X by blocked GEMM: a different summation order from the posterior's rank-one sums.
  constexpr int kBlock = 4096;
  for (size_t start = 0; start < events.size(); start += kBlock) {
    const int n = static_cast<int>(std::min<size_t>(kBlock, events.size() - start));
    Eigen::MatrixXd x(n, d);
    Eigen::VectorXd wg(n), r(n);
    for (int i = 0; i < n; ++i) {
      const Event& e = events[start + i];
      x.row(i) = e.x.transpose();
      const double g = opt.half_life > 0.0 ? std::exp2(-(t_max - e.t) / opt.half_life) : 1.0;
      wg(i) = e.w * g;
      r(i) = e.r;
      cf.weight_sum += wg(i);
    }
    cf.a.noalias() += x.transpose() * wg.asDiagonal() * x;
    cf.b.noalias() += x.transpose() * (wg.array() * r.array()).matrix();
  }
  cf.ldlt.compute(cf.a);
  cf.theta = cf.ldlt.solve(cf.b);
  return cf;
}

// Linear rewards with noise, contexts ~ N(0, I), weights uniform in (0, 2], times in [0, t_span).
std::vector<Event> MakeEvents(int n, int d, uint64_t seed, double t_span) {
  Rng rng(seed);
  Eigen::VectorXd theta_true(d);
  // Components of order 1 (|theta_j| in [0.5, 1.5]) so that no b_j is a near-cancelling sum.
  for (int j = 0; j < d; ++j) theta_true(j) = (rng.Uniform() < 0.5 ? -1 : 1) * (0.5 + rng.Uniform());
  std::vector<Event> events(n);
  for (Event& e : events) {
    e.x.resize(d);
    for (int j = 0; j < d; ++j) e.x(j) = rng.Normal();
    e.r = theta_true.dot(e.x) + 0.1 * rng.Normal();
    e.w = 2.0 * (1.0 - rng.Uniform());  // (0, 2]
    e.t = t_span * rng.Uniform();
  }
  return events;
}

double RelErr(const Eigen::VectorXd& got, const Eigen::VectorXd& want) {
  return (got - want).norm() / want.norm();
}
double RelErr(double got, double want) { return std::abs(got - want) / std::abs(want); }

void ApplyAll(Posterior& p, const std::vector<Event>& events) {
  for (const Event& e : events) p.Update(e.x, e.r, e.w, e.t);
}

TEST(PosteriorTest, PriorHasZeroMeanAndCovarianceIdentityOverLambda) {
  Posterior p(3, {.lambda = 4.0});
  EXPECT_EQ(p.dim(), 3);
  EXPECT_EQ(p.theta(), Eigen::VectorXd::Zero(3));
  EXPECT_EQ(p.covariance(), Eigen::MatrixXd::Identity(3, 3) / 4.0);
  EXPECT_EQ(p.update_count(), 0);
  EXPECT_DOUBLE_EQ(p.Variance(Eigen::Vector3d(1, 2, 2)), 9.0 / 4.0);
  EXPECT_DOUBLE_EQ(p.StdDev(Eigen::Vector3d(1, 2, 2)), 1.5);
}

// Encode stores only the upper triangle of S, so S must be exactly symmetric for Decode to
// reproduce it bit for bit; Merge and forgetting rescales must keep it so.
TEST(PosteriorTest, StatisticsStayExactlySymmetric) {
  for (const double half_life : {0.0, 20.0}) {
    Posterior p(7, {.half_life = half_life});
    ApplyAll(p, MakeEvents(500, 7, 30, 100.0));
    Posterior q(7, {.half_life = half_life});
    ApplyAll(q, MakeEvents(300, 7, 31, 200.0));
    p.Merge(q);
    EXPECT_EQ(p.stats_xx(), p.stats_xx().transpose()) << "half_life = " << half_life;
  }
}

// Tolerance: the posterior's S and b are sequential sums of n = 1e6 terms, the reference's are
// GEMM sums; each has forward error <= n * eps * sum|term| ~ 1e6 * 1.1e-16 = 1.1e-10 relative
// (sum|term| ~ |sum| on the diagonal of S; b_j has |theta_j| >= 0.5 against unit-variance
// contexts, so sum|w r x_j| / |sum w r x_j| is a small constant). A = lambda I + S has condition
// number ~ ((1 + sqrt(d/n)) / (1 - sqrt(d/n)))^2 ~ 1.02, so theta and x^T A^-1 x inherit
// ~1e-10. A^-1 between refactorisations adds at most 255 Sherman-Morrison steps of O(d eps)
// error each (~1e-12). 1e-9 holds with margin; a lost update would be ~1e-6 (1 / n).
TEST(PosteriorTest, MatchesClosedFormRidgeAfterMillionUpdates) {
  constexpr int kDim = 16;
  constexpr int kN = 1000000;
  const PosteriorOptions opt{.lambda = 1.0};
  const std::vector<Event> events = MakeEvents(kN, kDim, /*seed=*/1, /*t_span=*/1e6);
  Posterior p(kDim, opt);
  ApplyAll(p, events);
  const ClosedForm cf = Solve(events, kDim, opt);

  EXPECT_EQ(p.update_count(), kN);
  EXPECT_LE(RelErr(p.theta(), cf.theta), 1e-9);
  EXPECT_LE((p.Precision() - cf.a).norm() / cf.a.norm(), 1e-9);
  EXPECT_LE(RelErr(p.weight_sum(), cf.weight_sum), 1e-9);
  Rng rng(2);
  for (int trial = 0; trial < 10; ++trial) {
    Eigen::VectorXd x(kDim);
    for (int j = 0; j < kDim; ++j) x(j) = rng.Normal();
    EXPECT_LE(RelErr(p.Variance(x), cf.Variance(x)), 1e-9) << "trial " << trial;
    EXPECT_LE(RelErr(p.Mean(x), cf.theta.dot(x)), 1e-9) << "trial " << trial;
  }
}

// Just after (and just before) a refactorisation the Sherman-Morrison path must agree with the
// factorised one: check at counts that are not multiples of kRefactorInterval.
TEST(PosteriorTest, ShermanMorrisonStepsMatchClosedForm) {
  constexpr int kDim = 5;
  const PosteriorOptions opt{.lambda = 0.5};
  const std::vector<Event> events = MakeEvents(2 * Posterior::kRefactorInterval + 7, kDim, 3, 1.0);
  Posterior p(kDim, opt);
  for (int n = 1; n <= static_cast<int>(events.size()); ++n) {
    p.Update(events[n - 1].x, events[n - 1].r, events[n - 1].w);
    if (n % 37 != 0 && n != Posterior::kRefactorInterval - 1) continue;
    const ClosedForm cf = Solve({events.begin(), events.begin() + n}, kDim, opt);
    // Few hundred terms, condition number <= ~10: 1e-11 is ~1000x the expected rounding.
    EXPECT_LE(RelErr(p.theta(), cf.theta), 1e-11) << "n = " << n;
    EXPECT_LE((p.covariance() - cf.ldlt.solve(Eigen::MatrixXd::Identity(kDim, kDim))).norm(),
              1e-11 * p.covariance().norm())
        << "n = " << n;
  }
}

// Forgetting: each rescale multiplies the accumulated sums by one rounded factor (<= 2 eps
// relative each, plus one exp2 rounding), so after N = 3000 events the discounted sums differ
// from the direct 2^{-(T - t_i)/h} weights by <= ~N * 3 eps ~ 2e-12 relative; events span 20
// half-lives, so the smallest discounts are ~1e-6 and the condition number of A stays < ~1e3
// (d = 8, lambda = 1, effective sample ~ h * rate = 150). 1e-8 leaves margin; using the wrong
// anchor time T or the wrong sign of an age would be O(1).
TEST(PosteriorTest, ForgettingMatchesDiscountedClosedFormInAnyOrder) {
  constexpr int kDim = 8;
  const PosteriorOptions opt{.lambda = 1.0, .half_life = 50.0};
  std::vector<Event> events = MakeEvents(3000, kDim, 4, /*t_span=*/1000.0);
  const ClosedForm cf = Solve(events, kDim, opt);
  const double t_max =
      std::max_element(events.begin(), events.end(),
                       [](const Event& a, const Event& b) { return a.t < b.t; })->t;

  // Events arrive in random time order (the generator draws t uniformly).
  Posterior shuffled(kDim, opt);
  ApplyAll(shuffled, events);
  std::vector<Event> sorted = events;
  std::sort(sorted.begin(), sorted.end(), [](const Event& a, const Event& b) { return a.t < b.t; });
  Posterior increasing(kDim, opt);
  ApplyAll(increasing, sorted);
  std::vector<Event> reversed(sorted.rbegin(), sorted.rend());
  Posterior decreasing(kDim, opt);
  ApplyAll(decreasing, reversed);

  Rng rng(5);
  for (const Posterior* p : {&shuffled, &increasing, &decreasing}) {
    EXPECT_DOUBLE_EQ(p->as_of_time(), t_max);
    EXPECT_LE(RelErr(p->theta(), cf.theta), 1e-8);
    EXPECT_LE((p->Precision() - cf.a).norm() / cf.a.norm(), 1e-8);
    EXPECT_LE(RelErr(p->weight_sum(), cf.weight_sum), 1e-8);
    for (int trial = 0; trial < 5; ++trial) {
      Eigen::VectorXd x(kDim);
      for (int j = 0; j < kDim; ++j) x(j) = rng.Normal();
      EXPECT_LE(RelErr(p->Variance(x), cf.Variance(x)), 1e-8);
    }
  }
  // Forgetting really discounted: the undiscounted weight sum is ~ 3000, the discounted one is
  // ~ rate * h / ln 2 = 3 * 50 / 0.69 ~ 216.
  EXPECT_LT(shuffled.weight_sum(), 400.0);
}

TEST(PosteriorTest, ForgettingHalvesStatisticsAfterOneHalfLife) {
  Posterior p(1, {.lambda = 1.0, .half_life = 10.0});
  const Eigen::VectorXd x = Eigen::VectorXd::Ones(1);
  p.Update(x, 2.0, 1.0, 5.0);
  p.Update(x, 0.0, 0.0, 15.0);  // zero weight: only advances time by one half-life
  EXPECT_DOUBLE_EQ(p.stats_xx()(0, 0), 0.5);
  EXPECT_DOUBLE_EQ(p.stats_xr()(0), 1.0);
  EXPECT_DOUBLE_EQ(p.weight_sum(), 0.5);
  EXPECT_DOUBLE_EQ(p.as_of_time(), 15.0);
  EXPECT_EQ(p.update_count(), 2);
}

// Merging two halves sums the same terms in a different grouping: relative error ~ n eps.
TEST(PosteriorTest, MergeOfTwoHalvesEqualsOnePosterior) {
  constexpr int kDim = 6;
  for (const double half_life : {0.0, 30.0}) {
    SCOPED_TRACE(testing::Message() << "half_life = " << half_life);
    const PosteriorOptions opt{.lambda = 2.0, .half_life = half_life};
    const std::vector<Event> events = MakeEvents(2000, kDim, 6, 500.0);
    Posterior all(kDim, opt), first(kDim, opt), second(kDim, opt);
    ApplyAll(all, events);
    for (size_t i = 0; i < events.size(); ++i) {
      const Event& e = events[i];
      (i % 3 == 0 ? first : second).Update(e.x, e.r, e.w, e.t);  // unequal, interleaved halves
    }
    Posterior merged = first;
    merged.Merge(second);
    Posterior merged_other_way = second;
    merged_other_way.Merge(first);
    for (const Posterior* m : {&merged, &merged_other_way}) {
      EXPECT_EQ(m->update_count(), all.update_count());
      EXPECT_DOUBLE_EQ(m->as_of_time(), all.as_of_time());
      EXPECT_LE(RelErr(m->theta(), all.theta()), 1e-10);
      EXPECT_LE((m->covariance() - all.covariance()).norm() / all.covariance().norm(), 1e-10);
      EXPECT_LE((m->stats_xx() - all.stats_xx()).norm() / all.stats_xx().norm(), 1e-10);
      EXPECT_LE(RelErr(m->weight_sum(), all.weight_sum()), 1e-10);
      EXPECT_LE(RelErr(m->reward_sq_sum(), all.reward_sq_sum()), 1e-10);
    }
    // Merging into an empty posterior is a copy of the statistics.
    Posterior empty(kDim, opt);
    empty.Merge(all);
    EXPECT_EQ(empty.stats_xx(), all.stats_xx());
    EXPECT_DOUBLE_EQ(empty.as_of_time(), all.as_of_time());
  }
}

TEST(PosteriorTest, ResidualVarianceEstimatesNoise) {
  constexpr int kDim = 4;
  const std::vector<Event> events = MakeEvents(20000, kDim, 7, 1.0);
  Posterior p(kDim, {});
  EXPECT_EQ(p.ResidualVariance(3.0), 3.0);
  ApplyAll(p, events);
  // Noise sd 0.1 -> variance 0.01; with 20000 samples its relative sd is ~ sqrt(2 / n) ~ 1%.
  EXPECT_NEAR(p.ResidualVariance(3.0), 0.01, 0.001);
}

// ---- Wire format ----

Posterior MakeTrained(int d, const PosteriorOptions& opt, int n, uint64_t seed) {
  Posterior p(d, opt);
  ApplyAll(p, MakeEvents(n, d, seed, 100.0));
  return p;
}

void ExpectSamePosterior(const Posterior& got, const Posterior& want, double tol) {
  ASSERT_EQ(got.dim(), want.dim());
  EXPECT_EQ(got.options().lambda, want.options().lambda);
  EXPECT_EQ(got.options().half_life, want.options().half_life);
  EXPECT_EQ(got.update_count(), want.update_count());
  EXPECT_EQ(got.as_of_time(), want.as_of_time());
  EXPECT_EQ(got.weight_sum(), want.weight_sum());
  EXPECT_EQ(got.reward_sum(), want.reward_sum());
  EXPECT_EQ(got.reward_sq_sum(), want.reward_sq_sum());
  // S and b are stored verbatim.
  EXPECT_EQ(got.stats_xx(), want.stats_xx());
  EXPECT_EQ(got.stats_xr(), want.stats_xr());
  // Derived state is refactorised on decode; the original may be mid Sherman-Morrison.
  EXPECT_LE(RelErr(got.theta(), want.theta()), tol);
  EXPECT_LE((got.covariance() - want.covariance()).norm() / want.covariance().norm(), tol);
}

// Tolerance 1e-12: the decoded A^-1 is a fresh Cholesky solve, the original is at most 255
// Sherman-Morrison steps away from one; both are within ~d * eps * cond(A) ~ 1e-14 of exact.
TEST(PosteriorWireTest, RoundTrip) {
  for (const PosteriorOptions& opt :
       {PosteriorOptions{}, PosteriorOptions{.lambda = 0.25, .half_life = 40.0}}) {
    for (const int d : {1, 3, 16}) {
      const Posterior p = MakeTrained(d, opt, 1000, 10 + d);
      const std::string bytes = p.Encode();
      EXPECT_EQ(bytes.size(), 1 + 4 + 8 * 7 + 8 * (d * (d + 1) / 2 + d));
      absl::StatusOr<Posterior> q = Posterior::Decode(bytes);
      ASSERT_THAT(q, IsOk());
      ExpectSamePosterior(*q, p, 1e-12);
      EXPECT_EQ(q->Encode(), bytes);
    }
  }
  // The prior round-trips too.
  absl::StatusOr<Posterior> prior = Posterior::Decode(Posterior(2, {.lambda = 3.0}).Encode());
  ASSERT_THAT(prior, IsOk());
  // Decode refactorises: 1 / sqrt(3) / sqrt(3) is within an ulp or two of 1 / 3.
  EXPECT_TRUE(prior->covariance().isApprox(Eigen::MatrixXd::Identity(2, 2) / 3.0, 1e-15));
}

TEST(PosteriorWireTest, DecodeRejectsEveryTruncationAndTrailingBytes) {
  const std::string bytes = MakeTrained(4, {}, 50, 20).Encode();
  for (size_t n = 0; n < bytes.size(); ++n) {
    EXPECT_THAT(Posterior::Decode(bytes.substr(0, n)), StatusIs(absl::StatusCode::kInvalidArgument, _))
        << "prefix of " << n << " bytes";
  }
  EXPECT_THAT(Posterior::Decode(bytes + '\0'), StatusIs(absl::StatusCode::kInvalidArgument, _));
}

TEST(PosteriorWireTest, DecodeRejectsUnknownVersion) {
  std::string bytes = MakeTrained(2, {}, 10, 21).Encode();
  for (const uint8_t version : {0, 2, 255}) {
    bytes[0] = static_cast<char>(version);
    EXPECT_THAT(Posterior::Decode(bytes),
                StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("version")));
  }
}

// Byte offsets of the fields, from the format in posterior.cc.
constexpr size_t kDimOffset = 1;
constexpr size_t kLambdaOffset = 5;
constexpr size_t kHalfLifeOffset = 13;
constexpr size_t kAsOfOffset = 21;
constexpr size_t kCountOffset = 29;
constexpr size_t kWeightSumOffset = 37;
constexpr size_t kStatsOffset = 61;  // S upper triangle, then b

std::string WithF64(std::string bytes, size_t offset, double v) {
  std::memcpy(bytes.data() + offset, &v, 8);
  return bytes;
}

TEST(PosteriorWireTest, DecodeRejectsNonFiniteAndOutOfRangeValues) {
  constexpr int kDim = 3;
  const std::string good = MakeTrained(kDim, {.half_life = 5.0}, 30, 22).Encode();
  ASSERT_THAT(Posterior::Decode(good), IsOk());
  const double nan = std::nan("");
  const double inf = HUGE_VAL;
  const size_t b_offset = kStatsOffset + 8 * (kDim * (kDim + 1) / 2);
  std::vector<size_t> f64_offsets = {kLambdaOffset, kHalfLifeOffset, kAsOfOffset,
                                     kWeightSumOffset, kWeightSumOffset + 8, kWeightSumOffset + 16};
  for (size_t off = kStatsOffset; off < good.size(); off += 8) f64_offsets.push_back(off);
  ASSERT_EQ(f64_offsets.back(), b_offset + 8 * (kDim - 1));
  for (const size_t off : f64_offsets) {
    for (const double bad : {nan, inf, -inf}) {
      EXPECT_THAT(Posterior::Decode(WithF64(good, off, bad)),
                  StatusIs(absl::StatusCode::kInvalidArgument, _))
          << "offset " << off << " value " << bad;
    }
  }
  EXPECT_THAT(Posterior::Decode(WithF64(good, kLambdaOffset, 0.0)),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("lambda")));
  EXPECT_THAT(Posterior::Decode(WithF64(good, kHalfLifeOffset, -1.0)),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("half_life")));
  // A negative update count.
  std::string bad_count = good;
  const int64_t minus_one = -1;
  std::memcpy(bad_count.data() + kCountOffset, &minus_one, 8);
  EXPECT_THAT(Posterior::Decode(bad_count), StatusIs(absl::StatusCode::kInvalidArgument, _));
  // S(0,0) = -10 with lambda = 1: A is not positive definite.
  EXPECT_THAT(Posterior::Decode(WithF64(good, kStatsOffset, -10.0)),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("positive definite")));
  // Finite statistics whose solve overflows: lambda = 1e-300 (valid), S = 0, b = 1e300 gives
  // theta = 1e600. Decoding must not hand out a posterior with an infinite mean.
  {
    std::string overflow = WithF64(good, kLambdaOffset, 1e-300);
    for (size_t off = kStatsOffset; off < b_offset; off += 8) overflow = WithF64(overflow, off, 0.0);
    overflow = WithF64(overflow, b_offset, 1e300);
    EXPECT_THAT(Posterior::Decode(overflow), StatusIs(absl::StatusCode::kInvalidArgument, _));
  }
  // Dimension 0, and a dimension that disagrees with the length.
  for (const uint32_t dim : {0u, 2u, 4u, 0xFFFFFFFFu}) {
    std::string bad_dim = good;
    std::memcpy(bad_dim.data() + kDimOffset, &dim, 4);
    EXPECT_THAT(Posterior::Decode(bad_dim), StatusIs(absl::StatusCode::kInvalidArgument, _))
        << "dim " << dim;
  }
}

// A decode that succeeds must yield a usable posterior: finite derived state, re-encodable.
void ExpectUsable(const Posterior& p, const std::string& bytes) {
  EXPECT_TRUE(p.covariance().allFinite());
  EXPECT_TRUE(p.theta().allFinite());
  EXPECT_EQ(p.Encode(), bytes);
}

TEST(PosteriorWireTest, DecodeRejectsRandomBytesWithoutCrashing) {
  Rng rng(23);
  for (int trial = 0; trial < 4000; ++trial) {
    std::string bytes(rng.Below(400), '\0');
    for (char& c : bytes) c = static_cast<char>(rng.Below(256));
    // Pure noise cannot match version, dimension and length at once (probability < 2^-40).
    EXPECT_THAT(Posterior::Decode(bytes), StatusIs(absl::StatusCode::kInvalidArgument, _))
        << "trial " << trial;
  }
}

TEST(PosteriorWireTest, DecodeOfMutatedEncodingEitherFailsCleanlyOrIsUsable) {
  Rng rng(24);
  const std::string good = MakeTrained(4, {.half_life = 8.0}, 200, 25).Encode();
  int accepted = 0;
  for (int trial = 0; trial < 4000; ++trial) {
    std::string bytes = good;
    const int flips = 1 + static_cast<int>(rng.Below(4));
    for (int f = 0; f < flips; ++f) {
      bytes[rng.Below(bytes.size())] = static_cast<char>(rng.Below(256));
    }
    if (rng.Below(8) == 0) bytes.resize(rng.Below(bytes.size() + 1));
    absl::StatusOr<Posterior> p = Posterior::Decode(bytes);
    if (p.ok()) {
      ++accepted;
      ExpectUsable(*p, bytes);
    } else {
      EXPECT_THAT(p, StatusIs(absl::StatusCode::kInvalidArgument, _)) << "trial " << trial;
    }
  }
  // Most single-byte changes inside S or b are still valid statistics; the test must exercise
  // the success path as well as the rejection path.
  EXPECT_GT(accepted, 100);
  EXPECT_LT(accepted, 4000);
}

// ---- Validate ----

TEST(PosteriorValidateTest, AcceptsValidOptions) {
  EXPECT_THAT(Posterior::Validate(1, {}), IsOk());
  EXPECT_THAT(Posterior::Validate(128, {.lambda = 1e-6, .half_life = 3600.0}), IsOk());
  EXPECT_THAT(Posterior::Validate(1 << 14, {}), IsOk());
}

TEST(PosteriorValidateTest, RejectsBadFieldsByName) {
  const double nan = std::nan("");
  const double inf = HUGE_VAL;
  for (const int dim : {0, -1, (1 << 14) + 1}) {
    EXPECT_THAT(Posterior::Validate(dim, {}),
                StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("dim")))
        << dim;
  }
  for (const double lambda : {0.0, -1.0, nan, inf}) {
    EXPECT_THAT(Posterior::Validate(4, {.lambda = lambda}),
                StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("lambda")))
        << lambda;
  }
  for (const double half_life : {-1.0, -1e-300, nan, inf}) {
    EXPECT_THAT(Posterior::Validate(4, {.half_life = half_life}),
                StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("half_life")))
        << half_life;
  }
}

}  // namespace
}  // namespace bandit
