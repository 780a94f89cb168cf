#include "bandit/sparse_scoring.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <vector>

#include <Eigen/Dense>

#include "bandit/policy.h"
#include "bandit/posterior.h"
#include "bandit/random.h"

namespace bandit {
namespace {

constexpr int kDim = 59;
constexpr double kEps = std::numeric_limits<double>::epsilon();

// OBD-shaped: bias, one of 6 buckets in each of 4 blocks, ~5% of 34 affinities on.
Eigen::VectorXd SparseContext(Rng& rng) {
  Eigen::VectorXd x = Eigen::VectorXd::Zero(kDim);
  x[0] = 1.0;
  for (int j = 0; j < 4; ++j) x[1 + 6 * j + rng.Below(6)] = rng.Uniform() < 0.5 ? 1.0 : -1.0;
  for (int j = 25; j < kDim; ++j) {
    if (rng.Uniform() < 0.05) x[j] = 0.5 + rng.Uniform();
  }
  return x;
}

// A worst-case bound on the rounding error of either summation order of sum_ij x_i C_ij x_j
// with n terms: gamma_n * sum |x_i C_ij x_j| (Higham, Accuracy and Stability, eq. 3.5), n = d^2
// for the dense GEMV + dot; both paths err, so twice that.
double QuadFormTolerance(const Eigen::MatrixXd& c, const Eigen::VectorXd& x) {
  const double n = static_cast<double>(x.size()) * x.size();
  const double gamma = n * kEps / (1.0 - n * kEps);
  return 2.0 * gamma * (x.cwiseAbs().transpose() * c.cwiseAbs() * x.cwiseAbs()).value();
}

TEST(SparseScoringTest, GatherKeepsNonzerosInOrderAndStopsAtTheCap) {
  Eigen::VectorXd x = Eigen::VectorXd::Zero(10);
  x[2] = 3.0;
  x[7] = -1.5;
  x[9] = 0.25;
  SparseFeatures nz;
  ASSERT_TRUE(GatherNonzeros(x, 10, &nz));
  EXPECT_EQ(nz.dim, 10);
  EXPECT_EQ(nz.index, (std::vector<int>{2, 7, 9}));
  EXPECT_EQ(nz.value, (std::vector<double>{3.0, -1.5, 0.25}));
  EXPECT_TRUE(GatherNonzeros(x, 3, &nz));
  EXPECT_FALSE(GatherNonzeros(x, 2, &nz));
}

TEST(SparseScoringTest, MeanAndVarianceMatchTheDenseFormsOnALearnedPosterior) {
  Rng rng(7);
  Posterior p(kDim, PosteriorOptions{});
  for (int i = 0; i < 500; ++i) p.Update(SparseContext(rng), rng.Uniform() < 0.3 ? 1.0 : 0.0);
  SparseFeatures nz;
  for (int trial = 0; trial < 200; ++trial) {
    const Eigen::VectorXd x = SparseContext(rng);
    ASSERT_TRUE(GatherNonzeros(x, kDim, &nz));
    const double dense_var = x.dot(p.covariance() * x);
    EXPECT_NEAR(SparseQuadraticForm(p.covariance(), nz), dense_var,
                QuadFormTolerance(p.covariance(), x));
    // Dot product of d terms: gamma_d sum |theta_i x_i|, twice for two orders.
    const double dot_tol = 2.0 * kDim * kEps * p.theta().cwiseAbs().dot(x.cwiseAbs());
    EXPECT_NEAR(SparseDot(p.theta(), nz), p.theta().dot(x), dot_tol + 1e-300);
  }
}

// The sparse path of Posterior::Update against a direct solve of A = lambda I + sum x x^T.
TEST(SparseScoringTest, SparseUpdatesGiveTheDirectSolvePosterior) {
  Rng rng(3);
  PosteriorOptions options;
  options.ridge_lambda = 2.0;
  Posterior p(kDim, options);
  Eigen::MatrixXd s = Eigen::MatrixXd::Zero(kDim, kDim);
  Eigen::VectorXd b = Eigen::VectorXd::Zero(kDim);
  for (int i = 0; i < 300; ++i) {  // crosses a refactorisation (every 256 updates)
    const Eigen::VectorXd x = SparseContext(rng);
    const double r = rng.Uniform();
    p.Update(x, r);
    s += x * x.transpose();
    b += r * x;
  }
  const Eigen::MatrixXd cov =
      (s + options.ridge_lambda * Eigen::MatrixXd::Identity(kDim, kDim)).inverse();
  // S and b: sums of 300 terms with |x_i x_j| <= 1.5^2 (|r x_i| <= 1.5), the same terms in the
  // same order (dropped terms are exact zeros) up to FMA contraction: 2 gamma_300 * 300 * 2.25.
  const double sum_tol = 2.0 * 300 * kEps * 300 * 2.25;
  EXPECT_LT((p.stats_xx() - s).cwiseAbs().maxCoeff(), sum_tol);
  EXPECT_LT((p.stats_xr() - b).cwiseAbs().maxCoeff(), sum_tol);
  // A^-1 after 44 Sherman-Morrison steps: cond(A) * steps * d * eps-sized drift; A's condition
  // number here is below 1e3 (lambda = 2, ~300 unit-scale rows), so 1e-9 absolute is generous.
  EXPECT_LT((p.covariance() - cov).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_LT((p.theta() - cov * b).cwiseAbs().maxCoeff(), 1e-9);
}

// ScoreCandidates picks the sparse path for a sparse shared column and per-candidate columns
// (arm features) alike; both agree with the dense formulas.
TEST(SparseScoringTest, ScoreCandidatesAgreesWithDenseFormulas) {
  Rng rng(11);
  constexpr int kArms = 5;
  std::vector<Posterior> posts(kArms, Posterior(kDim, PosteriorOptions{}));
  for (int i = 0; i < 400; ++i) posts[rng.Below(kArms)].Update(SparseContext(rng), rng.Uniform());
  std::vector<const Posterior*> ptrs;
  for (const Posterior& p : posts) ptrs.push_back(&p);
  Eigen::MatrixXd shared(kDim, 1);
  shared.col(0) = SparseContext(rng);
  Eigen::MatrixXd per_arm(kDim, kArms);
  for (int k = 0; k < kArms; ++k) per_arm.col(k) = SparseContext(rng);
  for (const Eigen::MatrixXd* features : {&shared, &per_arm}) {
    std::vector<double> means, sds;
    ScoreCandidates(Candidates{*features, ptrs, 0}, &means, &sds);
    for (int k = 0; k < kArms; ++k) {
      const Eigen::VectorXd x = features->col(features->cols() == 1 ? 0 : k);
      const double var = x.dot(posts[k].covariance() * x);
      // Dot product of d terms, either order: 2 gamma_d sum |theta_i x_i|.
      EXPECT_NEAR(means[k], posts[k].theta().dot(x),
                  2.0 * kDim * kEps * posts[k].theta().cwiseAbs().dot(x.cwiseAbs()) + 1e-300);
      // sd = sqrt(var): |d sqrt| <= dvar / (2 sqrt(var)).
      EXPECT_NEAR(sds[k], std::sqrt(var),
                  QuadFormTolerance(posts[k].covariance(), x) / (2.0 * std::sqrt(var)));
    }
  }
}

}  // namespace
}  // namespace bandit
