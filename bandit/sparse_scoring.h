// Sparse scoring of linear posteriors: when a feature vector has few nonzeros (one-hot hashed
// categoricals, a bias and a few active affinities, as in the Open Bandit Dataset), the posterior
// mean theta^T x and the predictive variance x^T A^-1 x need only the nonzero coordinates:
// nnz and nnz (nnz + 1) / 2 multiply-adds instead of d and d^2 (a GEMV).
//
// The results equal the dense ones up to summation order: every dropped term is an exact zero
// (c * 0 == 0 for finite c), so only rounding differs. The variance reads the upper triangle of
// A^-1 (Posterior keeps it symmetric up to rounding).
//
// ScoreCandidates (bandit/policy.h) and therefore every linear policy choose this path on their
// own when a column has nnz <= dim / 4 (PreferSparse); dense inputs keep the GEMV.
//
// Threading: pure functions; SparseFeatures is a plain value type.
#ifndef BANDIT_SPARSE_SCORING_H_
#define BANDIT_SPARSE_SCORING_H_

#include <cmath>
#include <vector>

#include <Eigen/Core>

#include "bandit/posterior.h"

namespace bandit {

// The nonzeros of one feature vector, in increasing index order.
struct SparseFeatures {
  std::vector<int> index;
  std::vector<double> value;
  int dim = 0;  // length of the dense vector

  int nnz() const { return static_cast<int>(index.size()); }
};

// Whether the sparse kernels beat the dense GEMV for nnz nonzeros out of dim: nnz <= dim / 4
// (the sparse quadratic form does about nnz^2 / 2 scattered loads against d^2 streamed ones).
inline bool PreferSparse(int nnz, int dim) { return 4 * nnz <= dim; }

// Fills *out with the nonzeros of x (reusing its capacity: no allocation once warmed up).
// Stops early and returns false once more than `max_nnz` nonzeros are seen (then *out holds a
// prefix only); returns true otherwise. Pass max_nnz = x.size() to always gather everything.
bool GatherNonzeros(const Eigen::Ref<const Eigen::VectorXd>& x, int max_nnz,
                    SparseFeatures* out);

// theta^T x. REQUIRES: theta.size() == x.dim.
double SparseDot(const Eigen::Ref<const Eigen::VectorXd>& theta, const SparseFeatures& x);

// x^T C x from the upper triangle of the symmetric dim x dim matrix C (clamped to >= 0).
// REQUIRES: C is x.dim x x.dim.
double SparseQuadraticForm(const Eigen::Ref<const Eigen::MatrixXd>& cov, const SparseFeatures& x);

// Predictive mean theta^T x and sd sqrt(x^T A^-1 x) of `posterior` at the sparse x.
inline void SparseMeanSd(const Posterior& posterior, const SparseFeatures& x, double* mean,
                         double* sd) {
  *mean = SparseDot(posterior.theta(), x);
  *sd = std::sqrt(SparseQuadraticForm(posterior.covariance(), x));
}

// Hints the cache lines SparseQuadraticForm(cov, x) and SparseDot(theta, x) will read, so that
// scoring candidate k + 1 can overlap with candidate k (each covariance is its own allocation,
// so the hardware prefetcher cannot guess them).
void PrefetchSparse(const Posterior& posterior, const SparseFeatures& x);

}  // namespace bandit

#endif  // BANDIT_SPARSE_SCORING_H_
