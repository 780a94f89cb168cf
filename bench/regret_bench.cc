// Cost of the regret estimate on a loaded server, in process (BanditCore, no gRPC): a LinUCB
// model with a full regret reservoir (--warm decisions, rewarded) takes Choose + Reward load
// from --load_threads threads while, per phase, a "scraper" thread every --scrape_ms either
//   none      does nothing (Choose latency baseline);
//   rescore   calls GetRegret forcing a re-score (what each /metrics scrape did before: one
//             GetRegret per model, which re-scored whenever the last estimate was over 1 s old
//             or 1% of the decisions behind, i.e. at every 15 s scrape under traffic);
//   scrape    renders /metrics (MetricsExporter::Render: the last estimate, re-scored in the
//             background at most every 10 s).
// Prints per phase the scraper call's p50 / max and the Choose p50 / p99, and the ratios.
// Not a test: run build/bench/regret_bench (about 4 x --phase_s seconds plus the warm-up).
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <memory>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "bandit/v1/bandit.pb.h"
#include "bench/quantile.h"
#include "server/bandit_core.h"
#include "server/config.h"
#include "server/metrics.h"
#include "server/reports.h"

ABSL_FLAG(int, arm_pool, 200, "arms of the model");
ABSL_FLAG(int, k, 20, "candidates per Choose");
ABSL_FLAG(int, context_dim, 32, "dense context features");
ABSL_FLAG(int, warm, 20000, "decisions (all rewarded) before the phases");
ABSL_FLAG(int, phase_s, 15, "seconds per phase");
ABSL_FLAG(int, scrape_ms, 500, "scraper period");
ABSL_FLAG(int, load_threads, 1, "Choose + Reward threads");
ABSL_FLAG(std::string, data_dir, "/tmp/regret_bench", "RocksDB directory (wiped)");

