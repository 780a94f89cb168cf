// Scale benchmark of the serving core (in process, no gRPC: both sides of each ratio pay the
// same RPC cost, which this leaves out): a model with a million arms against one with a thousand,
// and a store holding millions of pending decisions against an empty one.
//
//   arms phase:    two models in one store, `--small_arms` and `--arms` arms (d = 16: 15 dense
//                  features + bias), posteriors written straight into RocksDB; Choose with
//                  `--candidates` random candidates on each, calls interleaved so that the
//                  machine's noise hits both alike; reports p50/p99 and their ratio, RSS against
//                  the arm-cache capacity, bytes per arm on disk and in cache against the floor
//                  d(d+1)/2 + 2d doubles, and the time to reopen the directory (restart).
//   pending phase: two stores with the same small model, one with `--pending` pending decisions
//                  (deadlines spread over `--window_s`, as a one-hour window at 1,400 decisions/s
//                  leaves them), one with none; interleaved Choose latency ratio; then the expiry
//                  sweep: the clock (a ManualClock) is advanced in steps and every decision due
//                  is expired and learned; its rate must exceed the arrival rate that filled it.
//
// Usage: build/bench/scale_bench [--arms=1000000] [--pending=5000000] [--dir=/tmp/scale_bench]
// Prints figures; not a test. Takes a few minutes and a few GB of disk at the defaults.
#include <signal.h>
#include <spawn.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/str_cat.h"
#include "bandit/posterior.h"
#include "bandit/random.h"
#include "bandit/server/v1/server_config.pb.h"
#include "bandit/v1/bandit.pb.h"
#include "server/bandit_core.h"
#include "server/clock.h"
#include "bench/quantile.h"
#include "server/config.h"
#include "server/decisions.h"
#include "server/model_admin.h"
#include "server/reports.h"
#include "storage/store.h"

ABSL_FLAG(int64_t, arms, 1000000, "arms of the big model");
ABSL_FLAG(int64_t, small_arms, 1000, "arms of the small model");
ABSL_FLAG(int, candidates, 100, "candidates per Choose");
ABSL_FLAG(int, calls, 20000, "Choose calls per model and phase (after warm-up)");
ABSL_FLAG(int64_t, pending, 5000000, "pending decisions in the pending phase");
ABSL_FLAG(int64_t, window_s, 3600, "reward window the pending decisions' deadlines spread over");
ABSL_FLAG(int64_t, arm_cache_capacity, 100000, "ServerConfig.arm_cache_capacity");
ABSL_FLAG(std::string, dir, "/tmp/scale_bench", "scratch directory (removed first)");
ABSL_FLAG(bool, skip_arms, false, "skip the arms phase");
ABSL_FLAG(bool, skip_pending, false, "skip the pending phase");
ABSL_FLAG(int64_t, block_cache_mb, 64, "ServerConfig.block_cache_mb");
ABSL_FLAG(int64_t, crash_rewrites, 200000,
          "arms the crashing writer rewrites before its SIGKILL (restart after a crash)");
ABSL_FLAG(std::string, crash_writer, "",
          "internal: rewrite --crash_rewrites arms of the big model in this directory, then "
          "SIGKILL itself");

namespace {

constexpr int kContextDim = 15;  // + bias = d 16
constexpr int kDim = kContextDim + 1;

using Micros = std::chrono::duration<double, std::micro>;
double Seconds(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

int64_t RssKb() {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("VmRSS:", 0) == 0) return std::stoll(line.substr(6));
  }
  return -1;
}

int64_t FilesBytes(const std::string& dir, const std::string& ext) {
  int64_t total = 0;
  for (const auto& e : std::filesystem::directory_iterator(dir)) {
    if (e.is_regular_file() && e.path().extension() == ext) {
      total += static_cast<int64_t>(e.file_size());
    }
  }
  return total;
}

int64_t DirBytes(const std::string& dir) {
  int64_t total = 0;
  for (const auto& e : std::filesystem::recursive_directory_iterator(dir)) {
    if (e.is_regular_file()) total += static_cast<int64_t>(e.file_size());
  }
  return total;
}

