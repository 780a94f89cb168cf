// Microbenchmarks of the decision path (ScoreCandidates, Policy::Choose) and the learning path
// (Posterior::Update), each compared with the machine's own limits measured in the same run:
//   BM_GemmPeak         512x512 double GEMM (Eigen, one thread): the attainable FLOP rate.
//   BM_MemoryBandwidth  memcpy of a 256 MiB array: DRAM bandwidth, counted as bytes read +
//                       bytes written (the STREAM "copy" convention).
// Every kernel reports GFLOP/s, GB/s of arm state read, and allocations per call (global
// allocation functions are replaced below by counting ones; the count must be 0 after warm-up).
// At exit a summary prints each kernel's rate as a percentage of the two limits and checks the
// targets: >= 25% of the GEMM rate where the candidates' state fits in cache (d >= 32, K >= 100),
// >= 50% of the measured bandwidth where it does not.
//
// Nominal operation counts per call (what the kernels must do, not what they happen to do):
//   scoring, per candidate: A^-1 x (2d^2), x^T (A^-1 x) and theta^T x (2d each, counted as 2d
//     in total, as the issue specifies): flops = K (2d^2 + 2d); state read = K * 8 (d^2 + d)
//     bytes (A^-1 and theta).
//   Update: S += w x x^T, A^-1 x, the Sherman-Morrison rank-one step, theta = A^-1 b: 8 d^2
//     flops (the periodic O(d^3) refactorisation is not counted); state read = 8 * 2 d^2 bytes
//     (S and A^-1 once each).
//
// Run: bench/run_bench.sh [build dir]  (about a minute).
#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <map>
#include <memory>
#include <new>
#include <span>
#include <string>
#include <unistd.h>
#include <vector>

#include <Eigen/Core>
#include <benchmark/benchmark.h>

#include "bandit/gaussian_max.h"
#include "bandit/policy.h"
#include "bandit/posterior.h"
#include "bandit/random.h"

// ---- Allocation counting ----
// Eigen allocates with std::malloc, not operator new, so both are counted: malloc and friends are
// interposed (forwarding to glibc's __libc_* entry points) and operator new forwards to
// __libc_malloc directly so that one `new` counts once.
namespace {
std::atomic<uint64_t> g_allocations{0};
void CountAllocation() { g_allocations.fetch_add(1, std::memory_order_relaxed); }
}  // namespace

extern "C" {
void* __libc_malloc(size_t);
void* __libc_calloc(size_t, size_t);
void* __libc_realloc(void*, size_t);
void* __libc_memalign(size_t, size_t);
void __libc_free(void*);

void* malloc(size_t n) noexcept {
  CountAllocation();
  return __libc_malloc(n);
}
void* calloc(size_t n, size_t size) noexcept {
  CountAllocation();
  return __libc_calloc(n, size);
}
void* realloc(void* p, size_t n) noexcept {
  CountAllocation();
  return __libc_realloc(p, n);
}
void* memalign(size_t alignment, size_t n) noexcept {
  CountAllocation();
  return __libc_memalign(alignment, n);
}
void* aligned_alloc(size_t alignment, size_t n) noexcept {
  CountAllocation();
  return __libc_memalign(alignment, n);
}
int posix_memalign(void** out, size_t alignment, size_t n) noexcept {
  CountAllocation();
  void* p = __libc_memalign(alignment, n);
  if (p == nullptr) return ENOMEM;
  *out = p;
  return 0;
}
void free(void* p) noexcept { __libc_free(p); }
}

namespace {
void* CountedNew(size_t n) {
  CountAllocation();
  if (void* p = __libc_malloc(n == 0 ? 1 : n)) return p;
  throw std::bad_alloc();
}
void* CountedNewAligned(size_t n, std::align_val_t al) {
  CountAllocation();
  if (void* p = __libc_memalign(static_cast<size_t>(al), n == 0 ? 1 : n)) return p;
  throw std::bad_alloc();
}
}  // namespace

