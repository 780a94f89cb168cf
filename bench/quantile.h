// Latency quantiles for the in-process tools of bench/ (scale_bench, regret_bench):
// one definition, so their p50 / p99 figures mean the same thing.
#ifndef BENCH_QUANTILE_H_
#define BENCH_QUANTILE_H_

#include <algorithm>
#include <chrono>
#include <cstddef>
#include <vector>

namespace bench {

// The q-quantile (0 <= q <= 1) of `v` as the element at rank floor(q n) of the sorted values
// (the largest for q = 1); 0 for no values. Takes a copy: callers keep their order.
inline double Quantile(std::vector<double> v, double q) {
  if (v.empty()) return 0.0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, static_cast<size_t>(q * static_cast<double>(v.size())))];
}

// A duration in microseconds, as a double.
template <typename Rep, typename Period>
double Micros(std::chrono::duration<Rep, Period> d) {
  return std::chrono::duration<double, std::micro>(d).count();
}

}  // namespace bench

#endif  // BENCH_QUANTILE_H_