void Check(const absl::Status& s, const char* what) {
  if (!s.ok()) {
    std::fprintf(stderr, "scale_bench: %s: %s\n", what, s.ToString().c_str());
    std::exit(1);
  }
}

bandit::server::v1::ServerConfig Config(const std::string& dir) {
  bandit::server::v1::ServerConfig config;
  config.set_data_dir(dir);
  config.set_arm_cache_capacity(absl::GetFlag(FLAGS_arm_cache_capacity));
  config.set_block_cache_mb(static_cast<int32_t>(absl::GetFlag(FLAGS_block_cache_mb)));
  server::ApplyConfigDefaults(&config);
  return config;
}

std::unique_ptr<server::BanditCore> Open(const std::string& dir, const server::ManualClock& clock,
                                         double* seconds = nullptr) {
  const auto t0 = std::chrono::steady_clock::now();
  absl::StatusOr<std::unique_ptr<server::BanditCore>> core =
      server::BanditCore::Create(Config(dir), clock.AsClock());
  Check(core.status(), "open");
  if (seconds != nullptr) *seconds = Seconds(t0);
  return *std::move(core);
}

void CreateModel(server::BanditCore& core, const std::string& name, int64_t window_s) {
  bandit::v1::CreateModelRequest req;
  req.mutable_spec()->set_name(name);
  req.mutable_spec()->set_context_dim(kContextDim);
  req.mutable_spec()->mutable_reward_window()->set_seconds(window_s);
  req.mutable_spec()->set_max_candidates(1000);
  Check(core.admin().CreateModel(req).status(), "create model");
}

// Writes `n` trained posteriors for arms a0..a{n-1} of `model` (64 variants, cycled, shifted by
// `variant_offset`) straight into the store, with the arm count, as a long-running model would
// have them.
void WriteArms(storage::Store& store, const std::string& model, int64_t n,
               int variant_offset = 0) {
  absl::StatusOr<std::optional<storage::StoredModel>> m = store.GetModel(model);
  Check(m.status(), "get model");
  const uint64_t id = (*m)->model_id();
  std::vector<bandit::Posterior> variants;
  bandit::Rng rng(11);
  Eigen::VectorXd x(kDim);
  for (int v = 0; v < 64; ++v) {
    bandit::Posterior p(kDim, bandit::PosteriorOptions{});
    for (int i = 0; i < 20; ++i) {
      for (int j = 0; j < kDim; ++j) x(j) = j == 0 ? 1.0 : rng.Normal() / 4;
      p.Update(x, rng.Uniform() < 0.1 ? 1.0 : 0.0);
    }
    variants.push_back(std::move(p));
  }
  for (int64_t begin = 0; begin < n; begin += 20000) {
    storage::Batch batch = store.NewBatch();
    for (int64_t i = begin; i < std::min(n, begin + 20000); ++i) {
      batch.PutArm(id, absl::StrCat("a", i), variants[(i + variant_offset) % variants.size()]);
    }
    Check(store.Commit(batch), "write arms");
  }
  absl::StatusOr<storage::ModelCounters> c = store.GetCounters(id);
  Check(c.status(), "counters");
  c->set_stored_arms(n);
  storage::Batch batch = store.NewBatch();
  batch.PutCounters(id, *c);
  Check(store.Commit(batch), "write counters");
}

struct Caller {
  Caller(std::string m, int64_t n) : model(std::move(m)), arms(n) {}
  std::string model;
  int64_t arms;
  bandit::v1::ChooseRequest req;
  bandit::v1::ChooseResponse resp;
  std::vector<double> latencies_us;
  std::vector<uint64_t> picked;
};