void* operator new(size_t n) { return CountedNew(n); }
void* operator new[](size_t n) { return CountedNew(n); }
void* operator new(size_t n, const std::nothrow_t&) noexcept {
  CountAllocation();
  return __libc_malloc(n == 0 ? 1 : n);
}
void* operator new[](size_t n, const std::nothrow_t&) noexcept {
  CountAllocation();
  return __libc_malloc(n == 0 ? 1 : n);
}
void* operator new(size_t n, std::align_val_t al) { return CountedNewAligned(n, al); }
void* operator new[](size_t n, std::align_val_t al) { return CountedNewAligned(n, al); }
void operator delete(void* p) noexcept { __libc_free(p); }
void operator delete[](void* p) noexcept { __libc_free(p); }
void operator delete(void* p, size_t) noexcept { __libc_free(p); }
void operator delete[](void* p, size_t) noexcept { __libc_free(p); }
void operator delete(void* p, std::align_val_t) noexcept { __libc_free(p); }
void operator delete[](void* p, std::align_val_t) noexcept { __libc_free(p); }
void operator delete(void* p, size_t, std::align_val_t) noexcept { __libc_free(p); }
void operator delete[](void* p, size_t, std::align_val_t) noexcept { __libc_free(p); }

namespace bandit {
namespace {

constexpr int kWarmupCalls = 3;

void SetCounters(benchmark::State& state, double flops_per_call, double bytes_per_call,
                 uint64_t allocations) {
  const double calls = static_cast<double>(state.iterations());
  state.counters["GFLOPS"] = benchmark::Counter(calls * flops_per_call * 1e-9,
                                                benchmark::Counter::kIsRate);
  state.counters["GBps"] = benchmark::Counter(calls * bytes_per_call * 1e-9,
                                              benchmark::Counter::kIsRate);
  state.counters["allocs_per_call"] = static_cast<double>(allocations) / calls;
  state.counters["state_MiB"] = bytes_per_call / (1 << 20);
}

// ---- Machine limits ----

void BM_GemmPeak(benchmark::State& state) {
  constexpr int n = 512;
  const Eigen::MatrixXd a = Eigen::MatrixXd::Random(n, n);
  const Eigen::MatrixXd b = Eigen::MatrixXd::Random(n, n);
  Eigen::MatrixXd c(n, n);
  for (auto _ : state) {
    c.noalias() = a * b;
    benchmark::DoNotOptimize(c.data());
    benchmark::ClobberMemory();
  }
  const double flops = 2.0 * n * n * n;
  state.counters["GFLOPS"] = benchmark::Counter(static_cast<double>(state.iterations()) * flops * 1e-9,
                                                benchmark::Counter::kIsRate);
}
BENCHMARK(BM_GemmPeak)->MinTime(0.5)->Unit(benchmark::kMillisecond);

void BM_MemoryBandwidth(benchmark::State& state) {
  constexpr size_t kBytes = size_t{256} << 20;
  std::vector<char> src(kBytes, 1), dst(kBytes, 2);  // touched, so the pages exist
  for (auto _ : state) {
    std::memcpy(dst.data(), src.data(), kBytes);
    benchmark::DoNotOptimize(dst.data());
    benchmark::ClobberMemory();
  }
  state.counters["GBps"] = benchmark::Counter(
      static_cast<double>(state.iterations()) * 2.0 * kBytes * 1e-9, benchmark::Counter::kIsRate);
}
BENCHMARK(BM_MemoryBandwidth)->MinTime(1.0)->Unit(benchmark::kMillisecond);

// ---- Candidate sets ----

// K posteriors of dimension d with some data in them, each in its own allocations (as in the
// server, where arms are separate snapshots), plus one shared context column. Built once per
// (K, d) and reused by every benchmark of that shape.
struct Arms {
  std::vector<std::unique_ptr<Posterior>> owned;
  std::vector<const Posterior*> posteriors;
  Eigen::MatrixXd features;

