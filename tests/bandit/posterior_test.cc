// Posterior against a reference model: the closed-form ridge solve of the same (weighted,
// discounted) events, computed independently with Eigen's LDLT. Also the wire format (round trip,
// rejection of corrupt input) and option validation.
#include "bandit/posterior.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <numeric>
#include <optional>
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
// g_i = 2^{-(T - t_i) / h} (1 without forgetting), T = `t_ref` if given, else max t_i; solved by
// LDLT.
struct ClosedForm {
  Eigen::MatrixXd a;
  Eigen::VectorXd b;
  Eigen::VectorXd theta;
  Eigen::LDLT<Eigen::MatrixXd> ldlt;
  double weight_sum = 0.0;

  double Variance(const Eigen::VectorXd& x) const { return x.dot(ldlt.solve(x)); }
};

double MaxTime(const std::vector<Event>& events) {
  double t_max = events.empty() ? 0.0 : events[0].t;
  for (const Event& e : events) t_max = std::max(t_max, e.t);
  return t_max;
}

// The documented reference time: floor(T / q) * q with q = h / 64.
double QuantisedTime(double t, double half_life) {
  const double q = half_life / Posterior::kTimeQuantaPerHalfLife;
  return std::floor(t / q) * q;
}

ClosedForm Solve(const std::vector<Event>& events, int d, const PosteriorOptions& opt,
                 std::optional<double> t_ref = std::nullopt) {
  const double t_max = t_ref.value_or(MaxTime(events));
  ClosedForm cf;
  cf.a = opt.ridge_lambda * Eigen::MatrixXd::Identity(d, d);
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
      const double g = opt.forgetting_half_life > 0.0 ? std::exp2(-(t_max - e.t) / opt.forgetting_half_life) : 1.0;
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
  Posterior p(3, {.ridge_lambda = 4.0});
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
    Posterior p(7, {.forgetting_half_life = half_life});
    ApplyAll(p, MakeEvents(500, 7, 30, 100.0));
    Posterior q(7, {.forgetting_half_life = half_life});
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
  const PosteriorOptions opt{.ridge_lambda = 1.0};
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
  const PosteriorOptions opt{.ridge_lambda = 0.5};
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

// Forgetting: the posterior is discounted to the quantised reference time T_ref = floor(T/q) q,
// so it must match the closed form at T_ref (not at T = max t_i). Each event's weight is one exp2
// at entry times the rescale factors applied since (one rounded factor per quantum advance,
// <= 3 eps relative each; at most t_span / q = 1000 / (50 / 64) = 1280 advances), so the
// discounted sums differ from the direct 2^{-(T_ref - t_i)/h} weights by <= ~1280 * 3 eps + the
// exp2 argument rounding (~20 half-lives * eps) ~ 1e-12 relative; events span 20 half-lives, so
// the smallest discounts are ~1e-6 and the condition number of A stays < ~1e3 (d = 8, lambda = 1,
// effective sample ~ h * rate = 150). 1e-8 leaves margin; anchoring at T instead of T_ref would be
// off by up to 2^{1/64} - 1 ~ 1.1% in the weights, the wrong sign of an age would be O(1).
TEST(PosteriorTest, ForgettingMatchesDiscountedClosedFormInAnyOrder) {
  constexpr int kDim = 8;
  const PosteriorOptions opt{.ridge_lambda = 1.0, .forgetting_half_life = 50.0};
  std::vector<Event> events = MakeEvents(3000, kDim, 4, /*t_span=*/1000.0);
  const double t_max = MaxTime(events);
  const double t_ref = QuantisedTime(t_max, opt.forgetting_half_life);
  ASSERT_LE(t_ref, t_max);
  ASSERT_GT(t_ref, t_max - opt.forgetting_half_life / 64);
  // This seed's newest event sits well inside its quantum, so comparing at T_ref is not vacuous:
  // weights anchored at T instead would differ by >= 2^{0.3/64} - 1 ~ 3e-3.
  ASSERT_GT(t_max - t_ref, 0.3 * opt.forgetting_half_life / 64);
  const ClosedForm cf = Solve(events, kDim, opt, t_ref);
  // As of the newest event: the same statistics discounted by 2^{-(T - T_ref)/h}.
  const ClosedForm cf_newest = Solve(events, kDim, opt);
  const double to_newest = std::exp2(-(t_max - t_ref) / opt.forgetting_half_life);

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
    EXPECT_EQ(p->as_of_time(), t_max);
    // T_ref is a function of the newest time alone: exactly equal whatever the order.
    EXPECT_EQ(p->reference_time(), t_ref);
    EXPECT_LE(RelErr(p->theta(), cf.theta), 1e-8);
    // Rescaled to T the statistics are those as of the newest event.
    const Eigen::MatrixXd s_newest =
        cf_newest.a - opt.ridge_lambda * Eigen::MatrixXd::Identity(kDim, kDim);
    EXPECT_LE((to_newest * p->stats_xx() - s_newest).norm() / s_newest.norm(), 1e-8);
    EXPECT_LE(RelErr(to_newest * p->weight_sum(), cf_newest.weight_sum), 1e-8);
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
  Posterior p(1, {.ridge_lambda = 1.0, .forgetting_half_life = 10.0});
  const Eigen::VectorXd x = Eigen::VectorXd::Ones(1);
  p.Update(x, 2.0, 1.0, 5.0);
  p.Update(x, 0.0, 0.0, 15.0);  // zero weight: only advances time by one half-life
  EXPECT_DOUBLE_EQ(p.stats_xx()(0, 0), 0.5);
  EXPECT_DOUBLE_EQ(p.stats_xr()(0), 1.0);
  EXPECT_DOUBLE_EQ(p.weight_sum(), 0.5);
  EXPECT_DOUBLE_EQ(p.as_of_time(), 15.0);
  EXPECT_EQ(p.update_count(), 2);
}

// h = 64 makes the quantum q = 1 exactly. Events inside the current quantum enter grown by
// 2^{(t - T_ref)/h} without moving T_ref; the first event of a later quantum moves T_ref to that
// quantum's start and discounts everything by the step. Expected values are single exp2
// products, so 4-ulp (DOUBLE_EQ) comparisons hold; a wrong anchor (T instead of T_ref) would be
// off by ~1% and an O(d^3) rescale on every newer event would be invisible here but is what the
// reference time must equal: it is checked exactly.
TEST(PosteriorTest, ForgettingReferenceTimeAdvancesOnlyAtQuantumBoundaries) {
  constexpr double kH = 64.0;
  Posterior p(1, {.ridge_lambda = 1.0, .forgetting_half_life = kH});
  const Eigen::VectorXd x = Eigen::VectorXd::Ones(1);
  p.Update(x, 2.0, 1.0, 10.25);
  EXPECT_EQ(p.reference_time(), 10.0);
  EXPECT_EQ(p.as_of_time(), 10.25);
  p.Update(x, 0.0, 1.0, 10.75);
  p.Update(x, 0.0, 1.0, 10.5);  // older than as_of, newer than T_ref: still grown
  EXPECT_EQ(p.reference_time(), 10.0);
  EXPECT_EQ(p.as_of_time(), 10.75);
  double s = std::exp2(0.25 / kH) + std::exp2(0.75 / kH) + std::exp2(0.5 / kH);
  EXPECT_DOUBLE_EQ(p.stats_xx()(0, 0), s);
  EXPECT_DOUBLE_EQ(p.stats_xr()(0), 2.0 * std::exp2(0.25 / kH));
  EXPECT_DOUBLE_EQ(p.weight_sum(), s);
  // Sherman-Morrison path (no refactorisation yet): d = 1, A^-1 = 1 / (1 + S) to a few ulps.
  EXPECT_NEAR(p.covariance()(0, 0), 1.0 / (1.0 + s), 1e-15);
  EXPECT_NEAR(p.theta()(0), 2.0 * std::exp2(0.25 / kH) / (1.0 + s), 1e-15);

  // Exactly at the next boundary: T_ref advances by one quantum.
  p.Update(x, 0.0, 0.0, 11.0);
  EXPECT_EQ(p.reference_time(), 11.0);
  s *= std::exp2(-1.0 / kH);
  EXPECT_DOUBLE_EQ(p.stats_xx()(0, 0), s);
  // Several quanta ahead: T_ref jumps to the start of the event's quantum.
  p.Update(x, 0.0, 1.0, 13.5);
  EXPECT_EQ(p.reference_time(), 13.0);
  EXPECT_EQ(p.as_of_time(), 13.5);
  s = s * std::exp2(-2.0 / kH) + std::exp2(0.5 / kH);
  EXPECT_DOUBLE_EQ(p.stats_xx()(0, 0), s);
  // An old event is discounted by its age relative to T_ref.
  p.Update(x, 0.0, 1.0, 3.0);
  s += std::exp2(-10.0 / kH);
  EXPECT_DOUBLE_EQ(p.stats_xx()(0, 0), s);
  EXPECT_EQ(p.reference_time(), 13.0);
  EXPECT_EQ(p.as_of_time(), 13.5);
  EXPECT_NEAR(p.covariance()(0, 0), 1.0 / (1.0 + s), 1e-15);
}

// Without forgetting the reference time is just the newest time.
TEST(PosteriorTest, ReferenceTimeWithoutForgettingIsNewestTime) {
  Posterior p(1, {});
  const Eigen::VectorXd x = Eigen::VectorXd::Ones(1);
  p.Update(x, 1.0, 1.0, -5.0);
  EXPECT_EQ(p.reference_time(), -5.0);
  p.Update(x, 1.0, 1.0, 7.3);
  p.Update(x, 1.0, 1.0, 2.0);
  EXPECT_EQ(p.as_of_time(), 7.3);
  EXPECT_EQ(p.reference_time(), 7.3);
  EXPECT_EQ(p.stats_xx()(0, 0), 3.0);
}

// Merging two halves sums the same terms in a different grouping: relative error ~ n eps, plus
// (split by time) one merge factor against the product of the ~500 / (30 / 64) ~ 1070 per-quantum
// factors it replaces, ~1070 * 3 eps ~ 7e-13.
TEST(PosteriorTest, MergeOfTwoHalvesEqualsOnePosterior) {
  constexpr int kDim = 6;
  for (const double half_life : {0.0, 30.0}) {
    SCOPED_TRACE(testing::Message() << "half_life = " << half_life);
    const PosteriorOptions opt{.ridge_lambda = 2.0, .forgetting_half_life = half_life};
    const std::vector<Event> events = MakeEvents(2000, kDim, 6, 500.0);
    Posterior all(kDim, opt);
    ApplyAll(all, events);
    // Unequal, interleaved halves (same newest quantum), then halves split by time (the first
    // half's reference time is ~ 8 half-lives behind: Merge must rescale it).
    for (const bool by_time : {false, true}) {
      SCOPED_TRACE(by_time ? "split by time" : "interleaved");
      Posterior first(kDim, opt), second(kDim, opt);
      for (size_t i = 0; i < events.size(); ++i) {
        const Event& e = events[i];
        const bool to_first = by_time ? e.t < 250.0 : i % 3 == 0;
        (to_first ? first : second).Update(e.x, e.r, e.w, e.t);
      }
      if (by_time && half_life > 0.0) {
        ASSERT_LT(first.reference_time(), second.reference_time() - half_life);
      }
      Posterior merged = first;
      merged.Merge(second);
      Posterior merged_other_way = second;
      merged_other_way.Merge(first);
      for (const Posterior* m : {&merged, &merged_other_way}) {
        EXPECT_EQ(m->update_count(), all.update_count());
        EXPECT_DOUBLE_EQ(m->as_of_time(), all.as_of_time());
        EXPECT_EQ(m->reference_time(), all.reference_time());
        EXPECT_LE(RelErr(m->theta(), all.theta()), 1e-10);
        EXPECT_LE((m->covariance() - all.covariance()).norm() / all.covariance().norm(), 1e-10);
        EXPECT_LE((m->stats_xx() - all.stats_xx()).norm() / all.stats_xx().norm(), 1e-10);
        EXPECT_LE(RelErr(m->weight_sum(), all.weight_sum()), 1e-10);
        EXPECT_LE(RelErr(m->reward_sq_sum(), all.reward_sq_sum()), 1e-10);
      }
    }
    // Merging into an empty posterior is a copy of the statistics.
    Posterior empty(kDim, opt);
    empty.Merge(all);
    EXPECT_EQ(empty.stats_xx(), all.stats_xx());
    EXPECT_DOUBLE_EQ(empty.as_of_time(), all.as_of_time());
    EXPECT_EQ(empty.reference_time(), all.reference_time());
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
  EXPECT_EQ(got.options().ridge_lambda, want.options().ridge_lambda);
  EXPECT_EQ(got.options().forgetting_half_life, want.options().forgetting_half_life);
  EXPECT_EQ(got.update_count(), want.update_count());
  EXPECT_EQ(got.as_of_time(), want.as_of_time());
  EXPECT_EQ(got.reference_time(), want.reference_time());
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
       {PosteriorOptions{}, PosteriorOptions{.ridge_lambda = 0.25, .forgetting_half_life = 40.0}}) {
    for (const int d : {1, 3, 16}) {
      const Posterior p = MakeTrained(d, opt, 1000, 10 + d);
      const std::string bytes = p.Encode();
      EXPECT_EQ(bytes.size(), 1 + 4 + 8 * 8 + 8 * (d * (d + 1) / 2 + d));
      EXPECT_EQ(bytes[0], 2);  // version
      absl::StatusOr<Posterior> q = Posterior::Decode(bytes);
      ASSERT_THAT(q, IsOk());
      ExpectSamePosterior(*q, p, 1e-12);
      EXPECT_EQ(q->Encode(), bytes);
    }
  }
  // The prior round-trips too.
  absl::StatusOr<Posterior> prior = Posterior::Decode(Posterior(2, {.ridge_lambda = 3.0}).Encode());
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
  for (const uint8_t version : {0, 3, 255}) {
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
constexpr size_t kRefTimeOffset = 29;
constexpr size_t kCountOffset = 37;
constexpr size_t kWeightSumOffset = 45;
constexpr size_t kStatsOffset = 69;  // S upper triangle, then b

std::string WithF64(std::string bytes, size_t offset, double v) {
  std::memcpy(bytes.data() + offset, &v, 8);
  return bytes;
}

TEST(PosteriorWireTest, DecodeRejectsNonFiniteAndOutOfRangeValues) {
  constexpr int kDim = 3;
  const std::string good = MakeTrained(kDim, {.forgetting_half_life = 5.0}, 30, 22).Encode();
  ASSERT_THAT(Posterior::Decode(good), IsOk());
  const double nan = std::nan("");
  const double inf = HUGE_VAL;
  const size_t b_offset = kStatsOffset + 8 * (kDim * (kDim + 1) / 2);
  std::vector<size_t> f64_offsets = {kLambdaOffset,        kHalfLifeOffset,  kAsOfOffset,
                                     kRefTimeOffset,       kWeightSumOffset, kWeightSumOffset + 8,
                                     kWeightSumOffset + 16};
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
  // Negative sums of non-negative terms.
  EXPECT_THAT(Posterior::Decode(WithF64(good, kWeightSumOffset, -1.0)),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("negative")));
  EXPECT_THAT(Posterior::Decode(WithF64(good, kWeightSumOffset + 16, -1e-300)),
              StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("negative")));
  // ... while a negative reward sum is legitimate.
  EXPECT_THAT(Posterior::Decode(WithF64(good, kWeightSumOffset + 8, -1.0)), IsOk());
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

// A version-1 encoding (the format before the reference time was stored), written field by field.
std::string EncodeVersion1(const PosteriorOptions& opt, double as_of, int64_t count,
                           double weight_sum, double reward_sum, double reward_sq_sum,
                           const Eigen::MatrixXd& s, const Eigen::VectorXd& b) {
  std::string out(1, '\1');
  auto put = [&out](const void* v, size_t n) { out.append(static_cast<const char*>(v), n); };
  const uint32_t dim = static_cast<uint32_t>(b.size());
  put(&dim, 4);
  for (const double v : {opt.ridge_lambda, opt.forgetting_half_life, as_of}) put(&v, 8);
  put(&count, 8);
  for (const double v : {weight_sum, reward_sum, reward_sq_sum}) put(&v, 8);
  for (int i = 0; i < s.rows(); ++i)
    for (int j = i; j < s.cols(); ++j) put(&s(i, j), 8);
  for (int i = 0; i < b.size(); ++i) put(&b(i), 8);
  return out;
}

// Version 1 statistics are discounted to as_of; decoding takes T_ref = as_of, and further updates
// (T_ref moving onto the quantum grid at the next quantum) must give what one posterior that saw
// all events gives. Tolerance as in MergeOfTwoHalvesEqualsOnePosterior: the same discount
// reached through a different product of rounded factors, ~1e-12 relative.
TEST(PosteriorWireTest, DecodesVersion1AndContinuesFromAsOf) {
  constexpr int kDim = 4;
  const PosteriorOptions opt{.ridge_lambda = 0.5, .forgetting_half_life = 40.0};
  const std::vector<Event> early = MakeEvents(500, kDim, 26, 100.0);
  std::vector<Event> late = MakeEvents(500, kDim, 27, 100.0);
  for (Event& e : late) e.t += 90.0;  // overlaps the end of `early`, then runs past it
  Posterior p(kDim, opt);
  ApplyAll(p, early);
  // What the version-1 code stored: the statistics as of the newest event.
  const double g = std::exp2(-(p.as_of_time() - p.reference_time()) / opt.forgetting_half_life);
  const std::string v1 =
      EncodeVersion1(opt, p.as_of_time(), p.update_count(), g * p.weight_sum(), g * p.reward_sum(),
                     g * p.reward_sq_sum(), g * p.stats_xx(), g * p.stats_xr());
  absl::StatusOr<Posterior> q = Posterior::Decode(v1);
  ASSERT_THAT(q, IsOk());
  EXPECT_EQ(q->as_of_time(), p.as_of_time());
  EXPECT_EQ(q->reference_time(), p.as_of_time());
  EXPECT_EQ(q->update_count(), p.update_count());
  EXPECT_EQ(q->stats_xx(), g * p.stats_xx());
  EXPECT_EQ(q->weight_sum(), g * p.weight_sum());
  // Re-encoded as version 2, which round-trips.
  const std::string v2 = q->Encode();
  EXPECT_EQ(v2[0], 2);
  EXPECT_EQ(v2.size(), v1.size() + 8);
  absl::StatusOr<Posterior> q2 = Posterior::Decode(v2);
  ASSERT_THAT(q2, IsOk());
  ExpectSamePosterior(*q2, *q, 1e-12);

  Posterior all(kDim, opt);
  ApplyAll(all, early);
  ApplyAll(all, late);
  ApplyAll(*q, late);
  EXPECT_EQ(q->reference_time(), all.reference_time());
  EXPECT_EQ(q->as_of_time(), all.as_of_time());
  EXPECT_LE((q->stats_xx() - all.stats_xx()).norm() / all.stats_xx().norm(), 1e-10);
  EXPECT_LE(RelErr(q->stats_xr(), all.stats_xr()), 1e-10);
  EXPECT_LE(RelErr(q->theta(), all.theta()), 1e-10);
  EXPECT_LE(RelErr(q->weight_sum(), all.weight_sum()), 1e-10);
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
  const std::string good = MakeTrained(4, {.forgetting_half_life = 8.0}, 200, 25).Encode();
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
  EXPECT_THAT(Posterior::Validate(128, {.ridge_lambda = 1e-6, .forgetting_half_life = 3600.0}), IsOk());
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
    EXPECT_THAT(Posterior::Validate(4, {.ridge_lambda = lambda}),
                StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("lambda")))
        << lambda;
  }
  for (const double half_life : {-1.0, -1e-300, nan, inf}) {
    EXPECT_THAT(Posterior::Validate(4, {.forgetting_half_life = half_life}),
                StatusIs(absl::StatusCode::kInvalidArgument, HasSubstr("half_life")))
        << half_life;
  }
}