void Call(server::BanditCore& core, Caller& c, bandit::Rng& rng, int candidates, bool record) {
  c.req.set_model(c.model);
  c.req.set_top_n(1);
  c.req.clear_candidates();
  // Distinct candidates (a repeated one is INVALID_ARGUMENT); K is far below the arm count.
  c.picked.clear();
  while (static_cast<int>(c.picked.size()) < candidates) {
    const uint64_t arm = rng.Below(c.arms);
    if (std::find(c.picked.begin(), c.picked.end(), arm) != c.picked.end()) continue;
    c.picked.push_back(arm);
    c.req.add_candidates()->set_arm_id(absl::StrCat("a", arm));
  }
  auto* dense = c.req.mutable_context()->mutable_dense();
  dense->Clear();
  for (int j = 0; j < kContextDim; ++j) dense->Add(rng.Normal() / 4);
  const auto t0 = std::chrono::steady_clock::now();
  absl::Status s = core.decisions().Choose(c.req, &c.resp);
  const double us = Micros(std::chrono::steady_clock::now() - t0).count();
  if (!s.ok() && !absl::IsAlreadyExists(s)) Check(s, "choose");
  if (record) c.latencies_us.push_back(us);
}

using bench::Quantile;

void Report(const Caller& a, const Caller& b, const char* label) {
  const double a50 = Quantile(a.latencies_us, 0.5), a99 = Quantile(a.latencies_us, 0.99);
  const double b50 = Quantile(b.latencies_us, 0.5), b99 = Quantile(b.latencies_us, 0.99);
  std::printf("  %-28s p50 %8.1f us  p99 %8.1f us\n", a.model.c_str(), a50, a99);
  std::printf("  %-28s p50 %8.1f us  p99 %8.1f us\n", b.model.c_str(), b50, b99);
  std::printf("  %s: p50 x%.2f  p99 x%.2f\n", label, b50 / a50, b99 / a99);
}

