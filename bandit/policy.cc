#include "bandit/policy.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "bandit/policies_internal.h"
#include "bandit/sparse_scoring.h"

#if defined(__AVX2__) && defined(__FMA__)
#include <immintrin.h>
#define BANDIT_POLICY_AVX2 1
#endif

namespace bandit {
namespace {

// x^T C x for the symmetric d x d C (column-major, leading dimension d) from its upper triangle
// and diagonal blocks only: in 4 x 4 blocks, x^T C x = sum_p (2 sum_{q<p} x_q^T C_qp x_p +
// x_p^T C_pp x_p), so each column j is read over rows 0..4 floor(j/4)+3, about half the matrix
// (for d = 32, 576 of 1,024 entries). Scoring streams one covariance per candidate from memory,
// so the bytes read are its cost; the result equals the full form up to rounding.
double QuadraticForm(const double* c, int d, const double* x) {
  const int d4 = d / 4 * 4;
  double total = 0.0;
#ifdef BANDIT_POLICY_AVX2
  __m256d acc = _mm256_setzero_pd();
  for (int p = 0; p < d4; p += 4) {
    const double* col = c + static_cast<ptrdiff_t>(p) * d;
    __m256d s0 = _mm256_setzero_pd(), s1 = _mm256_setzero_pd(), s2 = _mm256_setzero_pd(),
            s3 = _mm256_setzero_pd();
    for (int q = 0; q < p; q += 4) {  // the blocks above the diagonal, counted twice
      const __m256d xq = _mm256_loadu_pd(x + q);
      s0 = _mm256_fmadd_pd(_mm256_loadu_pd(col + q), xq, s0);
      s1 = _mm256_fmadd_pd(_mm256_loadu_pd(col + d + q), xq, s1);
      s2 = _mm256_fmadd_pd(_mm256_loadu_pd(col + 2 * d + q), xq, s2);
      s3 = _mm256_fmadd_pd(_mm256_loadu_pd(col + 3 * d + q), xq, s3);
    }
    const __m256d two = _mm256_set1_pd(2.0);
    const __m256d xp = _mm256_loadu_pd(x + p);  // the diagonal block, both triangles, once
    s0 = _mm256_fmadd_pd(_mm256_loadu_pd(col + p), xp, _mm256_mul_pd(two, s0));
    s1 = _mm256_fmadd_pd(_mm256_loadu_pd(col + d + p), xp, _mm256_mul_pd(two, s1));
    s2 = _mm256_fmadd_pd(_mm256_loadu_pd(col + 2 * d + p), xp, _mm256_mul_pd(two, s2));
    s3 = _mm256_fmadd_pd(_mm256_loadu_pd(col + 3 * d + p), xp, _mm256_mul_pd(two, s3));
    acc = _mm256_fmadd_pd(s0, _mm256_set1_pd(x[p]), acc);
    acc = _mm256_fmadd_pd(s1, _mm256_set1_pd(x[p + 1]), acc);
    acc = _mm256_fmadd_pd(s2, _mm256_set1_pd(x[p + 2]), acc);
    acc = _mm256_fmadd_pd(s3, _mm256_set1_pd(x[p + 3]), acc);
  }
  const __m128d half = _mm_add_pd(_mm256_castpd256_pd128(acc), _mm256_extractf128_pd(acc, 1));
  total = _mm_cvtsd_f64(_mm_add_sd(half, _mm_unpackhi_pd(half, half)));
#else
  for (int p = 0; p < d4; p += 4) {
    for (int j = p; j < p + 4; ++j) {
      const double* col = c + static_cast<ptrdiff_t>(j) * d;
      double off = 0.0, diag = 0.0;
      for (int i = 0; i < p; ++i) off += col[i] * x[i];
      for (int i = p; i < p + 4; ++i) diag += col[i] * x[i];
      total += x[j] * (2.0 * off + diag);
    }
  }
#endif
  // Columns past the last whole block: rows above the diagonal twice, the diagonal once.
  for (int j = d4; j < d; ++j) {
    const double* col = c + static_cast<ptrdiff_t>(j) * d;
    double off = 0.0;
    for (int i = 0; i < j; ++i) off += col[i] * x[i];
    total += x[j] * (2.0 * off + col[j] * x[j]);
  }
  return total;
}

constexpr PolicyKind kAllKinds[] = {
    PolicyKind::kLinUcb,          PolicyKind::kLinearTs, PolicyKind::kEpsilonGreedy,
    PolicyKind::kDecayingEpsilon, PolicyKind::kUcb1,     PolicyKind::kBetaTs,
    PolicyKind::kSoftmax,
};

// The scoring kernel. Each column of features is scored sparsely (bandit/sparse_scoring.h) when
// it has at most dim / 4 nonzeros, else densely: QuadraticForm (about half of A_k^-1 read, d^2 +
// O(d) flops) and a dot product. The nonzero scan stops at dim / 4 + 1 nonzeros, so dense inputs
// pay at most d comparisons per column. A shared column (features.cols() == 1) is scanned once.
// Calls sink(k, mean, sd). Allocates nothing once warmed up.
template <typename Sink>
void ForEachLinearScore(const Candidates& candidates, Sink&& sink) {
  thread_local SparseFeatures sparse;
  const Eigen::Index dim = candidates.features.rows();
  const int max_nnz = static_cast<int>(dim / 4);
  const int n = candidates.size();
  const bool shared = candidates.features.cols() == 1;
  bool use_sparse = shared && GatherNonzeros(candidates.x(0), max_nnz, &sparse);
  for (int k = 0; k < n; ++k) {
    const Posterior& p = *candidates.posteriors[k];
    if (!shared) use_sparse = GatherNonzeros(candidates.x(k), max_nnz, &sparse);
    if (use_sparse) {
      // With a shared column the next arm reads the same coordinates: fetch them now.
      if (shared && k + 1 < n) PrefetchSparse(*candidates.posteriors[k + 1], sparse);
      double mean, sd;
      SparseMeanSd(p, sparse, &mean, &sd);
      sink(k, mean, sd);
      continue;
    }
    if (k + 1 < n) {
      // Start the next arm's covariance on its way from memory; the hardware prefetcher only
      // picks a stream up after a few misses, and each matrix is a separate allocation.
      const double* next = candidates.posteriors[k + 1]->covariance().data();
      for (int line = 0; line < 4; ++line) __builtin_prefetch(next + 8 * line);
    }
    const auto x = candidates.x(k);
    // A column of a dense matrix or of a Ref with inner stride 1: contiguous.
    const double variance = QuadraticForm(p.covariance().data(), static_cast<int>(dim), x.data());
    sink(k, p.theta().dot(x), variance > 0.0 ? std::sqrt(variance) : 0.0);
  }
}

// "field must be <condition>, got <value>" unless ok. NaN fails every condition.
absl::Status Check(bool ok, const char* field, const char* condition, double value) {
  if (ok) return absl::OkStatus();
  return absl::InvalidArgumentError(absl::StrCat(field, " must be ", condition, ", got ", value));
}

}  // namespace

std::string_view PolicyKindName(PolicyKind kind) {
  switch (kind) {
    case PolicyKind::kLinUcb:
      return "linucb";
    case PolicyKind::kLinearTs:
      return "linear_ts";
    case PolicyKind::kEpsilonGreedy:
      return "epsilon_greedy";
    case PolicyKind::kDecayingEpsilon:
      return "decaying_epsilon";
    case PolicyKind::kUcb1:
      return "ucb1";
    case PolicyKind::kBetaTs:
      return "beta_ts";
    case PolicyKind::kSoftmax:
      return "softmax";
  }
  return "unknown";
}

absl::StatusOr<PolicyKind> ParsePolicyKind(std::string_view name) {
  for (PolicyKind kind : kAllKinds) {
    if (PolicyKindName(kind) == name) return kind;
  }
  return absl::InvalidArgumentError(
      absl::StrCat("unknown policy \"", absl::string_view(name.data(), name.size()),
                   "\"; expected one of linucb, linear_ts, epsilon_greedy, decaying_epsilon, "
                   "ucb1, beta_ts, softmax"));
}

absl::Status ValidatePolicyConfig(const PolicyConfig& c) {
  if (std::find(std::begin(kAllKinds), std::end(kAllKinds), c.kind) == std::end(kAllKinds)) {
    return absl::InvalidArgumentError(
        absl::StrCat("kind must be a known PolicyKind, got ", static_cast<int>(c.kind)));
  }
  // Written as "x >= 0" rather than "!(x < 0)" so that NaN is rejected too.
  const absl::Status checks[] = {
      Check(c.alpha >= 0.0 && std::isfinite(c.alpha), "alpha", ">= 0", c.alpha),
      Check(c.ts_scale > 0.0 && std::isfinite(c.ts_scale), "ts_scale", "> 0", c.ts_scale),
      Check(c.epsilon >= 0.0 && c.epsilon <= 1.0, "epsilon", "in [0, 1]", c.epsilon),
      Check(c.decay > 0.0 && std::isfinite(c.decay), "decay", "> 0", c.decay),
      Check(c.ucb_c >= 0.0 && std::isfinite(c.ucb_c), "ucb_c", ">= 0", c.ucb_c),
      Check(c.temperature > 0.0 && std::isfinite(c.temperature), "temperature", "> 0",
            c.temperature),
      Check(c.exploration_floor >= 0.0 && c.exploration_floor <= 1.0, "exploration_floor",
            "in [0, 1]", c.exploration_floor),
      Check(std::isfinite(c.optimistic_value), "optimistic_value", "finite", c.optimistic_value),
      Check(c.optimistic_count >= 0.0 && std::isfinite(c.optimistic_count), "optimistic_count",
            ">= 0", c.optimistic_count),
  };
  for (const absl::Status& s : checks) {
    if (!s.ok()) return s;
  }
  return absl::OkStatus();
}

void ScoreCandidates(const Candidates& candidates, std::vector<double>* means,
                     std::vector<double>* sds) {
  means->resize(candidates.size());
  sds->resize(candidates.size());
  ForEachLinearScore(candidates, [&](int k, double mean, double sd) {
    (*means)[k] = mean;
    (*sds)[k] = sd;
  });
}

namespace internal {

void FillLinearScores(const Candidates& candidates, std::vector<ArmScore>* ranking) {
  ranking->resize(candidates.size());
  ForEachLinearScore(candidates, [&](int k, double mean, double sd) {
    (*ranking)[k] = ArmScore{k, mean, sd, 0.0};
  });
}

int ArgmaxUniformTies(std::span<const ArmScore> scored, Rng& rng) {
  double best = scored[0].score;
  int ties = 1;
  for (size_t j = 1; j < scored.size(); ++j) {
    if (scored[j].score > best) {
      best = scored[j].score;
      ties = 1;
    } else if (scored[j].score == best) {
      ++ties;
    }
  }
  int pick = ties > 1 ? static_cast<int>(rng.Below(static_cast<uint64_t>(ties))) : 0;
  for (size_t j = 0; j < scored.size(); ++j) {
    if (scored[j].score == best && pick-- == 0) return static_cast<int>(j);
  }
  return 0;  // unreachable for finite or infinite (non-NaN) scores
}

double ArgmaxProbability(std::span<const ArmScore> scored, int k) {
  const double sk = scored[k].score;
  int ties = 0;
  for (const ArmScore& s : scored) {
    if (s.score > sk) return 0.0;
    if (s.score == sk) ++ties;
  }
  return 1.0 / ties;
}

}  // namespace internal

void Policy::Choose(const Candidates& candidates, Rng& rng, Decision* out, int ranked) const {
  ChooseUnranked(candidates, rng, out);
  // Best first; the index breaks exact ties so the order is a strict total one and the first n
  // entries of a partial sort equal those of the full sort. Neither allocates on PODs.
  const auto better = [](const ArmScore& a, const ArmScore& b) {
    return a.score > b.score || (a.score == b.score && a.index < b.index);
  };
  auto& r = out->ranking;
  if (ranked <= 0 || ranked >= static_cast<int>(r.size())) {
    std::sort(r.begin(), r.end(), better);
  } else if (ranked == 1) {
    std::iter_swap(r.begin(), std::min_element(r.begin(), r.end(), better));
  } else {
    std::partial_sort(r.begin(), r.begin() + ranked, r.end(), better);
  }
}

void Policy::ChooseUnranked(const Candidates& candidates, Rng& rng, Decision* out) const {
  ScoreAndPick(candidates, rng, out);
  const int n = candidates.size();
  const double floor = config_.exploration_floor;
  int chosen = out->chosen;
  // The floor's coin is drawn only when there is a floor, so floor-free decisions consume
  // exactly the policy's own draws.
  if (floor > 0.0 && rng.Uniform() < floor) {
    chosen = static_cast<int>(rng.Below(static_cast<uint64_t>(n)));
  }
  const double base = BaseProbability(candidates, out->ranking, chosen);
  out->chosen = chosen;
  out->propensity = (1.0 - floor) * base + floor / n;
}

double Policy::ProbabilityOf(const Candidates& candidates, int k) const {
  // BaseProbability depends only on what ScoreAndPick computes deterministically (means, sds,
  // deterministic scores), so a throwaway Rng is fine here.
  thread_local Decision scratch;
  Rng unused_rng(0);
  ScoreAndPick(candidates, unused_rng, &scratch);
  const double floor = config_.exploration_floor;
  return (1.0 - floor) * BaseProbability(candidates, scratch.ranking, k) +
         floor / candidates.size();
}

void Policy::Probabilities(const Candidates& candidates, std::vector<double>* out) const {
  thread_local Decision scratch;
  Rng unused_rng(0);
  ScoreAndPick(candidates, unused_rng, &scratch);
  const int n = candidates.size();
  const double floor = config_.exploration_floor;
  out->resize(n);
  BaseProbabilities(candidates, scratch.ranking, *out);
  for (double& p : *out) p = (1.0 - floor) * p + floor / n;
}

void Policy::BaseProbabilities(const Candidates& candidates, std::span<const ArmScore> scored,
                               std::span<double> out) const {
  for (int k = 0; k < static_cast<int>(out.size()); ++k) {
    out[k] = BaseProbability(candidates, scored, k);
  }
}

double Policy::AdjustedMean(const Posterior& p, double mean) const {
  const double n0 = config_.optimistic_count;
  if (n0 <= 0.0) return mean;
  const double n = p.weight_sum();
  return (n * mean + n0 * config_.optimistic_value) / (n + n0);
}

std::unique_ptr<Policy> MakePolicy(const PolicyConfig& config) {
  switch (config.kind) {
    case PolicyKind::kLinUcb:
      return MakeLinUcb(config);
    case PolicyKind::kLinearTs:
      return MakeLinearTs(config);
    case PolicyKind::kEpsilonGreedy:
      return MakeEpsilonGreedy(config);
    case PolicyKind::kDecayingEpsilon:
      return MakeDecayingEpsilon(config);
    case PolicyKind::kUcb1:
      return MakeUcb1(config);
    case PolicyKind::kBetaTs:
      return MakeBetaTs(config);
    case PolicyKind::kSoftmax:
      return MakeSoftmax(config);
  }
  return nullptr;  // unreachable after ValidatePolicyConfig
}

}  // namespace bandit
