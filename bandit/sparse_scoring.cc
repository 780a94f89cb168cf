#include "bandit/sparse_scoring.h"

namespace bandit {

bool GatherNonzeros(const Eigen::Ref<const Eigen::VectorXd>& x, int max_nnz,
                    SparseFeatures* out) {
  const int d = static_cast<int>(x.size());
  out->dim = d;
  out->index.clear();
  out->value.clear();
  int seen = 0;
  for (int i = 0; i < d; ++i) {
    const double v = x[i];
    if (v == 0.0) continue;
    if (++seen > max_nnz) return false;
    out->index.push_back(i);
    out->value.push_back(v);
  }
  return true;
}

double SparseDot(const Eigen::Ref<const Eigen::VectorXd>& theta, const SparseFeatures& x) {
  const double* t = theta.data();
  const int* idx = x.index.data();
  const double* val = x.value.data();
  double s = 0.0;
  for (int a = 0, n = x.nnz(); a < n; ++a) s += t[idx[a]] * val[a];
  return s;
}

double SparseQuadraticForm(const Eigen::Ref<const Eigen::MatrixXd>& cov, const SparseFeatures& x) {
  // x^T C x = sum_a x_a (C_aa x_a + 2 sum_{b < a} C_ba x_b), reading column idx[a] of the
  // column-major C at rows idx[b] <= idx[a]: the upper triangle.
  const double* c = cov.data();
  const Eigen::Index ld = cov.outerStride();
  const int* idx = x.index.data();
  const double* val = x.value.data();
  double total = 0.0;
  for (int a = 0, n = x.nnz(); a < n; ++a) {
    const double* col = c + idx[a] * ld;
    double off = 0.0;
    for (int b = 0; b < a; ++b) off += col[idx[b]] * val[b];
    total += val[a] * (col[idx[a]] * val[a] + 2.0 * off);
  }
  return total > 0.0 ? total : 0.0;
}

void PrefetchSparse(const Posterior& posterior, const SparseFeatures& x) {
  const double* c = posterior.covariance().data();
  const Eigen::Index ld = posterior.covariance().rows();
  const double* t = posterior.theta().data();
  const int n = x.nnz();
  for (int a = 0; a < n; ++a) {
    const double* col = c + x.index[a] * ld;
    __builtin_prefetch(t + x.index[a]);
    // Rows idx[0..a] of the column; consecutive indices often share a 64-byte line, but a
    // redundant prefetch is nearly free.
    for (int b = 0; b <= a; ++b) __builtin_prefetch(col + x.index[b]);
  }
}

}  // namespace bandit