void ArmsPhase(const std::string& root) {
  const std::string dir = root + "/arms";
  const int64_t big = absl::GetFlag(FLAGS_arms), small = absl::GetFlag(FLAGS_small_arms);
  const int candidates = absl::GetFlag(FLAGS_candidates), calls = absl::GetFlag(FLAGS_calls);
  server::ManualClock clock(std::chrono::duration_cast<std::chrono::microseconds>(
                                std::chrono::system_clock::now().time_since_epoch())
                                .count());
  {
    std::unique_ptr<server::BanditCore> core = Open(dir, clock);
    CreateModel(*core, "small", 3600);
    CreateModel(*core, "big", 3600);
  }
  const auto t0 = std::chrono::steady_clock::now();
  {
    absl::StatusOr<std::unique_ptr<storage::Store>> store = storage::Store::Open({.path = dir});
    Check(store.status(), "open store");
    WriteArms(**store, "small", small);
    WriteArms(**store, "big", big);
  }
  const double write_s = Seconds(t0);
  const int64_t disk = DirBytes(dir);
  const double floor_bytes = 8.0 * (kDim * (kDim + 1) / 2 + 2 * kDim);
  std::printf("arms phase: %lld + %lld arms, d=%d, K=%d, %d calls each, arm cache %lld arms\n",
              static_cast<long long>(big), static_cast<long long>(small), kDim, candidates, calls,
              static_cast<long long>(absl::GetFlag(FLAGS_arm_cache_capacity)));
  std::printf("  written in %.1f s; on disk %.1f MB = %.0f bytes per arm (floor %.0f: x%.2f; "
              "before compaction, WAL included)\n",
              write_s, disk / 1e6, static_cast<double>(disk) / (big + small), floor_bytes,
              disk / (big + small) / floor_bytes);

  const int64_t rss_before = RssKb();
  // Restart after a crash: a child process rewrites --crash_rewrites arms (so the WAL holds as
  // much as max_total_wal_size lets it) and SIGKILLs itself; then the clean-close restart.
  {
    const std::string self = std::filesystem::read_symlink("/proc/self/exe");
    const std::string flag_dir = "--dir=" + root, flag_writer = "--crash_writer=" + dir;
    const std::string flag_n = absl::StrCat("--crash_rewrites=", absl::GetFlag(FLAGS_crash_rewrites));
    char* argv_child[] = {const_cast<char*>(self.c_str()), const_cast<char*>(flag_dir.c_str()),
                          const_cast<char*>(flag_writer.c_str()), const_cast<char*>(flag_n.c_str()),
                          nullptr};
    pid_t pid = -1;
    if (posix_spawn(&pid, self.c_str(), nullptr, nullptr, argv_child, environ) != 0) {
      std::fprintf(stderr, "scale_bench: cannot spawn the crash writer\n");
      std::exit(1);
    }
    int status = 0;
    waitpid(pid, &status, 0);
    if (!WIFSIGNALED(status) || WTERMSIG(status) != SIGKILL) {
      std::fprintf(stderr, "scale_bench: the crash writer did not die by SIGKILL (%d)\n", status);
      std::exit(1);
    }
    const int64_t wal = FilesBytes(dir, ".log");
    double crash_open_s = 0;
    std::unique_ptr<server::BanditCore> crashed = Open(dir, clock, &crash_open_s);
    std::printf("  restart after SIGKILL (%lld arms rewritten, %.1f MB of WAL): %.2f s to serving\n",
                static_cast<long long>(absl::GetFlag(FLAGS_crash_rewrites)), wal / 1e6,
                crash_open_s);
    const auto t_verify = std::chrono::steady_clock::now();
    std::optional<absl::Status> verified;
    while (!(verified = crashed->WaitForStorageVerification(absl::Seconds(1))).has_value()) {
    }
    std::printf("  background checksum pass: %s, %.1f s after serving began\n",
                verified->ToString().c_str(), Seconds(t_verify) + 0.0);
  }
  const int64_t wal_clean = FilesBytes(dir, ".log");
  double open_s = 0;
  std::unique_ptr<server::BanditCore> core = Open(dir, clock, &open_s);
  std::printf("  restart after a clean close on %.1f MB (%.1f MB of WAL): %.2f s to serving "
              "(open, restore, drain; the checksum pass runs in the background)\n",
              DirBytes(dir) / 1e6, wal_clean / 1e6, open_s);
  {
    const int64_t sst = FilesBytes(dir, ".sst");
    std::printf("  stored: %.1f MB of SST files = %.0f bytes per arm (floor %.0f: x%.2f; all "
                "column families, after compaction so far)\n",
                sst / 1e6, static_cast<double>(sst) / (big + small), floor_bytes,
                static_cast<double>(sst) / (big + small) / floor_bytes);
  }
  {
    // A restart no longer waits for a read of the directory, so the compactions the bulk write
    // and the crash writer left would run during the latency phase: let them finish first
    // (their effect on Choose is the compaction's, not the arm count's).
    const auto t_settle = std::chrono::steady_clock::now();
    while (core->store_stats().pending_compaction_bytes > 0 && Seconds(t_settle) < 600) {
      std::this_thread::sleep_for(std::chrono::seconds(1));
    }
    std::printf("  waited %.0f s for pending compactions (%.1f MB left); choose phase begins\n",
                Seconds(t_settle), core->store_stats().pending_compaction_bytes / 1e6);
  }
  Caller a{"small", small}, b{"big", big};
  bandit::Rng rng(5);
  for (int i = 0; i < 2000; ++i) {
    Call(*core, a, rng, candidates, false);
    Call(*core, b, rng, candidates, false);
  }
  for (int i = 0; i < calls; ++i) {
    Call(*core, a, rng, candidates, true);
    Call(*core, b, rng, candidates, true);
  }
  Check(core->Drain(), "drain");
  Report(a, b, "big vs small");
  const int64_t rss = RssKb();
  const server::ArmCache::Lookups lookups = core->arm_cache_lookups();
  // One cached arm: the Posterior object with its shared_ptr control block, its one heap block
  // (A^-1 full d x d, theta, b, S packed: d^2 + 2d + d(d+1)/2 doubles),
  // the LRU node with its key, the index node; malloc adds 16 bytes of header to each block.
  // (Before: S and A^-1 both full, plus a scratch vector, in five Eigen blocks:
  // 8 (2 d^2 + 3 d) + 5 x 16 bytes.)
  const double posterior_block =
      8.0 * (kDim * kDim + 2 * kDim + kDim * (kDim + 1) / 2) + 16;
  const double per_cached = sizeof(bandit::Posterior) + 16 /* control block */ + 16 +
                            posterior_block +
                            (16 + 32 + 16 + 16) /* list node: links, key, shared_ptr */ +
                            (8 + 16 + 8 + 16) /* hash node */ + 8 /* bucket */;
  const storage::StoreStats st = core->store_stats();
  const double caches_mb = absl::GetFlag(FLAGS_arm_cache_capacity) * per_cached / 1e6 +
                           absl::GetFlag(FLAGS_block_cache_mb) * 1.048576 +
                           st.memtable_bytes / 1e6;
  std::printf("  arm cache: %lld entries, hit ratio %.3f; one entry ~%.0f bytes (x%.2f the floor "
              "%.0f)\n",
              static_cast<long long>(core->cached_arms()),
              static_cast<double>(lookups.hits) / std::max<int64_t>(1, lookups.hits + lookups.misses),
              per_cached, per_cached / floor_bytes, floor_bytes);
  std::printf("  RSS %.1f MB (%.1f MB before opening) vs the configured caches %.1f MB: arm cache "
              "%lld x %.0f B = %.1f MB + block cache %lld MiB + memtables %.1f MB now (budget "
              "128 MiB)\n",
              rss / 1024.0, rss_before / 1024.0, caches_mb,
              static_cast<long long>(absl::GetFlag(FLAGS_arm_cache_capacity)), per_cached,
              absl::GetFlag(FLAGS_arm_cache_capacity) * per_cached / 1e6,
              static_cast<long long>(absl::GetFlag(FLAGS_block_cache_mb)), st.memtable_bytes / 1e6);
}