namespace {

using Clock = std::chrono::steady_clock;

using bench::Micros;
using bench::Quantile;

struct Load {
  server::BanditCore* core;
  int arm_pool, k, dim;
  // One Choose (and a Reward for 30% of them); its Choose latency in us.
  double Step(std::mt19937_64& rng, int64_t id) const {
    bandit::v1::ChooseRequest req;
    req.set_model("m");
    req.set_event_id("e" + std::to_string(id));
    std::normal_distribution<double> n(0.0, 1.0);
    for (int j = 0; j < dim; ++j) req.mutable_context()->add_dense(n(rng));
    std::uniform_int_distribution<int> arm(0, arm_pool - 1);
    const int first = arm(rng);
    for (int c = 0; c < k; ++c) {
      req.add_candidates()->set_arm_id("a" + std::to_string((first + c) % arm_pool));
    }
    bandit::v1::ChooseResponse resp;
    const Clock::time_point t0 = Clock::now();
    const absl::Status s = core->decisions().Choose(req, &resp);
    const double us = Micros(Clock::now() - t0);
    if (s.ok() && std::uniform_real_distribution<double>(0, 1)(rng) < 0.3) {
      bandit::v1::RewardRequest r;
      r.set_event_id(resp.event_id());
      r.set_reward(std::bernoulli_distribution(0.5)(rng) ? 1.0 : 0.0);
      (void)core->rewards().Reward(r);
    }
    return us;
  }
};

struct PhaseResult {
  double scrape_p50 = 0, scrape_max = 0, choose_p50 = 0, choose_p99 = 0;
  int scrapes = 0;
  int64_t chooses = 0;
};

}  // namespace

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  const std::string dir = absl::GetFlag(FLAGS_data_dir);
  std::system(("rm -rf '" + dir + "'").c_str());
  bandit::server::v1::ServerConfig config;
  config.set_data_dir(dir);
  server::ApplyConfigDefaults(&config);
  absl::StatusOr<std::unique_ptr<server::BanditCore>> created = server::BanditCore::Create(config);
  if (!created.ok()) {
    std::fprintf(stderr, "regret_bench: %s\n", created.status().ToString().c_str());
    return 1;
  }
  server::BanditCore* core = created->get();
  bandit::v1::CreateModelRequest create;
  create.mutable_spec()->set_name("m");
  create.mutable_spec()->set_policy(bandit::v1::LINUCB);
  create.mutable_spec()->set_context_dim(absl::GetFlag(FLAGS_context_dim));
  create.mutable_spec()->mutable_reward_window()->set_seconds(3600);
  if (absl::StatusOr<bandit::v1::Model> m = core->admin().CreateModel(create); !m.ok()) {
    std::fprintf(stderr, "regret_bench: %s\n", m.status().ToString().c_str());
    return 1;
  }
  const Load load{core, absl::GetFlag(FLAGS_arm_pool), absl::GetFlag(FLAGS_k),
                  absl::GetFlag(FLAGS_context_dim)};
  std::atomic<int64_t> next_id{0};
  {
    std::mt19937_64 rng(1);
    for (int i = 0; i < absl::GetFlag(FLAGS_warm); ++i) load.Step(rng, next_id++);
    (void)core->Drain();
  }
  server::MetricsExporter exporter(core);
  bandit::v1::GetRegretRequest regret_req;
  regret_req.set_model("m");
  (void)exporter.Render();  // the model's first estimate (a fresh exporter has none to reuse)

  auto run_phase = [&](const char* name, int kind) {
    std::atomic<bool> stop{false};
    std::vector<std::vector<double>> choose(absl::GetFlag(FLAGS_load_threads));
    std::vector<std::thread> workers;
    for (size_t t = 0; t < choose.size(); ++t) {
      workers.emplace_back([&, t] {
        std::mt19937_64 rng(100 + t);
        while (!stop.load()) choose[t].push_back(load.Step(rng, next_id++));
      });
    }
    std::vector<double> scrape;
    const Clock::time_point end = Clock::now() + std::chrono::seconds(absl::GetFlag(FLAGS_phase_s));
    while (Clock::now() < end) {
      const Clock::time_point t0 = Clock::now();
      if (kind == 1) {
        // Forced re-score: what the old scrape's GetRegret did once its estimate was stale.
        (void)core->reports().GetRegret(regret_req,
                                        server::RegretReuse{.max_age_us = 0,
                                                            .max_behind_fraction = 0.0});
      } else if (kind == 2) {
        (void)exporter.Render();
      }
      if (kind != 0) scrape.push_back(Micros(Clock::now() - t0));
      std::this_thread::sleep_until(t0 + std::chrono::milliseconds(absl::GetFlag(FLAGS_scrape_ms)));
    }
    stop = true;
    for (std::thread& w : workers) w.join();
    std::vector<double> all;
    for (const auto& v : choose) all.insert(all.end(), v.begin(), v.end());
    PhaseResult r;
    r.scrapes = static_cast<int>(scrape.size());
    r.scrape_p50 = Quantile(scrape, 0.5);
    r.scrape_max = scrape.empty() ? 0.0 : *std::max_element(scrape.begin(), scrape.end());
    r.choose_p50 = Quantile(all, 0.5);
    r.choose_p99 = Quantile(all, 0.99);
    r.chooses = static_cast<int64_t>(all.size());
    std::printf("%-8s scraper calls %3d: p50 %10.0f us, max %10.0f us | Choose %7lld: p50 %6.0f us, "
                "p99 %7.0f us\n",
                name, r.scrapes, r.scrape_p50, r.scrape_max, static_cast<long long>(r.chooses),
                r.choose_p50, r.choose_p99);
    std::fflush(stdout);
    return r;
  };
  std::printf("regret_bench: %d arms, K %d, d %d, %d warm decisions, %d load thread(s), a scraper "
              "call every %d ms, %d s per phase\n",
              load.arm_pool, load.k, load.dim, absl::GetFlag(FLAGS_warm),
              absl::GetFlag(FLAGS_load_threads), absl::GetFlag(FLAGS_scrape_ms),
              absl::GetFlag(FLAGS_phase_s));
  const PhaseResult none = run_phase("none", 0);
  const PhaseResult rescore = run_phase("rescore", 1);
  const PhaseResult scrape = run_phase("scrape", 2);
  std::printf("scrape p50 / re-scoring GetRegret p50: x%.4f (max x%.4f)\n",
              scrape.scrape_p50 / rescore.scrape_p50, scrape.scrape_max / rescore.scrape_max);
  std::printf("Choose p99 with re-scoring / without scraper: x%.2f; with the new scrape: x%.2f\n",
              rescore.choose_p99 / none.choose_p99, scrape.choose_p99 / none.choose_p99);
  std::printf("Choose throughput with re-scoring / without: x%.2f; with the new scrape: x%.2f\n",
              static_cast<double>(rescore.chooses) / static_cast<double>(none.chooses),
              static_cast<double>(scrape.chooses) / static_cast<double>(none.chooses));
  exporter.Stop();
  core->Shutdown();
  std::system(("rm -rf '" + dir + "'").c_str());
  return 0;
}
