// Offline replay throughput on OBD-shaped rows (34 items, 4 categorical user features, 34
// affinities; x = 1 + 24 hashed + 34 = 59 dims): parsing alone, and parsing + replay of one
// LinUCB target (plus the logged / uniform baselines), single pass and with the doubly robust
// model's second pass. items_per_second is rows/s.
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>

#include <benchmark/benchmark.h>

#include "bandit/random.h"
#include "replay/obd_reader.h"
#include "replay/replay.h"

namespace {

constexpr int kRows = 50000;
constexpr int kItems = 34;

// Writes a synthetic OBD-shaped log (and its item_context.csv) once per process.
const std::string& SyntheticLog() {
  static const std::string path = [] {
    const auto dir = std::filesystem::temp_directory_path() / "replay_bench_obd";
    std::filesystem::create_directories(dir);
    {
      std::ofstream items(dir / "item_context.csv");
      items << ",item_id,item_feature_0,item_feature_1,item_feature_2,item_feature_3\n";
      for (int i = 0; i < kItems; ++i) {
        items << i << "," << i << "," << (i - 17) / 10.0 << ",c" << i % 5 << ",d" << i % 3
              << ",e" << i % 2 << "\n";
      }
    }
    std::ofstream log(dir / "men.csv");
    log << ",timestamp,item_id,position,click,propensity_score";
    for (int j = 0; j < 4; ++j) log << ",user_feature_" << j;
    for (int j = 0; j < kItems; ++j) log << ",user-item_affinity_" << j;
    log << "\n";
    bandit::Rng rng(1);
    for (int r = 0; r < kRows; ++r) {
      log << r << ",2019-11-24 00:" << (r / 60) % 60 / 10 << (r / 60) % 10 << ":" << (r % 60) / 10
          << r % 10 << ".123456+00:00," << rng.Below(kItems) << "," << 1 + rng.Below(3) << ","
          << (rng.Uniform() < 0.005 ? 1 : 0) << "," << 0.01 + 0.05 * rng.Uniform();
      for (int j = 0; j < 4; ++j) {
        log << ",cef3390ed299c09874189c38777767" << j << rng.Below(6);
      }
      for (int j = 0; j < kItems; ++j) log << "," << (rng.Uniform() < 0.05 ? "1.0" : "0.0");
      log << "\n";
    }
    return (dir / "men.csv").string();
  }();
  return path;
}

void BM_ObdParse(benchmark::State& state) {
  const std::string& path = SyntheticLog();
  int64_t rows = 0;
  for (auto _ : state) {
    auto reader = bandit::replay::ObdReader::Open(path, {});
    if (!reader.ok()) {
      state.SkipWithError(std::string(reader.status().message()).c_str());
      return;
    }
    bandit::replay::LoggedEvent e;
    while (*(*reader)->Next(&e)) ++rows;
    benchmark::DoNotOptimize(e.context.data());
  }
  state.SetItemsProcessed(rows);
}
BENCHMARK(BM_ObdParse)->Unit(benchmark::kMillisecond);

void BM_ReplayLinUcb(benchmark::State& state) {
  const std::string& path = SyntheticLog();
  bandit::replay::ReplayOptions options;
  options.targets.push_back(*bandit::replay::ParseReplayTarget("linucb:alpha=1"));
  options.doubly_robust = state.range(0) != 0;
  int64_t rows = 0;
  for (auto _ : state) {
    auto reader = bandit::replay::ObdReader::Open(path, {});
    auto result = bandit::replay::Replay(**reader, options);
    if (!result.ok()) {
      state.SkipWithError(std::string(result.status().message()).c_str());
      return;
    }
    rows += result->events;
  }
  state.SetItemsProcessed(rows);
  state.SetLabel(options.doubly_robust ? "dim 59, 34 arms, DR (2 passes)"
                                       : "dim 59, 34 arms, 1 pass");
}
BENCHMARK(BM_ReplayLinUcb)->Arg(0)->Arg(1)->Unit(benchmark::kMillisecond)->Iterations(1);

}  // namespace

BENCHMARK_MAIN();