  Candidates candidates() const {
    return Candidates{features, std::span<const Posterior* const>(posteriors), 0};
  }
};

const Arms& GetArms(int k, int d) {
  static auto* cache = new std::map<std::pair<int, int>, std::unique_ptr<Arms>>();
  auto& slot = (*cache)[{k, d}];
  if (slot == nullptr) {
    slot = std::make_unique<Arms>();
    Rng rng(static_cast<uint64_t>(k) * 1000 + d);
    Eigen::VectorXd x(d);
    for (int arm = 0; arm < k; ++arm) {
      auto p = std::make_unique<Posterior>(d, PosteriorOptions{});
      for (int i = 0; i < 4; ++i) {
        for (int j = 0; j < d; ++j) x(j) = rng.Normal();
        p->Update(x, rng.Normal());
      }
      slot->posteriors.push_back(p.get());
      slot->owned.push_back(std::move(p));
    }
    slot->features.resize(d, 1);
    for (int j = 0; j < d; ++j) slot->features(j, 0) = rng.Normal();
  }
  return *slot;
}

double ScoringFlops(int k, int d) { return static_cast<double>(k) * (2.0 * d * d + 2.0 * d); }
double ScoringBytes(int k, int d) { return static_cast<double>(k) * 8.0 * (1.0 * d * d + d); }

void BM_ScoreCandidates(benchmark::State& state) {
  const int k = static_cast<int>(state.range(0));
  const int d = static_cast<int>(state.range(1));
  const Arms& arms = GetArms(k, d);
  const Candidates candidates = arms.candidates();
  std::vector<double> means, sds;
  for (int i = 0; i < kWarmupCalls; ++i) ScoreCandidates(candidates, &means, &sds);
  const uint64_t before = g_allocations.load(std::memory_order_relaxed);
  for (auto _ : state) {
    ScoreCandidates(candidates, &means, &sds);
    benchmark::DoNotOptimize(means.data());
    benchmark::DoNotOptimize(sds.data());
    benchmark::ClobberMemory();
  }
  const uint64_t allocations = g_allocations.load(std::memory_order_relaxed) - before;
  SetCounters(state, ScoringFlops(k, d), ScoringBytes(k, d), allocations);
}

// ranked: Choose's partial-sort bound (0 = the full ranking sorted; 1 = what a server Choose
// with top_n 1 asks for).
void BM_Choose(benchmark::State& state, PolicyKind kind, int ranked) {
  const int k = static_cast<int>(state.range(0));
  const int d = static_cast<int>(state.range(1));
  const Arms& arms = GetArms(k, d);
  const Candidates candidates = arms.candidates();
  PolicyConfig config;
  config.kind = kind;
  const std::unique_ptr<Policy> policy = MakePolicy(config);
  Rng rng(42);
  Decision decision;
  for (int i = 0; i < kWarmupCalls; ++i) policy->Choose(candidates, rng, &decision, ranked);
  const uint64_t before = g_allocations.load(std::memory_order_relaxed);
  for (auto _ : state) {
    policy->Choose(candidates, rng, &decision, ranked);
    benchmark::DoNotOptimize(decision.chosen);
    benchmark::ClobberMemory();
  }
  const uint64_t allocations = g_allocations.load(std::memory_order_relaxed) - before;
  SetCounters(state, ScoringFlops(k, d), ScoringBytes(k, d), allocations);
}

void BM_Update(benchmark::State& state) {
  const int d = static_cast<int>(state.range(0));
  constexpr int kPool = 1024;
  Rng rng(7);
  Eigen::MatrixXd xs(d, kPool);
  Eigen::VectorXd rs(kPool);
  for (int i = 0; i < kPool; ++i) {
    for (int j = 0; j < d; ++j) xs(j, i) = rng.Normal();
    rs(i) = rng.Normal();
  }
  Posterior p(d, PosteriorOptions{});
  // Warm up past one refactorisation so any lazily sized workspace exists.
  int i = 0;
  for (; i < Posterior::kRefactorInterval + kWarmupCalls; ++i) {
    p.Update(xs.col(i % kPool), rs(i % kPool));
  }
  const uint64_t before = g_allocations.load(std::memory_order_relaxed);
  for (auto _ : state) {
    p.Update(xs.col(i % kPool), rs(i % kPool));
    ++i;
    benchmark::ClobberMemory();
  }
  const uint64_t allocations = g_allocations.load(std::memory_order_relaxed) - before;
  SetCounters(state, 8.0 * d * d, 8.0 * 2.0 * d * d, allocations);
}

// Update with exponential forgetting as in serving: every event is newer than the last, arriving
// 100 per second against a one-hour half-life. Same nominal counts as BM_Update (the O(d^3)
// refactorisation when the reference time advances is not counted).
void BM_UpdateForgetting(benchmark::State& state) {
  const int d = static_cast<int>(state.range(0));
  constexpr int kPool = 1024;
  constexpr double kHalfLife = 3600.0;
  constexpr double kDt = 0.01;
  Rng rng(8);
  Eigen::MatrixXd xs(d, kPool);
  Eigen::VectorXd rs(kPool);
  for (int i = 0; i < kPool; ++i) {
    for (int j = 0; j < d; ++j) xs(j, i) = rng.Normal();
    rs(i) = rng.Normal();
  }
  Posterior p(d, PosteriorOptions{.forgetting_half_life = kHalfLife});
  int i = 0;
  double t = 0.0;
  for (; i < Posterior::kRefactorInterval + kWarmupCalls; ++i, t += kDt) {
    p.Update(xs.col(i % kPool), rs(i % kPool), 1.0, t);
  }
  const uint64_t before = g_allocations.load(std::memory_order_relaxed);
  for (auto _ : state) {
    p.Update(xs.col(i % kPool), rs(i % kPool), 1.0, t);
    ++i;
    t += kDt;
    benchmark::ClobberMemory();
  }
  const uint64_t allocations = g_allocations.load(std::memory_order_relaxed) - before;
  SetCounters(state, 8.0 * d * d, 8.0 * 2.0 * d * d, allocations);
}

constexpr int kKs[] = {10, 100, 1000};
constexpr int kDims[] = {8, 32, 128};

void RegisterAll() {
  for (int k : kKs) {
    for (int d : kDims) {
      benchmark::RegisterBenchmark("BM_ScoreCandidates", BM_ScoreCandidates)->Args({k, d});
    }
  }
  for (const auto& [name, kind] :
       {std::pair{"linucb", PolicyKind::kLinUcb}, std::pair{"linear_ts", PolicyKind::kLinearTs}}) {
    for (int k : kKs) {
      for (int d : kDims) {
        benchmark::RegisterBenchmark(("BM_Choose/" + std::string(name)).c_str(), BM_Choose, kind,
                                     0)
            ->Args({k, d});
      }
    }
    // The shape of issue 9's first serving measurement (Choose K = 20, d = 16).
    benchmark::RegisterBenchmark(("BM_Choose/" + std::string(name)).c_str(), BM_Choose, kind, 0)
        ->Args({20, 16});
    // As the server calls it for top_n 1 (server_load's Choose): only the best entry ranked.
    for (const auto& [k, d] : {std::pair{100, 32}, std::pair{20, 16}}) {
      benchmark::RegisterBenchmark(("BM_ChooseTop1/" + std::string(name)).c_str(), BM_Choose,
                                   kind, 1)
          ->Args({k, d});
    }
  }
  for (int d : kDims) benchmark::RegisterBenchmark("BM_Update", BM_Update)->Arg(d);
  for (int d : kDims) {
    benchmark::RegisterBenchmark("BM_UpdateForgetting", BM_UpdateForgetting)->Arg(d);
  }
}

// ---- Summary ----

struct Result {
  std::string name;
  double ns_per_call = 0;
  double gflops = 0;
  double gbps = 0;
  double allocs_per_call = 0;
  double state_bytes = 0;
};

// Prints as the console reporter does, and keeps the figures for the summary.
class SummaryReporter : public benchmark::ConsoleReporter {
 public:
  void ReportRuns(const std::vector<Run>& runs) override {
    benchmark::ConsoleReporter::ReportRuns(runs);
    for (const Run& run : runs) {
      if (run.run_type != Run::RT_Iteration || run.error_occurred) continue;
      Result r;
      r.name = run.benchmark_name();
      // CPU time, like the rate counters: on a shared machine wall time includes waiting.
      r.ns_per_call = run.GetAdjustedCPUTime() *
                      (run.time_unit == benchmark::kMillisecond ? 1e6
                       : run.time_unit == benchmark::kMicrosecond ? 1e3 : 1.0);
      auto get = [&](const char* key) {
        auto it = run.counters.find(key);
        return it == run.counters.end() ? 0.0 : it->second.value;
      };
      r.gflops = get("GFLOPS");
      r.gbps = get("GBps");
      r.allocs_per_call = get("allocs_per_call");
      r.state_bytes = get("state_MiB") * (1 << 20);
      results_.push_back(r);
    }
  }
  const std::vector<Result>& results() const { return results_; }

