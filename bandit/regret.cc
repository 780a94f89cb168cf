#include "bandit/regret.h"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <numbers>
#include <unordered_map>
#include <utility>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "bandit/quadrature.h"
#include "bandit/random.h"
#include "bandit/wire.h"

namespace bandit {
namespace {

// RegretSample encoding, integers and doubles little-endian fixed width:
//   u8  version (= 1)
//   i64 index
//   f64 time
//   u32 arm count K (>= 1), then K times: u32 length, bytes (the arm id)
//   u32 rows (>= 1), u32 cols (1 or K)
//   f64 features, column-major (rows * cols values)
//   i32 chosen (in [0, K))
//   f64 propensity (in (0, 1])
//   f64 reward
//   u8  pending (= 1)            (version 2 only)
// Nothing may follow. Every value must be finite. A finalised sample (reward_final) is written
// as version 1, byte for byte as before pending samples existed; a pending one as version 2,
// whose trailing byte must be 1 (so every accepted buffer re-encodes to itself).
constexpr uint8_t kSampleVersion = 1;
constexpr uint8_t kPendingSampleVersion = 2;
// Sanity caps so a corrupt length cannot make Decode allocate unboundedly.
constexpr uint32_t kMaxArms = 1 << 20;
constexpr uint32_t kMaxRows = 1 << 14;

// z for a two-sided 95% normal interval.
constexpr double kZ95 = 1.959963984540054;

// Bias-term multiplier per decision whose chosen arm is not the posterior-mean argmax: the best
// and the chosen arm are each misfit by ~b, independently, so their difference by sqrt(2) b.
// A decision that chose the argmax b_t has linearised error e_{b_t} - e_{b_t} = 0.
constexpr double kBiasPerDisagreement = 1.4142135623730951;

// Residual variance used for an arm whose own estimate is not available yet, when no arm has
// data either. Rewards on a 0/1 or unit-noise scale have variance <= 1, so this errs wide.
constexpr double kDefaultResidualVariance = 1.0;

// Posterior expected maximum E[max_k X_k] of independent X_k ~ N(means_k, sds_k^2):
//   E[M] = lo + integral_lo^hi (1 - prod_k Phi_k(s)) ds
// with lo = max_k (m_k - 8.3 sd_k) (below it the product is < Phi(-8.3) = 5e-17) and
// hi = max_k (m_k + 8.3 sd_k) (above it the product is 1 to double precision). Arms whose whole
// distribution lies below lo cannot be the maximum and are skipped; a zero sd is a point mass
// (its step sits on a panel boundary, so quadrature stays exact there).
double ExpectedMax(const std::vector<double>& means, const std::vector<double>& sds,
                   std::vector<int>* active, std::vector<double>* breaks) {
  constexpr double kTail = 8.3;
  double lo = -INFINITY, hi = -INFINITY;
  for (size_t k = 0; k < means.size(); ++k) {
    lo = std::max(lo, means[k] - kTail * sds[k]);
    hi = std::max(hi, means[k] + kTail * sds[k]);
  }
  active->clear();
  for (size_t k = 0; k < means.size(); ++k) {
    if (means[k] + kTail * sds[k] > lo) active->push_back(static_cast<int>(k));
  }
  if (active->size() <= 1 || !(hi > lo)) {
    return *std::max_element(means.begin(), means.end());
  }
  breaks->clear();
  breaks->push_back(lo);
  for (int k : *active) {
    if (means[k] > lo && means[k] < hi) breaks->push_back(means[k]);
  }
  breaks->push_back(hi);
  std::sort(breaks->begin(), breaks->end());
  auto one_minus_cdf = [&](double s) {
    double f = 1.0;
    for (int k : *active) {
      const double sd = sds[k];
      if (sd > 0.0) {
        f *= 0.5 * std::erfc(-(s - means[k]) / (sd * std::numbers::sqrt2));
      } else if (s < means[k]) {
        f = 0.0;
      }
      if (f == 0.0) break;
    }
    return 1.0 - f;
  };
  return lo + internal::IntegrateAdaptive(one_minus_cdf, *breaks, 2, 1e-7);
}

// One decision re-scored with the current posteriors.
struct ScoredSample {
  double gap = 0.0;  // E_post[max_a theta_a^T x_a] - theta_hat_chosen^T x_chosen
  int best = 0;      // argmax of the posterior means (for the model-variance term)
  double chosen_mean = 0.0;  // theta_hat_chosen^T x_chosen (for the residual)
};

class Scorer {
 public:
  Scorer(const RegretEstimator::PosteriorLookup& lookup, const Posterior& prior)
      : lookup_(lookup), prior_(prior) {}