// The crash writer (a child of ArmsPhase): rewrites arms of the big model, then dies by SIGKILL
// with whatever its WAL holds.
void CrashWriter(const std::string& dir) {
  absl::StatusOr<std::unique_ptr<storage::Store>> store =
      storage::Store::Open(server::StoreOptionsOf(Config(dir)));
  Check(store.status(), "open store (crash writer)");
  WriteArms(**store, "big", absl::GetFlag(FLAGS_crash_rewrites), /*variant_offset=*/7);
  std::fflush(stdout);
  raise(SIGKILL);
}

void WritePending(storage::Store& store, const std::string& model, int64_t n, int64_t now_us,
                  int64_t window_us) {
  absl::StatusOr<std::optional<storage::StoredModel>> m = store.GetModel(model);
  Check(m.status(), "get model");
  bandit::Rng rng(17);
  storage::PendingDecision p;
  p.set_model_id((*m)->model_id());
  p.set_model(model);
  p.set_policy(bandit::storage::v1::LINUCB);
  p.set_model_version(1);
  p.set_propensity(1.0);
  for (int64_t begin = 0; begin < n; begin += 20000) {
    storage::Batch batch = store.NewBatch();
    for (int64_t i = begin; i < std::min(n, begin + 20000); ++i) {
      p.set_event_id(absl::StrCat("pending-", i));
      // Decided during the last window, so deadlines are spread evenly over the next one.
      const int64_t deadline = now_us + static_cast<int64_t>(rng.Uniform() * window_us);
      p.set_decision_time_us(deadline - window_us);
      p.set_deadline_us(deadline);
      p.clear_context();
      for (int j = 0; j < kContextDim; ++j) p.add_context(rng.Normal() / 4);
      p.clear_candidate_arms();
      for (int k = 0; k < 20; ++k) p.add_candidate_arms(absl::StrCat("a", rng.Below(1000)));
      p.set_chosen_index(static_cast<int>(rng.Below(20)));
      batch.PutPending(p);
    }
    Check(store.Commit(batch), "write pending");
  }
}