 private:
  std::vector<Result> results_;
};

// Per-core share of the last-level cache that a kernel can count on. The L3 size the OS reports
// on a VM can be the whole socket's; a core of a server CPU sees one complex's L3, so cap at
// 32 MiB. BANDIT_BENCH_CACHE_BYTES overrides.
double CacheBytes() {
  if (const char* env = std::getenv("BANDIT_BENCH_CACHE_BYTES"); env != nullptr && *env != '\0') {
    return std::atof(env);
  }
  long l3 = sysconf(_SC_LEVEL3_CACHE_SIZE);
  if (l3 <= 0) l3 = sysconf(_SC_LEVEL2_CACHE_SIZE);
  if (l3 <= 0) l3 = 8 << 20;
  return std::min<double>(static_cast<double>(l3), 32.0 * (1 << 20));
}

// d >= 32 and K >= 100, from the name "<bench>/K/d".
bool InTargetRange(const std::string& name) {
  int k = 0, d = 0;
  const size_t slash2 = name.rfind('/');
  if (slash2 == std::string::npos) return false;
  const size_t slash1 = name.rfind('/', slash2 - 1);
  if (slash1 == std::string::npos) return false;
  k = std::atoi(name.c_str() + slash1 + 1);
  d = std::atoi(name.c_str() + slash2 + 1);
  return d >= 32 && k >= 100;
}

void PrintSummary(const std::vector<Result>& results) {
  double peak = 0, bandwidth = 0;
  for (const Result& r : results) {
    if (r.name.rfind("BM_GemmPeak", 0) == 0) peak = std::max(peak, r.gflops);
    if (r.name.rfind("BM_MemoryBandwidth", 0) == 0) bandwidth = std::max(bandwidth, r.gbps);
  }
  const double cache = CacheBytes();
  std::printf("\nSummary (same run): GEMM peak %.2f GFLOP/s, copy bandwidth %.2f GB/s, "
              "cache assumed %.1f MiB\n",
              peak, bandwidth, cache / (1 << 20));
  std::printf("%-32s %11s %9s %7s %9s %7s %8s %7s  %s\n", "kernel", "cpu ns/call", "GFLOP/s",
              "%peak", "GB/s", "%bw", "allocs", "regime", "target");
  int failures = 0, allocating = 0;
  for (const Result& r : results) {
    if (r.name.rfind("BM_GemmPeak", 0) == 0 || r.name.rfind("BM_MemoryBandwidth", 0) == 0) continue;
    const bool fits = r.state_bytes <= cache;
    const double pct_peak = peak > 0 ? 100.0 * r.gflops / peak : 0.0;
    const double pct_bw = bandwidth > 0 ? 100.0 * r.gbps / bandwidth : 0.0;
    std::string target = "-";
    const bool scoring = r.name.rfind("BM_Update", 0) != 0;
    if (scoring && InTargetRange(r.name)) {
      const bool met = fits ? pct_peak >= 25.0 : pct_bw >= 50.0;
      target = std::string(fits ? ">=25% peak " : ">=50% bw ") + (met ? "met" : "MISSED");
      if (!met) ++failures;
    }
    if (r.allocs_per_call != 0.0) ++allocating;
    std::printf("%-32s %11.1f %9.2f %6.1f%% %9.2f %6.1f%% %8.4f %7s  %s\n", r.name.c_str(),
                r.ns_per_call, r.gflops, pct_peak, r.gbps, pct_bw, r.allocs_per_call,
                fits ? "cache" : "memory", target.c_str());
  }
  std::printf("targets missed: %d; kernels allocating after warm-up: %d\n", failures, allocating);
}

}  // namespace
}  // namespace bandit

