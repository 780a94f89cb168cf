#include "bandit/posterior.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <new>
#include <utility>

#include <Eigen/Cholesky>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "bandit/sparse_scoring.h"
#include "bandit/wire.h"

namespace bandit {
namespace {

// Encoding, all integers and doubles little-endian fixed width:
//   u8  version (= 2)
//   u32 dim
//   f64 lambda, f64 half_life, f64 as_of
//   f64 ref_time                  (version >= 2; version 1 means ref_time = as_of)
//   i64 update_count
//   f64 weight_sum, f64 reward_sum, f64 reward_sq_sum
//   f64 S[i][j] for 0 <= i <= j < dim (upper triangle, row by row)
//   f64 b[i] for 0 <= i < dim
constexpr uint8_t kVersion = 2;
constexpr uint8_t kOldestVersion = 1;
constexpr uint32_t kMaxDim = 1 << 14;

// update_count is decoded from stored or imported bytes, so it can start anywhere in
// [0, INT64_MAX]; counting saturates rather than overflow (undefined behaviour).
int64_t AddCount(int64_t a, int64_t b) {
  int64_t sum;
  return __builtin_add_overflow(a, b, &sum) ? INT64_MAX : sum;
}

}  // namespace

std::unique_ptr<double[]> Posterior::AllocateBlock(int d) {
  // Plain new (16-byte aligned, as Eigen's own heap blocks): an over-aligned allocation of a
  // size that is freed and requested again and again (the arm cache's churn) cannot reuse the
  // freed chunk in glibc (memalign asks for size + alignment), which grew the RSS of a 30,000-arm
  // cache by ~130 MB in bench/scale_bench.
  return std::unique_ptr<double[]>(new double[BlockDoubles(d)]);
}

Posterior::Posterior(int dim, const PosteriorOptions& options, NoInit)
    : options_(options), dim_(dim), block_(AllocateBlock(dim)) {}

Posterior::Posterior(int dim, const PosteriorOptions& options)
    : Posterior(dim, options, NoInit{}) {
  std::fill_n(block_.get(), BlockDoubles(dim), 0.0);
  cov_mut().diagonal().setConstant(1.0 / options.ridge_lambda);
}

// The copy and move constructors are the assignments on an empty posterior, so the list of
// members is written once (CopyScalarsFrom).
Posterior::Posterior(const Posterior& other) { *this = other; }

Posterior::Posterior(Posterior&& other) noexcept { *this = std::move(other); }

void Posterior::CopyScalarsFrom(const Posterior& other) {
  options_ = other.options_;
  weight_sum_ = other.weight_sum_;
  reward_sum_ = other.reward_sum_;
  reward_sq_sum_ = other.reward_sq_sum_;
  update_count_ = other.update_count_;
  as_of_ = other.as_of_;
  ref_time_ = other.ref_time_;
  steps_since_refactor_ = other.steps_since_refactor_;
}

Posterior& Posterior::operator=(const Posterior& other) {
  if (this == &other) return *this;
  if (!block_ || dim_ != other.dim_) block_ = other.block_ ? AllocateBlock(other.dim_) : nullptr;
  if (block_) {
    std::memcpy(block_.get(), other.block_.get(), BlockDoubles(other.dim_) * sizeof(double));
  }
  dim_ = other.dim_;
  CopyScalarsFrom(other);
  return *this;
}

Posterior& Posterior::operator=(Posterior&& other) noexcept {
  if (this == &other) return *this;
  dim_ = std::exchange(other.dim_, 0);
  block_ = std::move(other.block_);
  CopyScalarsFrom(other);
  return *this;
}

absl::Status Posterior::Validate(int dim, const PosteriorOptions& options) {
  if (dim < 1 || dim > static_cast<int>(kMaxDim)) {
    return absl::InvalidArgumentError(absl::StrCat("dim must be in [1, ", kMaxDim, "], got ", dim));
  }
  if (!(options.ridge_lambda > 0.0) || !std::isfinite(options.ridge_lambda)) {
    return absl::InvalidArgumentError(
        absl::StrCat("lambda must be finite and > 0, got ", options.ridge_lambda));
  }
  if (!(options.forgetting_half_life >= 0.0) || !std::isfinite(options.forgetting_half_life)) {
    return absl::InvalidArgumentError(
        absl::StrCat("half_life must be finite and >= 0, got ", options.forgetting_half_life));
  }
  return absl::OkStatus();
}

void Posterior::Rescale(double factor) {
  s_packed() *= factor;
  b_mut() *= factor;
  weight_sum_ *= factor;
  reward_sum_ *= factor;
  reward_sq_sum_ *= factor;
}

double Posterior::QuantiseTime(double t) const {
  // Monotone in t (each rounded operation is), so the maximum over events of QuantiseTime(t_i),
  // which is what ref_time_ ends up as, equals QuantiseTime(max t_i) whatever the order.
  const double q = options_.forgetting_half_life / kTimeQuantaPerHalfLife;
  const double quantised = std::floor(t / q) * q;
  return std::isfinite(quantised) ? quantised : t;
}

double Posterior::AgeToTime(double time, bool* rescaled) {
  *rescaled = false;
  if (options_.forgetting_half_life > 0.0) {
    const double quantised = QuantiseTime(time);
    if (update_count_ == 0) {
      as_of_ = time;
      ref_time_ = quantised;
    } else {
      if (quantised > ref_time_) {
        // A new quantum: age the existing statistics to its start.
        Rescale(std::exp2(-(quantised - ref_time_) / options_.forgetting_half_life));
        ref_time_ = quantised;
        *rescaled = true;
      }
      as_of_ = std::max(as_of_, time);
    }
    // Discount by the observation's age relative to T_ref; an observation in the current quantum
    // (time > T_ref) grows by less than 2^{1/64}, which saves the O(d^3) rescale.
    if (time != ref_time_) return std::exp2(-(ref_time_ - time) / options_.forgetting_half_life);
    return 1.0;
  }
  if (time > as_of_ || update_count_ == 0) {
    as_of_ = time;
    ref_time_ = time;
  }
  return 1.0;
}

void Posterior::Update(const Eigen::Ref<const Eigen::VectorXd>& x, double r, double w,
                       double time) {
  bool rescaled = false;
  w *= AgeToTime(time, &rescaled);

  // A sparse x (at most dim / 4 nonzeros, e.g. one-hot features) touches only its nonzero
  // rows and columns of S, and A^-1 x is a combination of nonzero columns; dropped terms are
  // exact zeros, so the result is the dense one up to summation order.
  thread_local SparseFeatures nz;
  // A^-1 x during the update, grown once to the largest dimension seen (no allocation).
  thread_local Eigen::VectorXd scratch_buffer;
  const int d = dim();
  if (scratch_buffer.size() < d) scratch_buffer.resize(d);
  auto scratch = scratch_buffer.head(d);
  const bool sparse = GatherNonzeros(x, d / 4, &nz);
  const double sqrt_w = std::sqrt(w);
  double* s = s_ptr();
  double* b = b_ptr();
  // S += u u^T with u = sqrt(w) x, on the packed upper triangle (S is symmetric by
  // construction, and the stored upper triangle is what Encode writes).
  if (sparse) {
    // GatherNonzeros lists indices in increasing order, so index[c] <= index[a] for c <= a.
    for (int a = 0; a < nz.nnz(); ++a) {
      const double ua = sqrt_w * nz.value[a];
      double* col = s + Packed(0, nz.index[a]);
      for (int c = 0; c <= a; ++c) col[nz.index[c]] += (sqrt_w * nz.value[c]) * ua;
      b[nz.index[a]] += (w * r) * nz.value[a];
    }
  } else {
    scratch.noalias() = sqrt_w * x;
    for (int j = 0; j < d; ++j) {
      Eigen::Map<Eigen::VectorXd>(s + Packed(0, j), j + 1).noalias() +=
          scratch(j) * scratch.head(j + 1);
    }
    b_mut().noalias() += (w * r) * x;
  }
  weight_sum_ += w;
  reward_sum_ += w * r;
  reward_sq_sum_ += w * r * r;
  update_count_ = AddCount(update_count_, 1);

  if (rescaled || ++steps_since_refactor_ >= kRefactorInterval) {
    Refactor();
    return;
  }
  // Sherman-Morrison: (A + w x x^T)^-1 = A^-1 - w (A^-1 x)(A^-1 x)^T / (1 + w x^T A^-1 x).
  auto cov = cov_mut();
  double x_cov_x;
  if (sparse) {
    scratch.setZero();
    for (int a = 0; a < nz.nnz(); ++a) scratch.noalias() += nz.value[a] * cov.col(nz.index[a]);
    x_cov_x = SparseDot(scratch, nz);
  } else {
    scratch.noalias() = cov * x;
    x_cov_x = x.dot(scratch);
  }
  const double denom = 1.0 + w * x_cov_x;
  cov.noalias() -= (w / denom) * scratch * scratch.transpose();
  UpdateTheta();
}

void Posterior::UpdateTheta() { theta_mut().noalias() = covariance() * stats_xr(); }

void Posterior::Correct(const Eigen::Ref<const Eigen::VectorXd>& x, double r_old, double r_new,
                        double w, double time) {
  // Same weight as the Update at `time` carries now: its discount to the current T_ref.
  bool rescaled = false;
  const double wg = w * (update_count_ == 0 ? 1.0 : AgeToTime(time, &rescaled));
  const double delta = r_new - r_old;
  b_mut().noalias() += (wg * delta) * x;
  reward_sum_ += wg * delta;
  reward_sq_sum_ += wg * (r_new * r_new - r_old * r_old);
  if (rescaled) {
    Refactor();
    return;
  }
  UpdateTheta();
}

Posterior Posterior::DiscountedTo(double time) const {
  Posterior aged = *this;
  if (options_.forgetting_half_life <= 0.0 || update_count_ == 0) return aged;
  const double quantised = QuantiseTime(time);
  if (!(quantised > ref_time_)) return aged;
  // The same arithmetic as AgeToTime, so the copy equals what Update at `time` would start from.
  aged.Rescale(std::exp2(-(quantised - ref_time_) / options_.forgetting_half_life));
  aged.ref_time_ = quantised;
  aged.as_of_ = std::max(as_of_, time);
  aged.Refactor();
  return aged;
}

void Posterior::Merge(const Posterior& other) {
  if (options_.forgetting_half_life > 0.0 && other.update_count_ > 0) {
    if (update_count_ == 0) {
      as_of_ = other.as_of_;
      ref_time_ = other.ref_time_;
    } else {
      if (other.ref_time_ > ref_time_) {
        Rescale(std::exp2(-(other.ref_time_ - ref_time_) / options_.forgetting_half_life));
        ref_time_ = other.ref_time_;
      }
      as_of_ = std::max(as_of_, other.as_of_);
    }
    // Exactly 1 when both are discounted to the same quantum, the common case.
    const double g = std::exp2(-(ref_time_ - other.ref_time_) / options_.forgetting_half_life);
    s_packed() += g * other.s_packed();
    b_mut() += g * other.stats_xr();
    weight_sum_ += g * other.weight_sum_;
    reward_sum_ += g * other.reward_sum_;
    reward_sq_sum_ += g * other.reward_sq_sum_;
  } else {
    if (other.update_count_ > 0) {
      as_of_ = update_count_ == 0 ? other.as_of_ : std::max(as_of_, other.as_of_);
      ref_time_ = as_of_;  // half_life == 0 in this branch
    }
    s_packed() += other.s_packed();
    b_mut() += other.stats_xr();
    weight_sum_ += other.weight_sum_;
    reward_sum_ += other.reward_sum_;
    reward_sq_sum_ += other.reward_sq_sum_;
  }
  update_count_ = AddCount(update_count_, other.update_count_);
  Refactor();
}

bool Posterior::Refactor() {
  const int d = dim();
  // The factor lives in a per-thread workspace, grown to the largest dimension seen and factored
  // in place, so that steady-state Update (which refactors every kRefactorInterval calls) and
  // Decode do not allocate beyond the posterior's own block.
  thread_local Eigen::MatrixXd work;
  if (work.rows() < d) work.resize(d, d);
  Eigen::Ref<Eigen::MatrixXd> a = work.topLeftCorner(d, d);
  // The factorisation reads the lower triangle: A(j, i) = lambda [i == j] + S(i, j), i <= j.
  const double* s = s_ptr();
  for (int j = 0; j < d; ++j) {
    for (int i = 0; i <= j; ++i) a(j, i) = s[Packed(i, j)];
    a(j, j) += options_.ridge_lambda;
  }
  Eigen::LLT<Eigen::Ref<Eigen::MatrixXd>, Eigen::Lower> llt(a);
  if (llt.info() != Eigen::Success) return false;
  auto cov = cov_mut();
  cov.setIdentity();
  llt.solveInPlace(cov);
  // Symmetrise: the solve leaves rounding asymmetry that Sherman-Morrison would amplify.
  for (int j = 0; j < d; ++j) {
    for (int i = 0; i < j; ++i) {
      const double v = 0.5 * (cov(i, j) + cov(j, i));
      cov(i, j) = v;
      cov(j, i) = v;
    }
  }
  auto theta = theta_mut();
  theta = stats_xr();
  llt.solveInPlace(theta);
  steps_since_refactor_ = 0;
  return true;
}

Eigen::MatrixXd Posterior::stats_xx() const {
  const int d = dim();
  Eigen::MatrixXd m(d, d);
  const double* s = s_ptr();
  for (int j = 0; j < d; ++j) {
    for (int i = 0; i <= j; ++i) {
      m(i, j) = s[Packed(i, j)];
      m(j, i) = m(i, j);
    }
  }
  return m;
}

double Posterior::stats_xx(int i, int j) const {
  return i <= j ? s_ptr()[Packed(i, j)] : s_ptr()[Packed(j, i)];
}

bool Posterior::AllFinite() const {
  return std::isfinite(weight_sum_) && std::isfinite(reward_sum_) &&
         std::isfinite(reward_sq_sum_) &&
         Eigen::Map<const Eigen::VectorXd>(block_.get(), BlockDoubles(dim_)).allFinite();
}

Eigen::MatrixXd Posterior::Precision() const {
  Eigen::MatrixXd a = stats_xx();
  a.diagonal().array() += options_.ridge_lambda;
  return a;
}

double Posterior::Variance(const Eigen::Ref<const Eigen::VectorXd>& x) const {
  const double v = x.dot(covariance() * x);
  return v > 0.0 ? v : 0.0;
}

double Posterior::StdDev(const Eigen::Ref<const Eigen::VectorXd>& x) const {
  return std::sqrt(Variance(x));
}

double Posterior::ResidualVariance(double fallback) const {
  if (weight_sum_ < 2.0) return fallback;
  // sum w (r - theta^T x)^2 = sum w r^2 - 2 theta^T b + theta^T S theta, the quadratic form from
  // the packed upper triangle: sum_j t_j (S_jj t_j + 2 sum_{i<j} S_ij t_i).
  const auto theta = this->theta();
  const double* s = s_ptr();
  double quad = 0.0;
  for (int j = 0; j < dim(); ++j) {
    const double off = Eigen::Map<const Eigen::VectorXd>(s + Packed(0, j), j).dot(theta.head(j));
    quad += theta(j) * (s[Packed(j, j)] * theta(j) + 2.0 * off);
  }
  const double rss = reward_sq_sum_ - 2.0 * theta.dot(stats_xr()) + quad;
  const double v = rss / weight_sum_;
  return v > 1e-12 ? v : 1e-12;
}

std::string Posterior::Encode() const {
  const int d = dim();
  wire::Writer w;
  w.Reserve(1 + 4 + 8 * 8 + 8 * (d * (d + 1) / 2 + d));
  w.U8(kVersion);
  w.U32(static_cast<uint32_t>(d));
  w.F64(options_.ridge_lambda);
  w.F64(options_.forgetting_half_life);
  w.F64(as_of_);
  w.F64(ref_time_);
  w.I64(update_count_);
  w.F64(weight_sum_);
  w.F64(reward_sum_);
  w.F64(reward_sq_sum_);
  const double* s = s_ptr();
  for (int i = 0; i < d; ++i)
    for (int j = i; j < d; ++j) w.F64(s[Packed(i, j)]);
  const double* b = b_ptr();
  for (int i = 0; i < d; ++i) w.F64(b[i]);
  return w.Take();
}

absl::StatusOr<Posterior> Posterior::Decode(std::string_view bytes) {
  wire::Reader r(bytes);
  uint8_t version = 0;
  uint32_t dim = 0;
  if (!r.U8(&version)) return absl::InvalidArgumentError("posterior: empty buffer");
  if (version < kOldestVersion || version > kVersion) {
    return absl::InvalidArgumentError(
        absl::StrCat("posterior: unknown encoding version ", version));
  }
  if (!r.U32(&dim) || dim < 1 || dim > kMaxDim) {
    return absl::InvalidArgumentError("posterior: bad dimension");
  }
  PosteriorOptions options;
  double as_of = 0, ref_time = 0, weight_sum = 0, reward_sum = 0, reward_sq_sum = 0;
  int64_t count = 0;
  if (!r.F64(&options.ridge_lambda) || !r.F64(&options.forgetting_half_life) || !r.F64(&as_of)) {
    return absl::InvalidArgumentError("posterior: truncated header");
  }
  // Version 1 statistics were discounted to the newest event; Update advances T_ref from there
  // to the quantum grid at the next quantum reached.
  if (version >= 2) {
    if (!r.F64(&ref_time)) return absl::InvalidArgumentError("posterior: truncated header");
  } else {
    ref_time = as_of;
  }
  if (!r.I64(&count) || !r.F64(&weight_sum) || !r.F64(&reward_sum) || !r.F64(&reward_sq_sum)) {
    return absl::InvalidArgumentError("posterior: truncated header");
  }
  const size_t expected = 8 * (static_cast<size_t>(dim) * (dim + 1) / 2 + dim);
  if (r.remaining() != expected) {
    return absl::InvalidArgumentError(absl::StrCat("posterior: expected ", expected,
                                                   " bytes of statistics, got ", r.remaining()));
  }
  if (absl::Status s = Validate(static_cast<int>(dim), options); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat("posterior: ", s.message()));
  }
  if (!std::isfinite(as_of) || !std::isfinite(ref_time) || !std::isfinite(weight_sum) ||
      !std::isfinite(reward_sum) || !std::isfinite(reward_sq_sum) || count < 0) {
    return absl::InvalidArgumentError("posterior: non-finite counters");
  }
  // Sums of non-negative terms (w g and w g r^2).
  if (weight_sum < 0.0 || reward_sq_sum < 0.0) {
    return absl::InvalidArgumentError("posterior: negative weight_sum or reward_sq_sum");
  }
  // One allocation: S and b are read straight into the block, Refactor derives the rest.
  Posterior p(static_cast<int>(dim), options, NoInit{});
  p.as_of_ = as_of;
  p.ref_time_ = ref_time;
  p.update_count_ = count;
  p.weight_sum_ = weight_sum;
  p.reward_sum_ = reward_sum;
  p.reward_sq_sum_ = reward_sq_sum;
  double* s = p.s_ptr();
  for (uint32_t i = 0; i < dim; ++i) {
    for (uint32_t j = i; j < dim; ++j) {
      double v;
      r.F64(&v);
      if (!std::isfinite(v)) return absl::InvalidArgumentError("posterior: non-finite S");
      s[Packed(static_cast<int>(i), static_cast<int>(j))] = v;
    }
  }
  double* b = p.b_ptr();
  for (uint32_t i = 0; i < dim; ++i) {
    double v;
    r.F64(&v);
    if (!std::isfinite(v)) return absl::InvalidArgumentError("posterior: non-finite b");
    b[i] = v;
  }
  // S must be positive semi-definite for A = lambda I + S to be invertible; the factorisation
  // that derives A^-1 and theta tells (one O(d^3) factorisation per decode, in a per-thread
  // workspace).
  if (!p.Refactor()) {
    return absl::InvalidArgumentError("posterior: precision is not positive definite");
  }
  // Finite statistics can still overflow in the solve (e.g. a tiny lambda and a huge b).
  if (!p.theta().allFinite() || !p.covariance().allFinite()) {
    return absl::InvalidArgumentError("posterior: statistics overflow when solved");
  }
  return p;
}

}  // namespace bandit