  // Looks up every arm the samples name; call before Score so the pooled residual variance
  // (the fallback for arms with too little data) sees all of them.
  void Resolve(const std::vector<RegretSample>& samples) {
    for (const RegretSample& s : samples) {
      for (const std::string& arm : s.arms) PosteriorOf(arm);
    }
  }
  // Residual variances. rss / n under-estimates sigma^2 by the p = tr(S A^-1) degrees of
  // freedom the ridge fit uses up (badly so for an arm with n ~ d pulls, whose fit is nearly an
  // interpolation), so the pooled estimate is sum rss / sum (n - p), and an arm's own is
  // (rss + p * pooled) / n: its free residual dimensions, with the used-up ones filled by the
  // pool. An arm with fewer than 2 observations (or the prior) gets the pool.
  void FinishResolving() {
    double rss_sum = 0.0, dof_sum = 0.0;
    std::vector<const Posterior*> seen;
    for (auto& [arm, entry] : cache_) {
      const Posterior* p = entry.posterior;
      if (p->weight_sum() < 2.0) continue;
      entry.rss = p->ResidualVariance(kDefaultResidualVariance) * p->weight_sum();
      entry.fit_dof = std::clamp(p->dim() - p->options().ridge_lambda * p->covariance().trace(), 0.0,
                                 static_cast<double>(p->dim()));
      if (std::find(seen.begin(), seen.end(), p) != seen.end()) continue;
      seen.push_back(p);
      rss_sum += entry.rss;
      dof_sum += std::max(0.0, p->weight_sum() - entry.fit_dof);
    }
    pooled_ = dof_sum >= 1.0 ? rss_sum / dof_sum : kDefaultResidualVariance;
    for (auto& [arm, entry] : cache_) {
      const Posterior* p = entry.posterior;
      entry.residual_variance = p->weight_sum() < 2.0
                                    ? pooled_
                                    : (entry.rss + entry.fit_dof * pooled_) / p->weight_sum();
    }
  }

  const Posterior& PosteriorOf(std::string_view arm) { return *Entry(arm).posterior; }
  double ResidualVarianceOf(std::string_view arm) { return Entry(arm).residual_variance; }

  // nullopt if the sample cannot be scored (bad chosen index or shape, or feature rows that
  // disagree with a posterior's dimension).
  std::optional<ScoredSample> Score(const RegretSample& s) {
    const int k_count = static_cast<int>(s.arms.size());
    if (k_count == 0 || s.chosen < 0 || s.chosen >= k_count) return std::nullopt;
    const int cols = static_cast<int>(s.features.cols());
    if (cols != 1 && cols != k_count) return std::nullopt;
    means_.resize(k_count);
    sds_.resize(k_count);
    int best = 0;
    for (int k = 0; k < k_count; ++k) {
      const ArmEntry& e = Entry(s.arms[k]);
      const Posterior& p = *e.posterior;
      if (p.dim() != s.features.rows()) return std::nullopt;
      const auto x = s.features.col(cols == 1 ? 0 : k);
      means_[k] = p.Mean(x);
      sds_[k] = std::sqrt(e.residual_variance * p.Variance(x));
      // Ties resolve to the first candidate.
      if (means_[k] > means_[best]) best = k;
    }
    const double expected_max = ExpectedMax(means_, sds_, &active_, &breaks_);
    return ScoredSample{std::max(0.0, expected_max - means_[s.chosen]), best, means_[s.chosen]};
  }