// Learning at decision time with an imputed reward, then correcting it, must leave exactly the
// statistics of learning the true reward once, also with forgetting and out-of-order times.
TEST(PosteriorCorrectTest, ImputeThenCorrectEqualsLearningTheTrueRewardOnce) {
  for (double half_life : {0.0, 50.0}) {
    SCOPED_TRACE(half_life);
    const PosteriorOptions o{.ridge_lambda = 0.5, .forgetting_half_life = half_life};
    const int d = 6;
    struct Obs {
      Eigen::VectorXd x;
      double r0, r, t;
    };
    Rng rng(11, "correct");
    std::vector<Obs> stream;
    for (int i = 0; i < 3000; ++i) {
      Obs ob{Eigen::VectorXd(d), 0.1 * (i % 3), rng.Uniform() < 0.3 ? 1.0 : 0.0, i * 0.1};
      for (int j = 0; j < d; ++j) ob.x(j) = rng.Normal();
      stream.push_back(std::move(ob));
    }
    Posterior imputed(d, o), direct(d, o);
    std::vector<const Obs*> pending;
    for (const Obs& ob : stream) {
      imputed.Update(ob.x, ob.r0, 1.0, ob.t);
      pending.push_back(&ob);
      // Corrections arrive late and out of order: correct a random pending one now and then.
      while (!pending.empty() && rng.Uniform() < 0.6) {
        const size_t k = static_cast<size_t>(rng.Below(pending.size()));
        imputed.Correct(pending[k]->x, pending[k]->r0, pending[k]->r, 1.0, pending[k]->t);
        pending[k] = pending.back();
        pending.pop_back();
      }
    }
    for (const Obs* ob : pending) imputed.Correct(ob->x, ob->r0, ob->r, 1.0, ob->t);
    for (const Obs& ob : stream) direct.Update(ob.x, ob.r, 1.0, ob.t);
    EXPECT_LE((imputed.stats_xx() - direct.stats_xx()).norm(), 1e-9 * direct.stats_xx().norm());
    EXPECT_LE((imputed.theta() - direct.theta()).norm(), 1e-9 * direct.theta().norm());
    EXPECT_NEAR(imputed.reward_sum(), direct.reward_sum(), 1e-9 * direct.reward_sum());
    EXPECT_NEAR(imputed.reward_sq_sum(), direct.reward_sq_sum(), 1e-9 * direct.reward_sq_sum());
    EXPECT_EQ(imputed.update_count(), direct.update_count());
  }
}

}  // namespace
}  // namespace bandit