int main(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  bandit::RegisterAll();
  bandit::SummaryReporter reporter;
  benchmark::RunSpecifiedBenchmarks(&reporter);
  bandit::PrintSummary(reporter.results());
  benchmark::Shutdown();
  return 0;
}

// ---- Linear TS propensity ----
// ProbabilityOfMax alone over K nearly exchangeable arms (means 0.1 N(0, 1), sds in [0.5, 1.5]):
// every arm is active in every integral, the most expensive realistic case. Cycles k over the
// arms so the time is the average over the arms.
namespace bandit {
namespace {
void BM_ProbabilityOfMax(benchmark::State& state) {
  const int n = static_cast<int>(state.range(0));
  Rng rng(5);
  std::vector<double> means(n), sds(n);
  for (int j = 0; j < n; ++j) {
    means[j] = 0.1 * rng.Normal();
    sds[j] = 0.5 + rng.Uniform();
  }
  for (int i = 0; i < kWarmupCalls; ++i) benchmark::DoNotOptimize(ProbabilityOfMax(means, sds, i % n));
  const uint64_t before = g_allocations.load(std::memory_order_relaxed);
  int k = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(ProbabilityOfMax(means, sds, k));
    k = k + 1 == n ? 0 : k + 1;
  }
  const uint64_t allocations = g_allocations.load(std::memory_order_relaxed) - before;
  state.counters["allocs_per_call"] = static_cast<double>(allocations) / state.iterations();
}
BENCHMARK(BM_ProbabilityOfMax)->Arg(5)->Arg(34)->Arg(100)->Arg(1000);

// All K probabilities at once (the LinTS full distribution that offline replay needs), same
// arms as BM_ProbabilityOfMax: compare with K times its per-arm time.
void BM_ProbabilitiesOfMax(benchmark::State& state) {
  const int n = static_cast<int>(state.range(0));
  Rng rng(5);
  std::vector<double> means(n), sds(n), out(n);
  for (int j = 0; j < n; ++j) {
    means[j] = 0.1 * rng.Normal();
    sds[j] = 0.5 + rng.Uniform();
  }
  for (int i = 0; i < 10; ++i) ProbabilitiesOfMax(means, sds, out);
  const uint64_t before = g_allocations.load(std::memory_order_relaxed);
  for (auto _ : state) {
    ProbabilitiesOfMax(means, sds, out);
    benchmark::DoNotOptimize(out.data());
    benchmark::ClobberMemory();
  }
  const uint64_t allocations = g_allocations.load(std::memory_order_relaxed) - before;
  state.counters["allocs_per_call"] = static_cast<double>(allocations) / state.iterations();
}
BENCHMARK(BM_ProbabilitiesOfMax)->Arg(5)->Arg(34)->Arg(100)->Arg(1000);
}  // namespace
}  // namespace bandit
