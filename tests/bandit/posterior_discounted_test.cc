// Posterior::DiscountedTo: scoring an arm "as of now" without an observation.
#include <cmath>
#include <vector>

#include <gtest/gtest.h>

#include "bandit/posterior.h"
#include "bandit/random.h"

namespace bandit {
namespace {

struct Event {
  Eigen::VectorXd x;
  double r = 0.0;
  double time = 0.0;
};

std::vector<Event> RandomEvents(int dim, int count, double t_max, uint64_t seed) {
  Rng rng(seed);
  std::vector<Event> events(count);
  for (Event& e : events) {
    e.x.resize(dim);
    for (int i = 0; i < dim; ++i) e.x(i) = rng.Normal();
    e.r = rng.Normal();
    e.time = t_max * rng.Uniform();
  }
  return events;
}

PosteriorOptions Forgetting(double half_life) {
  PosteriorOptions o;
  o.ridge_lambda = 0.5;
  o.forgetting_half_life = half_life;
  return o;
}

// A zero-weight Update adds exact zeros to S, b and the counters after the same rescale, so the
// two must agree bit for bit (the zero-weight update only bumps update_count).
TEST(PosteriorDiscountedToTest, EqualsAZeroWeightUpdateBitForBit) {
  const int dim = 6;
  Posterior p(dim, Forgetting(100.0));
  for (const Event& e : RandomEvents(dim, 300, 500.0, 1)) p.Update(e.x, e.r, 1.0, e.time);
  for (double t : {510.0, 650.0, 1234.5}) {
    const Posterior aged = p.DiscountedTo(t);
    Posterior updated = p;
    updated.Update(Eigen::VectorXd::Ones(dim), 0.37, 0.0, t);
    EXPECT_EQ(aged.stats_xx(), updated.stats_xx());
    EXPECT_EQ(aged.stats_xr(), updated.stats_xr());
    EXPECT_EQ(aged.covariance(), updated.covariance());
    EXPECT_EQ(aged.theta(), updated.theta());
    EXPECT_EQ(aged.weight_sum(), updated.weight_sum());
    EXPECT_EQ(aged.reward_sum(), updated.reward_sum());
    EXPECT_EQ(aged.reward_sq_sum(), updated.reward_sq_sum());
    EXPECT_EQ(aged.reference_time(), updated.reference_time());
    EXPECT_EQ(aged.as_of_time(), updated.as_of_time());
    EXPECT_EQ(aged.update_count(), p.update_count());
    EXPECT_EQ(updated.update_count(), p.update_count() + 1);
  }
}

TEST(PosteriorDiscountedToTest, AgesByTheWholeQuantaElapsed) {
  const double h = 64.0;  // quantum 1
  Posterior p(3, Forgetting(h));
  p.Update(Eigen::Vector3d(1, 0, 0), 2.0, 1.0, 10.0);
  const Posterior aged = p.DiscountedTo(10.0 + h + 0.5);  // quantum start 74 = 10 + h
  EXPECT_DOUBLE_EQ(aged.reference_time(), 74.0);
  EXPECT_NEAR(aged.weight_sum(), 0.5, 1e-15);
  EXPECT_NEAR(aged.stats_xx()(0, 0), 0.5, 1e-15);
  EXPECT_NEAR(aged.stats_xr()(0), 1.0, 1e-15);
  // theta = b / (lambda + S) and the variance grows as the data fades.
  EXPECT_NEAR(aged.theta()(0), 1.0 / (0.5 + 0.5), 1e-12);
  EXPECT_GT(aged.Variance(Eigen::Vector3d(1, 0, 0)), p.Variance(Eigen::Vector3d(1, 0, 0)));
}

TEST(PosteriorDiscountedToTest, IsIdentityWithoutForgettingOrWithinTheQuantum) {
  const int dim = 4;
  Posterior plain(dim, PosteriorOptions{});
  Posterior forgetting(dim, Forgetting(640.0));  // quantum 10
  for (const Event& e : RandomEvents(dim, 50, 95.0, 2)) {
    plain.Update(e.x, e.r, 1.0, e.time);
    forgetting.Update(e.x, e.r, 1.0, e.time);
  }
  const Posterior a = plain.DiscountedTo(1e6);
  EXPECT_EQ(a.stats_xx(), plain.stats_xx());
  EXPECT_EQ(a.theta(), plain.theta());
  EXPECT_EQ(a.as_of_time(), plain.as_of_time());
  ASSERT_EQ(forgetting.reference_time(), 90.0);
  for (double t : {0.0, 90.0, 99.9}) {
    const Posterior b = forgetting.DiscountedTo(t);
    EXPECT_EQ(b.stats_xx(), forgetting.stats_xx());
    EXPECT_EQ(b.theta(), forgetting.theta());
    EXPECT_EQ(b.reference_time(), forgetting.reference_time());
  }
  // A prior has nothing to age.
  const Posterior prior(dim, Forgetting(640.0));
  EXPECT_EQ(prior.DiscountedTo(1e5).reference_time(), prior.reference_time());
}

TEST(PosteriorDiscountedToTest, IsOrderIndependent) {
  const int dim = 5;
  std::vector<Event> events = RandomEvents(dim, 400, 1000.0, 3);
  Posterior forward(dim, Forgetting(200.0)), backward(dim, Forgetting(200.0));
  for (const Event& e : events) forward.Update(e.x, e.r, 1.0, e.time);
  for (auto it = events.rbegin(); it != events.rend(); ++it) backward.Update(it->x, it->r, 1.0, it->time);
  const Posterior f = forward.DiscountedTo(1500.0), b = backward.DiscountedTo(1500.0);
  EXPECT_EQ(f.reference_time(), b.reference_time());
  EXPECT_LT((f.stats_xx() - b.stats_xx()).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_LT((f.theta() - b.theta()).cwiseAbs().maxCoeff(), 1e-9);
}

// Scoring with the aged copy and then learning at that time is the same as learning directly.
TEST(PosteriorDiscountedToTest, ThenUpdateEqualsUpdate) {
  const int dim = 4;
  Posterior p(dim, Forgetting(100.0));
  for (const Event& e : RandomEvents(dim, 100, 300.0, 4)) p.Update(e.x, e.r, 1.0, e.time);
  const Eigen::Vector4d x(0.3, -1.0, 0.5, 2.0);
  Posterior direct = p;
  direct.Update(x, 1.5, 1.0, 420.0);
  Posterior via = p.DiscountedTo(420.0);
  via.Update(x, 1.5, 1.0, 420.0);
  EXPECT_LT((direct.stats_xx() - via.stats_xx()).cwiseAbs().maxCoeff(), 1e-12);
  EXPECT_LT((direct.theta() - via.theta()).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_EQ(direct.reference_time(), via.reference_time());
}

}  // namespace
}  // namespace bandit