 private:
  struct ArmEntry {
    const Posterior* posterior = nullptr;
    double residual_variance = kDefaultResidualVariance;
    double rss = 0.0;
    double fit_dof = 0.0;
  };
  const ArmEntry& Entry(std::string_view arm) {
    auto it = cache_.find(arm);
    if (it != cache_.end()) return it->second;
    const Posterior* p = lookup_ ? lookup_(arm) : nullptr;
    if (p == nullptr) p = &prior_;
    ArmEntry e{p, p->ResidualVariance(pooled_), 0.0, 0.0};
    return cache_.emplace(arm, e).first->second;
  }

  const RegretEstimator::PosteriorLookup& lookup_;
  const Posterior& prior_;
  double pooled_ = kDefaultResidualVariance;
  // Keys view the samples' arm strings, which outlive the Scorer (it lives inside Estimate).
  std::unordered_map<std::string_view, ArmEntry> cache_;
  std::vector<double> means_, sds_, breaks_;
  std::vector<int> active_;
};

// Mean and unbiased sample variance (0 for fewer than 2 values).
struct Moments {
  double mean = 0.0;
  double var = 0.0;
};
Moments MomentsOf(const std::vector<double>& v) {
  Moments m;
  if (v.empty()) return m;
  double sum = 0.0;
  for (double g : v) sum += g;
  m.mean = sum / static_cast<double>(v.size());
  if (v.size() >= 2) {
    double ss = 0.0;
    for (double g : v) ss += (g - m.mean) * (g - m.mean);
    m.var = ss / static_cast<double>(v.size() - 1);
  }
  return m;
}

}  // namespace

std::string RegretSample::Encode() const {
  wire::Writer w;
  size_t arm_bytes = 0;
  for (const std::string& a : arms) arm_bytes += 4 + a.size();
  w.Reserve(1 + 8 + 8 + 4 + arm_bytes + 8 + 8 * static_cast<size_t>(features.size()) + 4 + 16);
  w.U8(reward_final ? kSampleVersion : kPendingSampleVersion);
  w.I64(index);
  w.F64(time);
  w.U32(static_cast<uint32_t>(arms.size()));
  for (const std::string& a : arms) w.Bytes(a);
  w.U32(static_cast<uint32_t>(features.rows()));
  w.U32(static_cast<uint32_t>(features.cols()));
  for (Eigen::Index c = 0; c < features.cols(); ++c)
    for (Eigen::Index r = 0; r < features.rows(); ++r) w.F64(features(r, c));
  w.I32(chosen);
  w.F64(propensity);
  w.F64(reward);
  if (!reward_final) w.U8(1);
  return w.Take();
}

absl::StatusOr<RegretSample> RegretSample::Decode(std::string_view bytes) {
  wire::Reader r(bytes);
  uint8_t version = 0;
  if (!r.U8(&version)) return absl::InvalidArgumentError("regret sample: empty buffer");
  if (version != kSampleVersion && version != kPendingSampleVersion) {
    return absl::InvalidArgumentError(
        absl::StrCat("regret sample: unknown encoding version ", version));
  }
  RegretSample s;
  uint32_t arm_count = 0;
  if (!r.I64(&s.index) || !r.F64(&s.time) || !r.U32(&arm_count)) {
    return absl::InvalidArgumentError("regret sample: truncated header");
  }
  if (s.index < 0 || !std::isfinite(s.time)) {
    return absl::InvalidArgumentError("regret sample: bad index or time");
  }
  // Each arm takes at least its 4-byte length, which bounds the count before allocating.
  if (arm_count < 1 || arm_count > kMaxArms || arm_count > r.remaining() / 4) {
    return absl::InvalidArgumentError(absl::StrCat("regret sample: bad arm count ", arm_count));
  }
  s.arms.resize(arm_count);
  for (std::string& a : s.arms) {
    if (!r.Bytes(&a)) return absl::InvalidArgumentError("regret sample: truncated arm id");
  }
  uint32_t rows = 0, cols = 0;
  if (!r.U32(&rows) || !r.U32(&cols)) {
    return absl::InvalidArgumentError("regret sample: truncated feature shape");
  }
  if (rows < 1 || rows > kMaxRows || (cols != 1 && cols != arm_count)) {
    return absl::InvalidArgumentError(
        absl::StrCat("regret sample: bad feature shape ", rows, " x ", cols));
  }
  // Exactly the features and the trailing fields must remain.
  const uint64_t feature_bytes = 8ULL * rows * cols;
  const uint64_t trailer = version == kPendingSampleVersion ? 21 : 20;
  if (r.remaining() != feature_bytes + trailer) {
    return absl::InvalidArgumentError(absl::StrCat("regret sample: expected ",
                                                   feature_bytes + trailer, " bytes after the shape, got ",
                                                   r.remaining()));
  }
  s.features.resize(rows, cols);
  for (uint32_t c = 0; c < cols; ++c) {
    for (uint32_t i = 0; i < rows; ++i) {
      double v = 0.0;
      r.F64(&v);
      if (!std::isfinite(v)) return absl::InvalidArgumentError("regret sample: non-finite feature");
      s.features(i, c) = v;
    }
  }
  int32_t chosen = 0;
  r.I32(&chosen);
  r.F64(&s.propensity);
  r.F64(&s.reward);
  s.reward_final = version == kSampleVersion;
  if (!s.reward_final) {
    uint8_t pending = 0;
    r.U8(&pending);
    if (pending != 1) return absl::InvalidArgumentError("regret sample: bad pending flag");
  }
  if (chosen < 0 || static_cast<uint32_t>(chosen) >= arm_count) {
    return absl::InvalidArgumentError(absl::StrCat("regret sample: chosen ", chosen,
                                                   " out of range for ", arm_count, " arms"));
  }
  s.chosen = chosen;
  if (!(s.propensity > 0.0 && s.propensity <= 1.0)) {
    return absl::InvalidArgumentError("regret sample: propensity not in (0, 1]");
  }
  if (!std::isfinite(s.reward)) return absl::InvalidArgumentError("regret sample: non-finite reward");
  return s;
}

RegretEstimator::RegretEstimator(const RegretOptions& options) : options_(options) {
  // Out-of-range sizes would make the reservoir or the ring meaningless; clamp to the minimum.
  options_.reservoir_size = std::max(1, options_.reservoir_size);
  options_.recent_window = std::max(1, options_.recent_window);
  options_.buckets = std::max(1, options_.buckets);
}

std::optional<int> RegretEstimator::ReservoirSlot(uint64_t seed, int64_t index, int size) {
  if (size < 1 || index < 0) return std::nullopt;
  if (index < size) return static_cast<int>(index);
  // Algorithm R: decision `index` replaces slot j ~ U[0, index] if j < size. j comes from a hash
  // of (seed, index) rather than a sequential stream, so it needs no state and replicas agree.
  uint64_t state = seed;
  state = SplitMix64(state) ^ static_cast<uint64_t>(index);
  const uint64_t h = SplitMix64(state);
  // Modulo bias is < (index + 1) / 2^64: negligible.
  const uint64_t j = h % (static_cast<uint64_t>(index) + 1);
  if (j < static_cast<uint64_t>(size)) return static_cast<int>(j);
  return std::nullopt;
}

absl::Status RegretEstimator::Observe(RegretSample sample) {
  if (sample.index != decisions_) {
    return absl::FailedPreconditionError(absl::StrCat("regret sample index ", sample.index,
                                                      " observed out of order (expected ",
                                                      decisions_, ")"));
  }
  const int64_t index = decisions_;
  ++decisions_;
  reward_sum_ += sample.reward;

  const size_t window = static_cast<size_t>(options_.recent_window);
  const std::optional<int> slot = ReservoirSlot(options_.seed, index, options_.reservoir_size);
  if (slot.has_value()) {
    const size_t j = static_cast<size_t>(*slot);
    if (j >= reservoir_.size()) {
      reservoir_.push_back(sample);
    } else {
      reservoir_[j] = sample;
    }
  }
  if (recent_.size() < window) {
    recent_.push_back(std::move(sample));
  } else {
    recent_[static_cast<size_t>(recent_next_ % static_cast<int64_t>(window))] = std::move(sample);
  }
  ++recent_next_;
  return absl::OkStatus();
}

void RegretEstimator::Finalise(int64_t index, double r_old, double r_new) {
  if (index < 0 || index >= decisions_) return;
  reward_sum_ += r_new - r_old;
  auto finalise = [&](RegretSample& s) {
    if (s.index != index) return;
    s.reward = r_new;
    s.reward_final = true;
  };
  const std::optional<int> slot = ReservoirSlot(options_.seed, index, options_.reservoir_size);
  if (slot.has_value() && static_cast<size_t>(*slot) < reservoir_.size()) {
    finalise(reservoir_[static_cast<size_t>(*slot)]);
  }
  // Observe puts the sample observed as number i at ring position i % window (and index == i).
  if (!recent_.empty() && recent_next_ - index <= static_cast<int64_t>(recent_.size())) {
    const size_t pos = static_cast<size_t>(index % options_.recent_window);
    if (pos < recent_.size()) finalise(recent_[pos]);
  }
}

std::optional<int> RegretEstimator::ReservoirSlotHolding(int64_t index) const {
  const std::optional<int> slot = ReservoirSlot(options_.seed, index, options_.reservoir_size);
  if (!slot.has_value() || static_cast<size_t>(*slot) >= reservoir_.size()) return std::nullopt;
  if (reservoir_[static_cast<size_t>(*slot)].index != index) return std::nullopt;
  return slot;
}

std::optional<int> RegretEstimator::RecentSlotHolding(int64_t index) const {
  if (index < 0) return std::nullopt;
  const size_t pos = static_cast<size_t>(index % options_.recent_window);
  if (pos >= recent_.size() || recent_[pos].index != index) return std::nullopt;
  return static_cast<int>(pos);
}

std::vector<const RegretSample*> RegretEstimator::Recent() const {
  std::vector<const RegretSample*> out;
  out.reserve(recent_.size());
  const size_t n = recent_.size();
  // The ring is full once it holds `window` samples; the oldest is where the next write goes.
  const size_t start =
      n < static_cast<size_t>(options_.recent_window)
          ? 0
          : static_cast<size_t>(recent_next_ % static_cast<int64_t>(n));
  for (size_t i = 0; i < n; ++i) out.push_back(&recent_[(start + i) % n]);
  return out;
}

void RegretEstimator::Restore(int64_t decisions, double reward_sum,
                              std::vector<RegretSample> reservoir,
                              std::vector<RegretSample> recent_oldest_first) {
  decisions_ = decisions;
  reward_sum_ = reward_sum;
  reservoir_ = std::move(reservoir);
  if (reservoir_.size() > static_cast<size_t>(options_.reservoir_size)) {
    reservoir_.resize(static_cast<size_t>(options_.reservoir_size));
  }
  const size_t window = static_cast<size_t>(options_.recent_window);
  if (recent_oldest_first.size() > window) {
    recent_oldest_first.erase(recent_oldest_first.begin(),
                              recent_oldest_first.end() - static_cast<std::ptrdiff_t>(window));
  }
  const size_t m = recent_oldest_first.size();
  if (m < window) {
    // Not full: Observe appends until it is, then overwrites position 0 (the oldest) first.
    recent_ = std::move(recent_oldest_first);
    recent_next_ = static_cast<int64_t>(m);
    return;
  }
  // Full: lay the samples out where Observe would have put them, so the next write replaces
  // the oldest.
  recent_next_ = std::max<int64_t>(decisions, static_cast<int64_t>(m));
  const int64_t base = recent_next_ - static_cast<int64_t>(m);
  recent_.clear();
  recent_.resize(m);
  for (size_t k = 0; k < m; ++k) {
    recent_[static_cast<size_t>((base + static_cast<int64_t>(k)) % static_cast<int64_t>(m))] =
        std::move(recent_oldest_first[k]);
  }
}

RegretEstimate RegretEstimator::Estimate(const PosteriorLookup& lookup,
                                         const Posterior& prior) const {
  RegretEstimate est;
  est.decisions = decisions_;
  est.reward_sum = reward_sum_;
  if (decisions_ <= 0) return est;
  const double t_total = static_cast<double>(decisions_);

  Scorer scorer(lookup, prior);
  scorer.Resolve(reservoir_);
  scorer.Resolve(recent_);
  scorer.FinishResolving();

  // Reservoir: gaps, plus the D_a vectors of the model-variance term (keyed by arm id, since
  // arms are independent even when several unknown ones share the prior).
  struct ArmDirection {
    const Posterior* posterior = nullptr;
    Eigen::VectorXd d;
  };
  std::unordered_map<std::string_view, ArmDirection> directions;
  auto add_direction = [&](const RegretSample& s, int k, double sign) {
    const std::string& arm = s.arms[k];
    auto [it, inserted] = directions.try_emplace(arm);
    if (inserted) {
      it->second.posterior = &scorer.PosteriorOf(arm);
      it->second.d = Eigen::VectorXd::Zero(s.features.rows());
    }
    it->second.d += sign * s.features.col(s.features.cols() == 1 ? 0 : k);
  };
  // Residual strata for the bias term: (chosen arm, whether it was the posterior-mean argmax).
  struct Stratum {
    double n = 0.0, sum = 0.0, sum_sq = 0.0;
  };
  std::unordered_map<std::string, Stratum> strata;
  double disagree = 0.0;
  std::vector<double> gaps;
  std::vector<int64_t> indices;
  gaps.reserve(reservoir_.size());
  indices.reserve(reservoir_.size());
  for (const RegretSample& s : reservoir_) {
    const std::optional<ScoredSample> scored = scorer.Score(s);
    if (!scored.has_value()) continue;
    gaps.push_back(scored->gap);
    indices.push_back(s.index);
    if (scored->best != s.chosen) disagree += 1.0;
    if (s.reward_final) {
      Stratum& st = strata[absl::StrCat(scored->best == s.chosen ? "+" : "-", s.arms[s.chosen])];
      const double u = s.reward - scored->chosen_mean;
      st.n += 1.0;
      st.sum += u;
      st.sum_sq += u * u;
    } else {
      ++est.pending_samples;
    }
    if (scored->best != s.chosen) {
      add_direction(s, scored->best, 1.0);
      add_direction(s, s.chosen, -1.0);
    }
  }

  const double n = static_cast<double>(gaps.size());
  const Moments res = MomentsOf(gaps);
  est.cumulative = t_total * res.mean;
  if (!gaps.empty()) {
    // Sampling: estimating a population total of T values from a simple random sample of n.
    // With n < 2 the sample variance is unknown and the term is left out.
    const double fpc = std::max(0.0, 1.0 - n / t_total);
    const double sampling_var = t_total * t_total * fpc * res.var / n;
    // Model: sum_t gap_t = sum_a theta_a^T D_a for the fixed argmaxes; Var = sum sigma_a^2 D^T
    // A^-1 D with D scaled up from the reservoir to all T decisions.
    const double scale = t_total / n;
    double model_var = 0.0;
    for (const auto& [arm, dir] : directions) {
      const Posterior& p = *dir.posterior;
      model_var +=
          scorer.ResidualVarianceOf(arm) * scale * scale * dir.d.dot(p.covariance() * dir.d);
    }
    // Bias: the systematic misfit b (RMS over finalised samples of each stratum's mean residual,
    // less what its noise alone would give) times sqrt(2) for every decision whose chosen arm is
    // not the model's best (see kBiasPerDisagreement), added to the half-width linearly: it is
    // a bound on a systematic error, not a variance.
    double finals = 0.0, systematic = 0.0;
    for (const auto& [key, st] : strata) {
      if (st.n < 2.0) continue;
      const double mean = st.sum / st.n;
      const double var = std::max(0.0, (st.sum_sq - st.n * mean * mean) / (st.n - 1.0));
      systematic += st.n * std::max(0.0, mean * mean - var / st.n);
      finals += st.n;
    }
    est.misfit_rms = finals > 0.0 ? std::sqrt(systematic / finals) : 0.0;
    if (options_.residual_bias) {
      est.bias_bound = t_total * est.misfit_rms * kBiasPerDisagreement * disagree / n;
    }
    const double half = kZ95 * std::sqrt(sampling_var + model_var) + est.bias_bound;
    est.cumulative_lo = std::max(0.0, est.cumulative - half);
    est.cumulative_hi = est.cumulative + half;
  }

  // Recent window: the current per-decision rate, with a CLT interval.
  std::vector<double> recent_gaps;
  recent_gaps.reserve(recent_.size());
  for (const RegretSample& s : recent_) {
    const std::optional<ScoredSample> scored = scorer.Score(s);
    if (scored.has_value()) recent_gaps.push_back(scored->gap);
  }
  if (!recent_gaps.empty()) {
    const Moments rec = MomentsOf(recent_gaps);
    const double half = kZ95 * std::sqrt(rec.var / static_cast<double>(recent_gaps.size()));
    est.recent_rate = rec.mean;
    est.recent_lo = std::max(0.0, rec.mean - half);
    est.recent_hi = rec.mean + half;
    est.recent_count = static_cast<int64_t>(recent_gaps.size());
  }

  // Series: B buckets of consecutive decisions, bucket b = [start(b), start(b + 1)) with
  // start(b) = floor(b T / B); each contributes its length times the mean gap of the reservoir
  // samples inside it (the overall mean if none falls there).
  const int64_t buckets = std::min<int64_t>(options_.buckets, decisions_);
  auto start = [&](int64_t b) { return b * decisions_ / buckets; };
  std::vector<double> bucket_sum(static_cast<size_t>(buckets), 0.0);
  std::vector<int64_t> bucket_count(static_cast<size_t>(buckets), 0);
  for (size_t i = 0; i < gaps.size(); ++i) {
    const int64_t idx = indices[i];
    if (idx < 0 || idx >= decisions_) continue;
    // The b with start(b) <= idx < start(b + 1): ceil((idx + 1) B / T) - 1.
    const int64_t b = ((idx + 1) * buckets + decisions_ - 1) / decisions_ - 1;
    bucket_sum[static_cast<size_t>(b)] += gaps[i];
    ++bucket_count[static_cast<size_t>(b)];
  }
  est.series.reserve(static_cast<size_t>(buckets));
  double running = 0.0;
  for (int64_t b = 0; b < buckets; ++b) {
    const size_t bi = static_cast<size_t>(b);
    const double mean = bucket_count[bi] > 0
                            ? bucket_sum[bi] / static_cast<double>(bucket_count[bi])
                            : res.mean;
    running += static_cast<double>(start(b + 1) - start(b)) * mean;
    est.series.push_back(RegretPoint{start(b + 1), running});
  }
  return est;
}

}  // namespace bandit