void PendingPhase(const std::string& root) {
  const int64_t n = absl::GetFlag(FLAGS_pending);
  const int64_t window_us = absl::GetFlag(FLAGS_window_s) * 1000000;
  const int calls = absl::GetFlag(FLAGS_calls);
  const std::string empty_dir = root + "/pending-none", full_dir = root + "/pending-full";
  server::ManualClock clock(std::chrono::duration_cast<std::chrono::microseconds>(
                                std::chrono::system_clock::now().time_since_epoch())
                                .count());
  for (const std::string& dir : {empty_dir, full_dir}) {
    std::unique_ptr<server::BanditCore> core = Open(dir, clock);
    CreateModel(*core, "m", absl::GetFlag(FLAGS_window_s));
  }
  const auto t0 = std::chrono::steady_clock::now();
  for (const std::string& dir : {empty_dir, full_dir}) {
    absl::StatusOr<std::unique_ptr<storage::Store>> store = storage::Store::Open({.path = dir});
    Check(store.status(), "open store");
    WriteArms(**store, "m", 1000);
    if (dir == full_dir) WritePending(**store, "m", n, clock.Now(), window_us);
  }
  std::printf("pending phase: %lld pending decisions over a %lld s window (%.0f decisions/s "
              "filled it), written in %.1f s, %.1f MB on disk\n",
              static_cast<long long>(n), static_cast<long long>(window_us / 1000000),
              n / (window_us / 1e6), Seconds(t0), DirBytes(full_dir) / 1e6);
  double open_none = 0, open_full = 0;
  std::unique_ptr<server::BanditCore> none = Open(empty_dir, clock, &open_none);
  std::unique_ptr<server::BanditCore> full = Open(full_dir, clock, &open_full);
  std::printf("  restart: %.2f s with none pending, %.2f s with %lld pending\n", open_none,
              open_full, static_cast<long long>(n));
  Caller a{"m", 1000}, b{"m", 1000};
  bandit::Rng rng(9);
  for (int i = 0; i < 2000; ++i) {
    Call(*none, a, rng, 20, false);
    Call(*full, b, rng, 20, false);
  }
  for (int i = 0; i < calls; ++i) {
    Call(*none, a, rng, 20, true);
    Call(*full, b, rng, 20, true);
  }
  Check(none->Drain(), "drain");
  Check(full->Drain(), "drain");
  a.model = "none pending";
  b.model = absl::StrCat(n, " pending");
  Report(a, b, "K=20, with pending vs without");

  // Expiry sweep: advance the clock a minute at a time; every decision due is logged as expired
  // and learned (with the default reward) before the next step.
  const int64_t step_us = 60 * 1000000LL;
  const int steps = 5;
  auto defaulted = [&]() {
    bandit::v1::GetRegretRequest req;
    req.set_model("m");
    absl::StatusOr<bandit::v1::GetRegretResponse> r = full->reports().GetRegret(req);
    Check(r.status(), "get regret");
    return r->defaulted();
  };
  const int64_t defaulted0 = defaulted();
  const auto t1 = std::chrono::steady_clock::now();
  for (int i = 0; i < steps; ++i) {
    clock.Advance(step_us);
    for (int round = 0; round < 100; ++round) {  // ExpireDue takes at most 10,000 per call
      Check(full->ExpireDue(), "expire");
      Check(full->Drain(), "drain");
    }
  }
  const double sweep_s = Seconds(t1);
  const double due = static_cast<double>(defaulted() - defaulted0);
  std::printf("  expiry: %.0f decisions due over %d simulated minutes expired and learned in "
              "%.1f s = %.0f/s (arrival rate %.0f/s: x%.1f)\n",
              due, steps, sweep_s, due / sweep_s, n / (window_us / 1e6),
              due / sweep_s / (n / (window_us / 1e6)));
}

}  // namespace

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  if (const std::string dir = absl::GetFlag(FLAGS_crash_writer); !dir.empty()) {
    CrashWriter(dir);
    return 1;  // not reached
  }
  const std::string root = absl::GetFlag(FLAGS_dir);
  std::filesystem::remove_all(root);
  std::filesystem::create_directories(root);
  if (!absl::GetFlag(FLAGS_skip_arms)) ArmsPhase(root);
  if (!absl::GetFlag(FLAGS_skip_pending)) PendingPhase(root);
  std::filesystem::remove_all(root);
  return 0;
}
