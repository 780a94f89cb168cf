// server_load: a load generator for the real bandit-server binary over loopback.
//
// Starts bandit-server on a fresh temporary data directory (port 0, --port_file), creates one
// LinUCB model (--context_dim d, bias) and drives it in one of two modes:
//
//   --mode=closed  --threads client threads, each with its own connection, each issuing its next
//                  RPC when the previous one has returned (--requests per thread per phase, at
//                  most --phase_seconds per phase). Saturation throughput; latency is per call.
//   --mode=open    requests are issued on a fixed schedule, --rate per second for --duration_s,
//                  whether or not earlier ones have returned (asynchronous callback calls over
//                  --threads connections, at most --max_in_flight outstanding). Latency is
//                  measured from the *scheduled* send time, so a stall delays every request
//                  queued behind it and shows in the tail (coordinated omission corrected, as
//                  wrk2 does). If the generator itself falls behind, the lateness is charged to
//                  the requests as well and reported separately as "send lag".
//
// Phases, in both modes, all at the same concurrency (closed) or the same rate (open):
//   health        grpc.health.v1.Health/Check, the "empty" RPC: gRPC + loopback alone
//   getmodel      BanditService/GetModel, our own service's read path: a registry lookup and
//                 one RocksDB point read of the model's counters, no write (closed only)
//   choose_K      Choose with a random dense context (d values) and K random candidates out of
//                 --arm_pool, top_n 1 by default, one phase per K in --arms; mixed with a Reward
//                 for --reward_fraction of the decisions, sent --reward_delay decisions later
//                 (in open mode: at the first scheduled tick at least that many decisions later
//                 at which the decision has been answered). Choose and Reward are reported apart.
//   reward_unary  Reward alone, for decisions of the Choose phases that got no Reward there.
// and prints ok / errors / throughput / p50 / p90 / p99 / p99.9 / max for each call type, and
// each call type's ratio to the empty RPC of the same run. When this tool started the server, it
// also reads the server's CPU time (/proc) before each phase and after the learner caught up
// with it (Drain), and prints the server's CPU per call against the empty RPC's.
//
// --find_max_rate replaces the fixed-rate phases by a search: open loop from --start_rate,
// multiplied by --step_factor each step of --step_seconds, for at most --max_steps steps; a step
// passes when Choose p99 <= --p99_target_us with no errors (a failing step is repeated up to
// --step_retries times: the machine may be shared; a step at a low rate lasts long enough for
// --min_step_calls calls). A search stops at the first failing step, after --max_steps steps or
// after --search_seconds. It reports the highest passing rate, and runs the same search for the
// empty RPC for comparison.
//
// --burst replaces the phases by an overload scenario: the Choose capacity (--capacity, or the
// closed-loop Choose throughput measured first), then open loop at --base_factor x capacity for
// --before_s, --burst_factor x for --burst_s, and --base_factor x again for --after_s. Per phase
// it reports admitted (successful) calls, shed calls (RESOURCE_EXHAUSTED, counted apart from
// other errors in every mode), the admitted calls' p50/p99/p99.9, how long the backlog took to
// drain after the last tick, and the server's RSS (VmRSS sampled every 100 ms: max and last);
// then the admitted p99 during and after the burst as multiples of the unloaded one. Server
// limits to try are passed with --server_args (e.g. "--max_inflight_choose=32").
//
// --reward_stream=N replaces the phases by a RewardStream run: N decisions are made first (Choose,
// closed loop, --threads, at most --fill_seconds), then every one of them gets a Reward over
// --threads client-streaming RewardStream calls, each writing its share back to back (the server
// reads the next message after the previous one is logged). Reported: accepted rewards per
// second of the streaming phase, and the learner's lag (events logged - applied, from Drain with
// a 1 ms wait, sampled every 250 ms while streaming), and how long after the last reward the
// learner had applied everything (Drain caught_up). The learner keeps up when that lag stays
// bounded instead of growing with the stream.
//
// Every loop is bounded in count and time, the server listens on loopback only and is stopped
// (SIGTERM, then SIGKILL) at the end, the temporary directory removed. A benchmark, not a test:
// it asserts nothing; the exit status is 3 if any RPC failed (or, outside --burst, was shed)
// outside a rate search.
//
// Health/Check is called the way a generated stub calls a method (a RpcMethod registered on the
// channel) but with raw ByteBuffers, because Debian's gRPC ships no generated health stub: the
// request (empty service name) encodes to zero bytes and a SERVING response is the two bytes
// 08 01.
#include <fcntl.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <filesystem>
#include <fstream>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <queue>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include <grpcpp/grpcpp.h>
#include <grpcpp/impl/client_unary_call.h>
#include <grpcpp/impl/rpc_method.h>
#include <grpcpp/support/byte_buffer.h>
#include <grpcpp/support/client_callback.h>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "bandit/v1/bandit.grpc.pb.h"

#ifndef BANDIT_SERVER_PATH
#define BANDIT_SERVER_PATH ""
#endif

ABSL_FLAG(std::string, server_path, BANDIT_SERVER_PATH, "bandit-server executable");
ABSL_FLAG(std::string, server_flags, "",
          "extra bandit-server flags, comma-separated (e.g. --metrics_address=127.0.0.1:0 to "
          "measure with the per-RPC metrics interceptor on)");
ABSL_FLAG(std::string, mode, "closed", "closed (saturation) or open (fixed --rate)");
ABSL_FLAG(int, threads, 2, "closed: client threads; open: connections (one per thread/connection)");
ABSL_FLAG(int, requests, 20000, "closed: RPCs per thread per phase");
ABSL_FLAG(double, phase_seconds, 10, "closed: a phase stops after this many seconds");
ABSL_FLAG(double, rate, 2000, "open: requests (decisions in choose phases) per second");
ABSL_FLAG(double, duration_s, 5, "open: seconds of schedule per phase");
ABSL_FLAG(int, max_in_flight, 2000, "open: outstanding RPCs at most; beyond, sends wait (and the "
                                    "wait counts in their latency)");
ABSL_FLAG(int, rpc_timeout_ms, 5000, "deadline of every RPC");
ABSL_FLAG(std::string, arms, "20,100", "comma-separated candidate counts K (one Choose phase each)");
ABSL_FLAG(int, context_dim, 32, "d: dense context values per Choose (the model adds a bias)");
ABSL_FLAG(int, arm_pool, 1000, "distinct arm ids candidates are drawn from");
ABSL_FLAG(int, top_n, 1, "ChooseRequest.top_n (0: the full ranking)");
ABSL_FLAG(double, reward_fraction, 0.1, "fraction of decisions that get a Reward in choose phases");
ABSL_FLAG(int, reward_delay, 100, "a Reward is sent this many decisions after its Choose");
ABSL_FLAG(bool, reward_unary, true, "run the reward_unary phase");
ABSL_FLAG(int, warmup, 500, "unmeasured Health/Check and Choose calls per thread before the phases");
ABSL_FLAG(uint64_t, seed, 1, "seed of the contexts, candidates and rewards");
ABSL_FLAG(bool, find_max_rate, false, "open loop: search the highest rate with Choose p99 <= "
                                      "--p99_target_us instead of running the fixed-rate phases");
ABSL_FLAG(double, start_rate, 500, "find_max_rate: first rate");
ABSL_FLAG(double, step_factor, 1.25, "find_max_rate: rate multiplier per step, in (1, 4]");
ABSL_FLAG(int, max_steps, 20, "find_max_rate: steps at most per search");
ABSL_FLAG(double, step_seconds, 2, "find_max_rate: seconds of schedule per step");
ABSL_FLAG(int, min_step_calls, 1000, "find_max_rate: a step lasts long enough for this many calls "
                                     "(at most 4 x --step_seconds), so p99 is not one outlier");
ABSL_FLAG(int, step_retries, 1, "find_max_rate: repeats of a failing step before it counts");
ABSL_FLAG(double, p99_target_us, 1000, "find_max_rate: Choose p99 a passing step stays within");
ABSL_FLAG(double, search_seconds, 90, "find_max_rate: time bound of each search");
ABSL_FLAG(bool, search_health, true, "find_max_rate: also search the empty RPC's highest rate");
ABSL_FLAG(std::string, server_address, "",
          "host:port of a running bandit-server to load instead of starting one (bench/soak.sh)");
ABSL_FLAG(int, reward_window_s, 0, "the load model's reward window in seconds (0: the default)");
ABSL_FLAG(bool, health_phase, true, "run the health (empty RPC) phase");
ABSL_FLAG(std::string, server_args, "",
          "further bandit-server flags, space-separated (e.g. \"--max_inflight_choose=32\")");
ABSL_FLAG(int64_t, reward_stream, 0,
          "replaces the phases: make this many decisions (Choose K = first of --arms, closed "
          "loop, at most --fill_seconds), then reward every one over --threads RewardStreams as "
          "fast as the server takes them; reports rewards/s and the learner's lag (Drain)");
ABSL_FLAG(double, fill_seconds, 120, "reward_stream: time bound of making the decisions");
ABSL_FLAG(bool, burst, false,
          "open loop burst scenario instead of the phases: Choose (K = the "
          "first of --arms) at --base_factor x capacity, --burst_factor x, "
          "then --base_factor x again");
ABSL_FLAG(double, capacity, 0,
          "burst: Choose capacity in req/s; 0 measures it first (closed "
          "loop, --threads, at most --phase_seconds)");
ABSL_FLAG(double, base_factor, 0.5, "burst: rate before and after the burst, x capacity");
ABSL_FLAG(double, burst_factor, 3, "burst: rate during the burst, x capacity");
ABSL_FLAG(double, before_s, 10, "burst: seconds before the burst");
ABSL_FLAG(double, burst_s, 20, "burst: seconds of the burst");
ABSL_FLAG(double, after_s, 20, "burst: seconds after the burst");

namespace {

using Clock = std::chrono::steady_clock;
namespace v1 = bandit::v1;

constexpr int kStartupTimeoutMs = 20000;
constexpr double kMaxRate = 200000;       // open loop: requests/s at most
constexpr double kMaxPhaseSeconds = 3600;  // any one phase or step, whatever the flags say
constexpr size_t kMaxRewardPool = 1000000;

// The server child process and its temporary directory; the destructor stops and removes both.
class ServerProcess {
 public:
  ~ServerProcess() {
    Stop();
    if (!root_.empty()) {
      std::error_code ec;
      std::filesystem::remove_all(root_, ec);
    }
  }

  // Loads a server someone else runs (nothing is started or stopped).
  void UseExisting(std::string address) { address_ = std::move(address); }

  // Further bandit-server flags, space-separated (before Start).
  void set_extra_args(std::string args) { extra_args_ = std::move(args); }

  // Returns "" on success, else a message.
  std::string Start(const std::string& binary) {
    if (binary.empty() || access(binary.c_str(), X_OK) != 0) {
      return absl::StrCat("no bandit-server executable at '", binary, "' (use --server_path)");
    }
    char tmpl[] = "/tmp/server_load-XXXXXX";
    if (mkdtemp(tmpl) == nullptr) return "mkdtemp failed";
    root_ = tmpl;
    const std::string port_file = root_ + "/port";
    log_file_ = root_ + "/server.log";
    std::vector<std::string> args = {binary,
                                     "--data_dir=" + root_ + "/data",
                                     "--listen_address=127.0.0.1:0",
                                     "--port=0",
                                     "--port_file=" + port_file,
                                     "--metrics_port=0"};
    for (absl::string_view f :
         absl::StrSplit(absl::GetFlag(FLAGS_server_flags), ',', absl::SkipEmpty())) {
      args.emplace_back(f);
    }
    for (absl::string_view a : absl::StrSplit(extra_args_, ' ', absl::SkipEmpty())) {
      args.emplace_back(a);
    }
    std::vector<char*> argv;
    for (std::string& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    // fork + exec rather than posix_spawn so the child can ask for SIGKILL when this process
    // dies: a crashed or interrupted load run must not leave a server behind. Nothing in this
    // process has started threads yet (no gRPC objects exist before Start).
    const pid_t parent = getpid();
    pid_ = fork();
    if (pid_ < 0) return absl::StrCat("fork: ", std::strerror(errno));
    if (pid_ == 0) {
      prctl(PR_SET_PDEATHSIG, SIGKILL);
      if (getppid() != parent) _exit(127);
      const int fd = open(log_file_.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
      if (fd >= 0) {
        dup2(fd, STDOUT_FILENO);
        dup2(fd, STDERR_FILENO);
        close(fd);
      }
      execv(binary.c_str(), argv.data());
      _exit(127);
    }
    // The port file is the only readiness signal the server gives; poll it (bounded).
    const auto give_up = Clock::now() + std::chrono::milliseconds(kStartupTimeoutMs);
    while (Clock::now() < give_up) {
      int status = 0;
      if (waitpid(pid_, &status, WNOHANG) == pid_) {
        pid_ = -1;
        return absl::StrCat("bandit-server exited at start-up:\n", LogTail());
      }
      std::ifstream in(port_file);
      if (in && std::getline(in, address_) && !address_.empty()) return "";
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return absl::StrCat("bandit-server did not write its port file within 20 s:\n", LogTail());
  }

  // SIGTERM, then SIGKILL if it has not exited within 10 s.
  void Stop() {
    if (pid_ <= 0) return;
    kill(pid_, SIGTERM);
    const auto give_up = Clock::now() + std::chrono::seconds(10);
    int status = 0;
    while (waitpid(pid_, &status, WNOHANG) == 0) {
      if (Clock::now() > give_up) {
        kill(pid_, SIGKILL);
        waitpid(pid_, &status, 0);
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    pid_ = -1;
  }

  std::string LogTail() const {
    std::ifstream in(log_file_);
    std::stringstream ss;
    ss << in.rdbuf();
    std::string s = ss.str();
    return s.size() > 4000 ? s.substr(s.size() - 4000) : s;
  }

  const std::string& address() const { return address_; }
  pid_t pid() const { return pid_; }

 private:
  std::string extra_args_;
  std::string root_;
  std::string log_file_;
  std::string address_;
  pid_t pid_ = -1;
};

std::shared_ptr<grpc::Channel> NewChannel(const std::string& address) {
  grpc::ChannelArguments args;
  // A connection per client thread, as independent clients would have.
  args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
  return grpc::CreateCustomChannel(address, grpc::InsecureChannelCredentials(), args);
}

// Latencies of one call type in one phase; thread-safe (callbacks of open-loop calls run on
// gRPC's threads, closed-loop calls on the client threads).
class LatencyRecorder {
 public:
  // RESOURCE_EXHAUSTED (load shed by the server, retriable) is counted apart from errors.
  void Add(Clock::duration latency, const grpc::Status& s) {
    std::lock_guard<std::mutex> lock(mu_);
    if (s.ok()) {
      us_.push_back(std::chrono::duration<double, std::micro>(latency).count());
    } else if (s.error_code() == grpc::StatusCode::RESOURCE_EXHAUSTED) {
      shed_us_.push_back(std::chrono::duration<double, std::micro>(latency).count());
      if (first_shed_.empty()) first_shed_ = s.error_message();
    } else if (errors_++ == 0) {
      first_error_ = absl::StrCat(s.error_code(), ": ", s.error_message());
    }
  }
  // A successful call's latency from its actual send (not the schedule): the server's and the
  // transport's part alone, without the generator's own lateness (open loop, Choose only).
  void AddFromSend(Clock::duration latency) {
    std::lock_guard<std::mutex> lock(mu_);
    from_send_us_.push_back(std::chrono::duration<double, std::micro>(latency).count());
  }

 private:
  friend struct CallStats;
  std::mutex mu_;
  std::vector<double> us_;
  std::vector<double> shed_us_;  // how long a refusal took to arrive
  std::vector<double> from_send_us_;
  int64_t errors_ = 0;
  std::string first_error_;
  std::string first_shed_;
};

// What a phase measured for one call type.
struct CallStats {
  std::string name;
  int64_t errors = 0;  // failures other than RESOURCE_EXHAUSTED
  std::string first_error;
  std::vector<double> shed_us;  // sorted; RESOURCE_EXHAUSTED answers (load shed), their latency
  std::string first_shed;
  std::vector<double> from_send_us;  // sorted; successful calls, from the actual send (if kept)
  double seconds = 0.0;            // wall time of the phase the calls were part of
  // The server process's CPU time (all threads, user + sys) over the phase and until its learner
  // caught up after it, per call of the phase (every call type of it together); 0: not measured
  // (--server_address). A figure the other load on a shared machine barely moves, unlike
  // throughput: it is what a call costs the server, learning included.
  double server_cpu_us_per_call = 0.0;
  std::vector<double> latency_us;  // sorted; successful calls only

  static CallStats From(std::string name, LatencyRecorder& r, double seconds) {
    CallStats s;
    s.name = std::move(name);
    s.seconds = seconds;
    std::lock_guard<std::mutex> lock(r.mu_);
    s.latency_us = r.us_;
    s.errors = r.errors_;
    s.first_error = r.first_error_;
    s.shed_us = r.shed_us_;
    s.first_shed = r.first_shed_;
    s.from_send_us = r.from_send_us_;
    std::sort(s.from_send_us.begin(), s.from_send_us.end());
    std::sort(s.latency_us.begin(), s.latency_us.end());
    std::sort(s.shed_us.begin(), s.shed_us.end());
    return s;
  }
  int64_t ok() const { return static_cast<int64_t>(latency_us.size()); }
  int64_t shed() const { return static_cast<int64_t>(shed_us.size()); }
  // Of the calls answered, the fraction shed.
  double ShedFraction() const {
    const int64_t n = ok() + shed() + errors;
    return n > 0 ? static_cast<double>(shed()) / static_cast<double>(n) : 0.0;
  }
  double Throughput() const { return seconds > 0 ? ok() / seconds : 0.0; }
  double Quantile(double q) const { return QuantileOf(latency_us, q); }
  double FromSendQuantile(double q) const { return QuantileOf(from_send_us, q); }
  static double QuantileOf(const std::vector<double>& sorted, double q) {
    if (sorted.empty()) return 0.0;
    const size_t i =
        std::min(sorted.size() - 1, static_cast<size_t>(q * static_cast<double>(sorted.size())));
    return sorted[i];
  }
};

// "shed" is RESOURCE_EXHAUSTED answers (the server refusing past a limit), "err" every other
// failure; latencies are of successful calls.
void PrintHeader() {
  std::printf("%-16s %8s %7s %6s %9s %9s %9s %9s %9s %9s\n", "call", "ok", "shed", "err", "req/s",
              "p50 us", "p90 us", "p99 us", "p99.9 us", "max us");
}

void Print(const CallStats& r) {
  std::printf("%-16s %8lld %7lld %6lld %9.0f %9.1f %9.1f %9.1f %9.1f %9.1f\n", r.name.c_str(),
              static_cast<long long>(r.ok()), static_cast<long long>(r.shed()),
              static_cast<long long>(r.errors), r.Throughput(), r.Quantile(0.5), r.Quantile(0.9),
              r.Quantile(0.99), r.Quantile(0.999),
              r.latency_us.empty() ? 0.0 : r.latency_us.back());
  if (r.shed() > 0) std::printf("%16s first shed: %s\n", "", r.first_shed.c_str());
  if (r.errors > 0) std::printf("%16s first error: %s\n", "", r.first_error.c_str());
  std::fflush(stdout);
}

// Outstanding open-loop calls. Shared with the callbacks, which may outlive a phase whose drain
// timed out.
class InFlight {
 public:
  void Add(int n) {
    std::lock_guard<std::mutex> lock(mu_);
    n_ += n;
  }
  void Done() {
    std::lock_guard<std::mutex> lock(mu_);
    if (--n_ <= limit_) cv_.notify_all();
  }
  // Waits until fewer than `limit` are outstanding; false if `deadline` came first.
  bool WaitBelow(int64_t limit, Clock::time_point deadline) {
    std::unique_lock<std::mutex> lock(mu_);
    limit_ = limit - 1;
    const bool ok = cv_.wait_until(lock, deadline, [&] { return n_ < limit; });
    limit_ = -1;
    return ok;
  }

 private:
  std::mutex mu_;
  std::condition_variable cv_;
  int64_t n_ = 0;
  int64_t limit_ = -1;  // Done() notifies when n_ falls to this (a waiter's limit - 1)
};

// One connection to the server.
struct Connection {
  std::shared_ptr<grpc::Channel> channel;
  std::unique_ptr<v1::BanditService::Stub> stub;
  // Registered on the channel, as a generated stub registers its methods.
  std::unique_ptr<grpc::internal::RpcMethod> health_check;
};

grpc::Status CheckServing(grpc::Status status, grpc::ByteBuffer& response) {
  if (!status.ok()) return status;
  std::vector<grpc::Slice> slices;
  std::string bytes;
  if (response.Dump(&slices).ok()) {
    for (const grpc::Slice& s : slices) {
      bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
    }
  }
  if (bytes != std::string("\x08\x01", 2)) {
    return grpc::Status(grpc::StatusCode::INTERNAL, "health: not SERVING");
  }
  return status;
}

// HealthCheckRequest{service: ""} is zero bytes (one empty slice: a ByteBuffer with no slice
// at all is not a message).
grpc::ByteBuffer EmptyHealthRequest() {
  grpc::Slice empty;
  return grpc::ByteBuffer(&empty, 1);
}

// The requests of the workload: what a Choose and a Reward carry. Thread-compatible (const).
class Workload {
 public:
  Workload(std::string model, int arm_pool, int context_dim, int top_n, int timeout_ms)
      : model_(std::move(model)), context_dim_(context_dim), top_n_(top_n),
        timeout_ms_(timeout_ms) {
    arm_ids_.reserve(arm_pool);
    for (int a = 0; a < arm_pool; ++a) arm_ids_.push_back(absl::StrCat("arm-", a));
  }

  const std::string& model() const { return model_; }

  void SetDeadline(grpc::ClientContext* ctx) const {
    ctx->set_deadline(std::chrono::system_clock::now() + std::chrono::milliseconds(timeout_ms_));
  }

  // A random dense context and k distinct random candidates (Floyd's sampling over the pool).
  v1::ChooseRequest Choose(int k, std::mt19937_64& rng) const {
    v1::ChooseRequest req;
    req.set_model(model_);
    req.set_top_n(top_n_);
    std::normal_distribution<double> normal(0.0, 1.0);
    for (int j = 0; j < context_dim_; ++j) req.mutable_context()->add_dense(normal(rng));
    const int pool = static_cast<int>(arm_ids_.size());
    std::vector<int> picked;
    picked.reserve(k);
    for (int j = pool - k; j < pool; ++j) {
      const int r = std::uniform_int_distribution<int>(0, j)(rng);
      picked.push_back(std::find(picked.begin(), picked.end(), r) == picked.end() ? r : j);
    }
    for (int a : picked) req.add_candidates()->set_arm_id(arm_ids_[a]);
    return req;
  }

  v1::RewardRequest Reward(std::string event_id, std::mt19937_64& rng) const {
    v1::RewardRequest req;
    req.set_event_id(std::move(event_id));
    req.set_model(model_);
    req.set_reward(std::bernoulli_distribution(0.3)(rng) ? 1.0 : 0.0);
    return req;
  }

 private:
  std::string model_;
  std::vector<std::string> arm_ids_;
  int context_dim_;
  int top_n_;
  int timeout_ms_;
};

// Decisions waiting for their Reward, and decisions that got none (the reward_unary pool).
struct RewardBacklog {
  using Due = std::pair<int64_t, std::string>;  // (decision index it is due at, event id)
  std::mutex mu;
  std::priority_queue<Due, std::vector<Due>, std::greater<Due>> due;
  std::vector<std::string> unrewarded;

  void Answered(bool rewardable, int64_t due_at, std::string event_id) {
    std::lock_guard<std::mutex> lock(mu);
    if (rewardable) {
      due.emplace(due_at, std::move(event_id));
    } else if (unrewarded.size() < kMaxRewardPool) {
      unrewarded.push_back(std::move(event_id));
    }
  }
  std::vector<std::string> TakeDue(int64_t now_index) {
    std::vector<std::string> out;
    std::lock_guard<std::mutex> lock(mu);
    while (!due.empty() && due.top().first <= now_index) {
      out.push_back(due.top().second);
      due.pop();
    }
    return out;
  }
  // Rewards still due when a phase ends go to the unary pool.
  void EndPhase() {
    std::lock_guard<std::mutex> lock(mu);
    while (!due.empty()) {
      if (unrewarded.size() < kMaxRewardPool) unrewarded.push_back(due.top().second);
      due.pop();
    }
  }
};

// ---------------------------------------------------------------------------------------------
// Closed loop

struct ClosedLoop {
  int threads;
  double max_seconds;
};

// Runs body(t, i) for i < calls(t) on `threads` threads at once, each thread stopping early at
// the phase deadline. Returns the phase's wall time in seconds.
template <typename Calls, typename Body>
double RunClosed(const ClosedLoop& loop, Calls calls, Body body) {
  std::atomic<int> ready{0};
  std::atomic<bool> go{false};
  std::vector<std::thread> threads;
  Clock::time_point start, deadline;
  for (int t = 0; t < loop.threads; ++t) {
    threads.emplace_back([&, t] {
      const int64_t n = calls(t);
      ready.fetch_add(1);
      while (!go.load(std::memory_order_acquire)) std::this_thread::yield();
      for (int64_t i = 0; i < n && Clock::now() < deadline; ++i) body(t, i);
    });
  }
  while (ready.load() < loop.threads) std::this_thread::yield();
  start = Clock::now();
  deadline = start + std::chrono::duration_cast<Clock::duration>(
                         std::chrono::duration<double>(loop.max_seconds));
  go.store(true, std::memory_order_release);
  for (std::thread& th : threads) th.join();
  return std::chrono::duration<double>(Clock::now() - start).count();
}

template <typename Fn>
grpc::Status Timed(LatencyRecorder& rec, Fn fn) {
  const auto t0 = Clock::now();
  grpc::Status s = fn();
  rec.Add(Clock::now() - t0, s);
  return s;
}

grpc::Status HealthCheckSync(const Workload& w, Connection& c) {
  grpc::ClientContext ctx;
  w.SetDeadline(&ctx);
  grpc::ByteBuffer request = EmptyHealthRequest();
  grpc::ByteBuffer response;
  grpc::Status s = grpc::internal::BlockingUnaryCall(c.channel.get(), *c.health_check, &ctx,
                                                     request, &response);
  return CheckServing(std::move(s), response);
}

// ---------------------------------------------------------------------------------------------
// Open loop

struct OpenLoop {
  double rate;          // ticks per second
  int64_t count;        // ticks
  int max_in_flight;
  int drain_ms;         // after the last tick, wait at most this long for the answers
};

struct OpenLoopRun {
  double seconds = 0;            // first scheduled tick to the last answer (or drain timeout)
  std::vector<double> lag_us;    // sorted: how late each tick was actually sent
  bool drained = true;
};

// Calls prepare(i) -> std::function<int(Clock::time_point scheduled)> ahead of tick i, then, at
// the tick's scheduled time, the function it returned, which starts that tick's asynchronous
// calls and returns how many it started (each calls in_flight->Done() when answered). The
// generator never waits for answers, only for --max_in_flight; late ticks are sent at once.
template <typename Prepare>
OpenLoopRun RunOpen(const OpenLoop& loop, const std::shared_ptr<InFlight>& in_flight,
                    Prepare prepare) {
  // Sleep precisely: the default 50 us timer slack would be charged to every request.
  prctl(PR_SET_TIMERSLACK, 1UL);
  OpenLoopRun run;
  run.lag_us.reserve(loop.count);
  const auto start = Clock::now() + std::chrono::milliseconds(1);
  const std::chrono::duration<double> period(1.0 / loop.rate);
  const auto hard_stop = start + std::chrono::duration_cast<Clock::duration>(
                                     period * static_cast<double>(loop.count)) +
                         std::chrono::milliseconds(loop.drain_ms);
  for (int64_t i = 0; i < loop.count; ++i) {
    const auto scheduled =
        start + std::chrono::duration_cast<Clock::duration>(period * static_cast<double>(i));
    std::function<int(Clock::time_point)> send = prepare(i);
    if (!in_flight->WaitBelow(loop.max_in_flight, hard_stop)) {
      run.drained = false;
      break;
    }
    std::this_thread::sleep_until(scheduled);
    run.lag_us.push_back(std::chrono::duration<double, std::micro>(Clock::now() - scheduled).count());
    send(scheduled);
  }
  run.drained = run.drained && in_flight->WaitBelow(1, hard_stop);
  run.seconds = std::chrono::duration<double>(Clock::now() - start).count();
  std::sort(run.lag_us.begin(), run.lag_us.end());
  return run;
}

template <typename Req, typename Resp>
struct AsyncCall {
  grpc::ClientContext ctx;
  Req req;
  Resp resp;
  Clock::time_point scheduled;
  Clock::time_point sent;
};

void StartHealth(const Workload& w, Connection& c, Clock::time_point scheduled,
                 std::shared_ptr<LatencyRecorder> rec, std::shared_ptr<InFlight> in_flight) {
  auto* call = new AsyncCall<grpc::ByteBuffer, grpc::ByteBuffer>;
  call->req = EmptyHealthRequest();
  call->scheduled = scheduled;
  w.SetDeadline(&call->ctx);
  in_flight->Add(1);
  grpc::internal::CallbackUnaryCall(c.channel.get(), *c.health_check, &call->ctx, &call->req,
                                    &call->resp, [call, rec, in_flight](grpc::Status s) {
                                      rec->Add(Clock::now() - call->scheduled,
                                               CheckServing(std::move(s), call->resp));
                                      delete call;
                                      in_flight->Done();
                                    });
}

void StartReward(const Workload& w, Connection& c, v1::RewardRequest req,
                 Clock::time_point scheduled, std::shared_ptr<LatencyRecorder> rec,
                 std::shared_ptr<InFlight> in_flight) {
  auto* call = new AsyncCall<v1::RewardRequest, v1::RewardResponse>;
  call->req = std::move(req);
  call->scheduled = scheduled;
  w.SetDeadline(&call->ctx);
  in_flight->Add(1);
  c.stub->async()->Reward(&call->ctx, &call->req, &call->resp,
                          [call, rec, in_flight](grpc::Status s) {
                            rec->Add(Clock::now() - call->scheduled, s);
                            delete call;
                            in_flight->Done();
                          });
}

// ---------------------------------------------------------------------------------------------
// The load generator: connections, the workload and the phases of both modes.

struct LoadOptions {
  bool open = false;
  int threads = 2;
  int64_t requests = 20000;
  double phase_seconds = 10;
  double rate = 2000;
  double duration_s = 5;
  int max_in_flight = 2000;
  int rpc_timeout_ms = 5000;
  double reward_fraction = 0.1;
  int reward_delay = 100;
  uint64_t seed = 1;
};

// A phase's results: one CallStats per call type, and for open loops the generator's lateness.
struct PhaseResult {
  std::vector<CallStats> calls;
  std::optional<OpenLoopRun> open;
  const CallStats& Get(size_t i) const { return calls[i]; }
};

class LoadGenerator {
 public:
  LoadGenerator(LoadOptions o, const Workload* w, std::vector<Connection>* conns)
      : o_(o), w_(w), conns_(conns), backlog_(std::make_shared<RewardBacklog>()) {
    for (int t = 0; t < static_cast<int>(conns->size()); ++t) {
      rngs_.emplace_back(o.seed * 7919 + t);
    }
  }

  // Unmeasured health checks and Choose calls from every thread.
  void Warmup(int calls, int k) {
    LatencyRecorder ignored;
    RunClosed(ClosedLoop{o_.threads, 30.0}, [&](int) { return calls; },
              [&](int t, int64_t) {
                HealthCheckSync(*w_, (*conns_)[t]);
                v1::ChooseRequest req = w_->Choose(k, rngs_[t]);
                v1::ChooseResponse resp;
                grpc::ClientContext ctx;
                w_->SetDeadline(&ctx);
                (*conns_)[t].stub->Choose(&ctx, req, &resp);
              });
  }

  PhaseResult Health() { return Health(o_.rate, o_.duration_s); }
  PhaseResult Health(double rate, double seconds) {
    auto rec = std::make_shared<LatencyRecorder>();
    PhaseResult r;
    if (!o_.open) {
      const double s = RunClosed(Closed(), [&](int) { return o_.requests; },
                                 [&](int t, int64_t) {
                                   Timed(*rec, [&] { return HealthCheckSync(*w_, (*conns_)[t]); });
                                 });
      r.calls.push_back(CallStats::From("health", *rec, s));
      return r;
    }
    auto in_flight = std::make_shared<InFlight>();
    r.open = RunOpen(Open(rate, seconds), in_flight, [&](int64_t i) {
      Connection* c = &Conn(i);
      return std::function<int(Clock::time_point)>([this, c, rec, in_flight](Clock::time_point at) {
        StartHealth(*w_, *c, at, rec, in_flight);
        return 1;
      });
    });
    r.calls.push_back(CallStats::From("health", *rec, r.open->seconds));
    return r;
  }

  // Closed loop only.
  PhaseResult GetModel() {
    LatencyRecorder rec;
    const double s = RunClosed(Closed(), [&](int) { return o_.requests; }, [&](int t, int64_t) {
      Timed(rec, [&] {
        v1::GetModelRequest req;
        req.set_name(w_->model());
        v1::Model resp;
        grpc::ClientContext ctx;
        w_->SetDeadline(&ctx);
        return (*conns_)[t].stub->GetModel(&ctx, req, &resp);
      });
    });
    PhaseResult r;
    r.calls.push_back(CallStats::From("getmodel", rec, s));
    return r;
  }

  // Choose at K candidates mixed with Rewards; calls[0] is Choose, calls[1] Reward.
  PhaseResult ChooseMix(int k) { return ChooseMix(k, o_.rate, o_.duration_s); }
  PhaseResult ChooseMix(int k, double rate, double seconds) {
    auto choose = std::make_shared<LatencyRecorder>();
    auto reward = std::make_shared<LatencyRecorder>();
    const std::string cname = absl::StrCat("choose_", k);
    const std::string rname = absl::StrCat("reward_in_", k);
    PhaseResult r;
    if (!o_.open) {
      // Per thread, in decision order: (index due at, event id).
      std::vector<std::deque<std::pair<int64_t, std::string>>> due(o_.threads);
      const double s = RunClosed(Closed(), [&](int) { return o_.requests; }, [&](int t,
                                                                                  int64_t i) {
        Connection& c = (*conns_)[t];
        std::mt19937_64& rng = rngs_[t];
        const v1::ChooseRequest req = w_->Choose(k, rng);
        const bool rewardable =
            std::uniform_real_distribution<double>(0, 1)(rng) < o_.reward_fraction;
        v1::ChooseResponse resp;
        grpc::Status st = Timed(*choose, [&] {
          grpc::ClientContext ctx;
          w_->SetDeadline(&ctx);
          return c.stub->Choose(&ctx, req, &resp);
        });
        if (st.ok() && rewardable) {
          due[t].emplace_back(i + o_.reward_delay, resp.event_id());
        } else if (st.ok()) {
          backlog_->Answered(false, 0, resp.event_id());
        }
        while (!due[t].empty() && due[t].front().first <= i) {
          const v1::RewardRequest rreq = w_->Reward(std::move(due[t].front().second), rng);
          due[t].pop_front();
          Timed(*reward, [&] {
            v1::RewardResponse rresp;
            grpc::ClientContext ctx;
            w_->SetDeadline(&ctx);
            return c.stub->Reward(&ctx, rreq, &rresp);
          });
        }
      });
      for (auto& d : due) {
        for (auto& [at, id] : d) backlog_->Answered(false, 0, std::move(id));
      }
      r.calls.push_back(CallStats::From(cname, *choose, s));
      r.calls.push_back(CallStats::From(rname, *reward, s));
      return r;
    }
    // Everything below runs on the generator thread except the Choose callback, which touches
    // only what it captures by value (and the backlog, which locks).
    auto in_flight = std::make_shared<InFlight>();
    std::shared_ptr<RewardBacklog> backlog = backlog_;
    const int64_t delay = o_.reward_delay;
    r.open = RunOpen(Open(rate, seconds), in_flight, [&](int64_t i) {
      std::mt19937_64& rng = rngs_[0];
      const bool rewardable =
          std::uniform_real_distribution<double>(0, 1)(rng) < o_.reward_fraction;
      auto req = std::make_shared<v1::ChooseRequest>(w_->Choose(k, rng));
      return std::function<int(Clock::time_point)>([this, i, rewardable, req, choose, reward,
                                                     in_flight, backlog,
                                                     delay](Clock::time_point at) {
        // Owned by the callback, deleted when it runs (a ClientContext must not move).
        auto* call = new AsyncCall<v1::ChooseRequest, v1::ChooseResponse>;
        call->req = std::move(*req);
        call->scheduled = at;
        w_->SetDeadline(&call->ctx);
        in_flight->Add(1);
        call->sent = Clock::now();
        Conn(i).stub->async()->Choose(
            &call->ctx, &call->req, &call->resp,
            [call, choose, in_flight, backlog, rewardable, i, delay](grpc::Status s) {
              const Clock::time_point done = Clock::now();
              choose->Add(done - call->scheduled, s);
              if (s.ok()) choose->AddFromSend(done - call->sent);
              if (s.ok()) {
                backlog->Answered(rewardable, i + delay, std::move(*call->resp.mutable_event_id()));
              }
              delete call;
              in_flight->Done();
            });
        int started = 1;
        for (std::string& id : backlog->TakeDue(i)) {
          StartReward(*w_, Conn(i + started), w_->Reward(std::move(id), rngs_[0]), at, reward,
                      in_flight);
          ++started;
        }
        return started;
      });
    });
    backlog_->EndPhase();
    r.calls.push_back(CallStats::From(cname, *choose, r.open->seconds));
    r.calls.push_back(CallStats::From(rname, *reward, r.open->seconds));
    return r;
  }

  // Reward alone, for decisions that got none in the Choose phases.
  PhaseResult RewardUnary() {
    std::vector<std::string> pool;
    {
      std::lock_guard<std::mutex> lock(backlog_->mu);
      pool.swap(backlog_->unrewarded);
    }
    auto rec = std::make_shared<LatencyRecorder>();
    PhaseResult r;
    if (!o_.open) {
      const int64_t per_thread =
          std::min<int64_t>(o_.requests, static_cast<int64_t>(pool.size()) / o_.threads);
      const double s = RunClosed(Closed(), [&](int) { return per_thread; }, [&](int t,
                                                                                 int64_t i) {
        const v1::RewardRequest req = w_->Reward(pool[t * per_thread + i], rngs_[t]);
        Timed(*rec, [&] {
          v1::RewardResponse resp;
          grpc::ClientContext ctx;
          w_->SetDeadline(&ctx);
          return (*conns_)[t].stub->Reward(&ctx, req, &resp);
        });
      });
      r.calls.push_back(CallStats::From("reward_unary", *rec, s));
      return r;
    }
    auto in_flight = std::make_shared<InFlight>();
    OpenLoop loop = Open(o_.rate, o_.duration_s);
    loop.count = std::min<int64_t>(loop.count, static_cast<int64_t>(pool.size()));
    r.open = RunOpen(loop, in_flight, [&](int64_t i) {
      Connection* c = &Conn(i);
      auto req = std::make_shared<v1::RewardRequest>(w_->Reward(pool[i], rngs_[0]));
      return std::function<int(Clock::time_point)>([this, c, req, rec,
                                                     in_flight](Clock::time_point at) {
        StartReward(*w_, *c, std::move(*req), at, rec, in_flight);
        return 1;
      });
    });
    r.calls.push_back(CallStats::From("reward_unary", *rec, r.open->seconds));
    return r;
  }

 private:
  ClosedLoop Closed() const { return ClosedLoop{o_.threads, o_.phase_seconds}; }
  OpenLoop Open(double rate, double seconds) const {
    return OpenLoop{rate, std::max<int64_t>(1, static_cast<int64_t>(rate * seconds)),
                    o_.max_in_flight, o_.rpc_timeout_ms + 1000};
  }
  Connection& Conn(int64_t i) { return (*conns_)[i % static_cast<int64_t>(conns_->size())]; }

  LoadOptions o_;
  const Workload* w_;
  std::vector<Connection>* conns_;
  std::vector<std::mt19937_64> rngs_;  // one per thread; [0] is the open-loop generator's
  std::shared_ptr<RewardBacklog> backlog_;
};

void PrintPhase(const PhaseResult& r) {
  for (const CallStats& c : r.calls) Print(c);
  if (r.open) {
    const std::vector<double>& lag = r.open->lag_us;
    std::printf("%16s send lag p50 %.1f us, p99 %.1f us, max %.1f us%s\n", "",
                lag.empty() ? 0.0 : lag[lag.size() / 2],
                lag.empty() ? 0.0 : lag[std::min(lag.size() - 1, lag.size() * 99 / 100)],
                lag.empty() ? 0.0 : lag.back(),
                r.open->drained ? "" : "  (NOT DRAINED: answers missing at the time bound)");
  }
  std::fflush(stdout);
}

// The process's CPU time so far (all its threads, user + sys) in seconds; 0 when it is gone.
double ProcessCpuSeconds(pid_t pid) {
  std::ifstream in(absl::StrCat("/proc/", pid, "/stat"));
  std::string stat((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  // Fields after the command name (which may hold spaces), from field 3: utime is field 14.
  const size_t close = stat.rfind(')');
  if (close == std::string::npos) return 0;
  std::istringstream rest(stat.substr(close + 2));
  std::string field;
  double utime = 0, stime = 0;
  for (int i = 3; i <= 15 && rest >> field; ++i) {
    if (i == 14) utime = std::atof(field.c_str());
    if (i == 15) stime = std::atof(field.c_str());
  }
  return (utime + stime) / static_cast<double>(sysconf(_SC_CLK_TCK));
}

void PrintRatios(const CallStats& empty, const std::vector<CallStats>& others, bool open) {
  std::printf("\nratios to the empty RPC (health) of the same run, same mode and %s:\n",
              open ? "rate" : "concurrency");
  for (const CallStats& r : others) {
    if (r.latency_us.empty() || empty.latency_us.empty()) continue;
    std::printf("  %-16s p50 x%.2f  p99 x%.2f  p99.9 x%.2f", r.name.c_str(),
                r.Quantile(0.5) / empty.Quantile(0.5), r.Quantile(0.99) / empty.Quantile(0.99),
                r.Quantile(0.999) / empty.Quantile(0.999));
    // Mixed-in Rewards are a fraction of their phase's calls by construction: no throughput ratio.
    if (!open && r.name.rfind("reward_in_", 0) != 0) {
      std::printf("  throughput x%.2f", r.Throughput() / empty.Throughput());
    }
    if (r.server_cpu_us_per_call > 0 && empty.server_cpu_us_per_call > 0) {
      std::printf("  server CPU/call x%.2f (%.0f vs %.0f us)",
                  r.server_cpu_us_per_call / empty.server_cpu_us_per_call,
                  r.server_cpu_us_per_call, empty.server_cpu_us_per_call);
    }
    std::printf("\n");
  }
  std::fflush(stdout);
}

// The server's resident set size (VmRSS), sampled every 100 ms on its own thread: the largest
// and the last sample of each phase (phases are numbered by the caller).
class RssSampler {
 public:
  static constexpr int kMaxPhases = 16;
  struct Stat {
    double max_mib = 0;
    double last_mib = 0;
  };
  explicit RssSampler(pid_t pid) : pid_(pid), thread_([this] { Loop(); }) {}
  ~RssSampler() {
    stop_ = true;
    thread_.join();
  }
  void SetPhase(int phase) { phase_ = std::clamp(phase, 0, kMaxPhases - 1); }
  Stat Get(int phase) {
    std::lock_guard<std::mutex> lock(mu_);
    return stats_[std::clamp(phase, 0, kMaxPhases - 1)];
  }
  // 0 when the process is gone.
  static double ReadMib(pid_t pid) {
    std::ifstream in(absl::StrCat("/proc/", pid, "/status"));
    std::string line;
    while (std::getline(in, line)) {
      if (line.rfind("VmRSS:", 0) == 0) return std::atof(line.c_str() + 6) / 1024.0;
    }
    return 0;
  }

 private:
  void Loop() {
    while (!stop_) {
      const double mib = ReadMib(pid_);
      {
        std::lock_guard<std::mutex> lock(mu_);
        Stat& st = stats_[phase_.load()];
        st.max_mib = std::max(st.max_mib, mib);
        st.last_mib = mib;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
  }
  const pid_t pid_;
  std::atomic<bool> stop_{false};
  std::atomic<int> phase_{0};
  std::mutex mu_;
  Stat stats_[kMaxPhases];
  std::thread thread_;  // last: starts after the members it reads
};

struct SearchResult {
  double best_rate = 0;        // 0: not even the first rate passed
  double first_fail_rate = 0;  // 0: no step failed within --max_steps
  double first_fail_p99 = 0;
  bool out_of_time = false;
};

// Steps the open-loop rate up geometrically until `step(rate)` fails (after retries).
// step returns (p99 us of the call judged, errors).
template <typename Step>
SearchResult SearchMaxRate(const std::string& name, double start, double factor, int max_steps,
                           int retries, double target_us, double max_seconds, Step step) {
  SearchResult out;
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                           std::chrono::duration<double>(max_seconds));
  double rate = start;
  std::printf("\nfind_max_rate %s: from %.0f req/s, x%.2f per step, at most %d steps, pass if "
              "p99 <= %.0f us and no errors\n",
              name.c_str(), start, factor, max_steps, target_us);
  for (int s = 0; s < max_steps && rate <= kMaxRate; ++s) {
    if (Clock::now() > deadline) {
      out.out_of_time = true;
      break;
    }
    bool pass = false;
    double p99 = 0;
    int attempts = 0;
    for (int attempt = 0; attempt <= retries && !pass && Clock::now() < deadline; ++attempt) {
      ++attempts;
      const auto [q, errors] = step(rate);  // errors include shed calls
      p99 = q;
      pass = errors == 0 && q <= target_us;
      std::printf("  step %2d  rate %8.0f  p99 %9.1f us  errors %lld  %s\n", s, rate, q,
                  static_cast<long long>(errors), pass ? "pass" : (attempt < retries ? "fail, retry" : "FAIL"));
      std::fflush(stdout);
      // Let a backlog from an overloaded step clear before the next one.
      std::this_thread::sleep_for(std::chrono::milliseconds(pass ? 100 : 500));
    }
    if (!pass && attempts == 0) {
      out.out_of_time = true;
      break;
    }
    if (!pass) {
      out.first_fail_rate = rate;
      out.first_fail_p99 = p99;
      break;
    }
    out.best_rate = rate;
    rate *= factor;
  }
  return out;
}

}  // namespace

// The learner's position from Drain (waiting at most 1 ms): logged - applied events.
struct LearnerPosition {
  bool ok = false;
  uint64_t applied = 0, logged = 0;
  bool caught_up = false;
};
LearnerPosition DrainOnce(v1::BanditService::Stub& stub, int wait_ms) {
  v1::DrainRequest req;
  req.mutable_max_wait()->set_nanos(wait_ms * 1000000);
  v1::DrainResponse resp;
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
  LearnerPosition p;
  if (!stub.Drain(&ctx, req, &resp).ok()) return p;
  p.ok = true;
  p.applied = resp.applied();
  p.logged = resp.logged();
  p.caught_up = resp.caught_up();
  return p;
}

// --reward_stream: see the comment at the top. Returns the number of failed calls.
int64_t RunRewardStream(const Workload& w, std::vector<Connection>& conns, int k, int64_t n,
                        double fill_seconds, uint64_t seed) {
  const int threads = static_cast<int>(conns.size());
  std::vector<std::vector<std::string>> ids(threads);
  std::atomic<int64_t> errors{0};
  const double fill = RunClosed(ClosedLoop{threads, fill_seconds},
                                [&](int) { return (n + threads - 1) / threads; },
                                [&](int t, int64_t) {
                                  thread_local std::mt19937_64 rng(seed + 7919 * t);
                                  const v1::ChooseRequest req = w.Choose(k, rng);
                                  v1::ChooseResponse resp;
                                  grpc::ClientContext ctx;
                                  w.SetDeadline(&ctx);
                                  const grpc::Status st = conns[t].stub->Choose(&ctx, req, &resp);
                                  if (st.ok()) {
                                    ids[t].push_back(resp.event_id());
                                  } else if (errors.fetch_add(1) == 0) {
                                    std::fprintf(stderr, "reward_stream: Choose: %s\n",
                                                 st.error_message().c_str());
                                  }
                                });
  int64_t made = 0;
  for (const auto& v : ids) made += static_cast<int64_t>(v.size());
  std::printf("reward_stream: %lld decisions made in %.1f s (%.0f Choose/s, K=%d), %lld failed%s\n",
              static_cast<long long>(made), fill, made / fill, k,
              static_cast<long long>(errors.load()),
              made + errors.load() < n ? " (fewer than asked: --fill_seconds bound)" : "");
  // Let the learner apply the decisions first, so the lag below is the rewards' own.
  for (int i = 0; i < 600 && !DrainOnce(*conns[0].stub, 1000).caught_up; ++i) {
  }

  std::atomic<bool> streaming{true};
  std::vector<std::pair<double, int64_t>> lag;  // (seconds into the stream, logged - applied)
  const Clock::time_point start = Clock::now();
  std::thread sampler([&] {
    while (streaming.load()) {
      const LearnerPosition p = DrainOnce(*conns[0].stub, 1);
      if (p.ok) {
        lag.emplace_back(std::chrono::duration<double>(Clock::now() - start).count(),
                         static_cast<int64_t>(p.logged - p.applied));
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(250));
    }
  });
  std::vector<v1::RewardStreamSummary> summaries(threads);
  std::vector<std::thread> writers;
  for (int t = 0; t < threads; ++t) {
    writers.emplace_back([&, t] {
      std::mt19937_64 rng(seed + 104729 * t);
      grpc::ClientContext ctx;
      ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(3600));
      std::unique_ptr<grpc::ClientWriter<v1::RewardRequest>> writer(
          conns[t].stub->RewardStream(&ctx, &summaries[t]));
      for (std::string& id : ids[t]) {
        if (!writer->Write(w.Reward(std::move(id), rng))) break;
      }
      writer->WritesDone();
      if (!writer->Finish().ok()) errors.fetch_add(1);
    });
  }
  for (std::thread& th : writers) th.join();
  const double streamed = std::chrono::duration<double>(Clock::now() - start).count();
  streaming.store(false);
  sampler.join();
  const Clock::time_point stream_end = Clock::now();
  LearnerPosition p;
  for (int i = 0; i < 600; ++i) {
    p = DrainOnce(*conns[0].stub, 1000);
    if (p.caught_up) break;
  }
  const double catch_up = std::chrono::duration<double>(Clock::now() - stream_end).count();

  v1::RewardStreamSummary total;
  for (const auto& s : summaries) {
    total.set_accepted(total.accepted() + s.accepted());
    total.set_duplicate(total.duplicate() + s.duplicate());
    total.set_unknown(total.unknown() + s.unknown());
    total.set_late(total.late() + s.late());
    total.set_invalid(total.invalid() + s.invalid());
  }
  std::printf("reward_stream: %d streams, %lld accepted (duplicate %lld, unknown %lld, late %lld, "
              "invalid %lld) in %.2f s = %.0f rewards/s\n",
              threads, static_cast<long long>(total.accepted()),
              static_cast<long long>(total.duplicate()), static_cast<long long>(total.unknown()),
              static_cast<long long>(total.late()), static_cast<long long>(total.invalid()),
              streamed, total.accepted() / streamed);
  int64_t max_lag = 0;
  for (const auto& [at, l] : lag) max_lag = std::max(max_lag, l);
  std::printf("reward_stream: learner lag (events logged - applied) while streaming: %zu samples, "
              "max %lld",
              lag.size(), static_cast<long long>(max_lag));
  if (!lag.empty()) {
    std::printf(", first %lld at %.1f s, last %lld at %.1f s", static_cast<long long>(lag.front().second),
                lag.front().first, static_cast<long long>(lag.back().second), lag.back().first);
    // Lag per second of stream: a learner that keeps up holds it level.
    const size_t half = lag.size() / 2;
    int64_t first_half = 0, second_half = 0;
    for (size_t i = 0; i < lag.size(); ++i) {
      int64_t& m = i < half ? first_half : second_half;
      m = std::max(m, lag[i].second);
    }
    std::printf("; max in the first half %lld, second half %lld", static_cast<long long>(first_half),
                static_cast<long long>(second_half));
  }
  std::printf("\nreward_stream: learner caught up %.2f s after the last reward (%s; ~%.1f ms of "
              "lag at the stream's rate when it ended)\n",
              catch_up, p.caught_up ? "caught_up" : "NOT caught up within 600 s",
              lag.empty() || total.accepted() == 0
                  ? 0.0
                  : 1000.0 * lag.back().second / (total.accepted() / streamed));
  std::fflush(stdout);
  return errors.load();
}

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "server_load [--mode=closed|open] [--rate=N] [--arms=20,100] [--context_dim=32] "
      "[--find_max_rate] ...  (see the flags)");
  absl::ParseCommandLine(argc, argv);

  LoadOptions o;
  const std::string mode = absl::GetFlag(FLAGS_mode);
  const bool find_max = absl::GetFlag(FLAGS_find_max_rate);
  if (mode != "open" && mode != "closed") {
    std::fprintf(stderr, "server_load: --mode must be open or closed\n");
    return 2;
  }
  o.open = mode == "open" || find_max || absl::GetFlag(FLAGS_burst);
  o.threads = std::clamp(absl::GetFlag(FLAGS_threads), 1, 256);
  o.requests = std::max(1, absl::GetFlag(FLAGS_requests));
  o.phase_seconds = std::clamp(absl::GetFlag(FLAGS_phase_seconds), 0.1, kMaxPhaseSeconds);
  o.rate = absl::GetFlag(FLAGS_rate);
  o.duration_s = std::clamp(absl::GetFlag(FLAGS_duration_s), 0.1, kMaxPhaseSeconds);
  o.max_in_flight = std::clamp(absl::GetFlag(FLAGS_max_in_flight), 1, 100000);
  o.rpc_timeout_ms = std::clamp(absl::GetFlag(FLAGS_rpc_timeout_ms), 10, 60000);
  o.reward_fraction = std::clamp(absl::GetFlag(FLAGS_reward_fraction), 0.0, 1.0);
  o.reward_delay = std::max(0, absl::GetFlag(FLAGS_reward_delay));
  o.seed = absl::GetFlag(FLAGS_seed);
  if (!(o.rate > 0 && o.rate <= kMaxRate)) {
    std::fprintf(stderr, "server_load: --rate must be in (0, %.0f]\n", kMaxRate);
    return 2;
  }
  const double start_rate = absl::GetFlag(FLAGS_start_rate);
  const double step_factor = absl::GetFlag(FLAGS_step_factor);
  const int max_steps = std::clamp(absl::GetFlag(FLAGS_max_steps), 1, 40);
  const double step_seconds = std::clamp(absl::GetFlag(FLAGS_step_seconds), 0.1, 30.0);
  const int min_step_calls = std::clamp(absl::GetFlag(FLAGS_min_step_calls), 0, 1000000);
  // A step's schedule: --step_seconds, longer at low rates for --min_step_calls, bounded.
  const auto step_length = [&](double rate) {
    return std::min(4 * step_seconds, std::max(step_seconds, min_step_calls / rate));
  };
  const int step_retries = std::clamp(absl::GetFlag(FLAGS_step_retries), 0, 3);
  const double target_us = absl::GetFlag(FLAGS_p99_target_us);
  const double search_seconds = std::clamp(absl::GetFlag(FLAGS_search_seconds), 1.0, 600.0);
  if (find_max && (!(start_rate > 0 && start_rate <= kMaxRate) ||
                   !(step_factor > 1.0 && step_factor <= 4.0))) {
    std::fprintf(stderr, "server_load: --start_rate in (0, %.0f], --step_factor in (1, 4]\n",
                 kMaxRate);
    return 2;
  }
  const int arm_pool = std::max(1, absl::GetFlag(FLAGS_arm_pool));
  const int context_dim = std::clamp(absl::GetFlag(FLAGS_context_dim), 1, 100000);
  std::vector<int> ks;
  for (absl::string_view k : absl::StrSplit(absl::GetFlag(FLAGS_arms), ',', absl::SkipEmpty())) {
    const int v = std::atoi(std::string(k).c_str());
    if (v < 1 || v > arm_pool) {
      std::fprintf(stderr, "server_load: candidate count %d must be in [1, --arm_pool]\n", v);
      return 2;
    }
    ks.push_back(v);
  }
  if (ks.empty()) {
    std::fprintf(stderr, "server_load: --arms names no candidate count\n");
    return 2;
  }

  ServerProcess server;
  server.set_extra_args(absl::GetFlag(FLAGS_server_args));
  if (!absl::GetFlag(FLAGS_server_address).empty()) {
    server.UseExisting(absl::GetFlag(FLAGS_server_address));
  } else if (std::string err = server.Start(absl::GetFlag(FLAGS_server_path)); !err.empty()) {
    std::fprintf(stderr, "server_load: %s\n", err.c_str());
    return 1;
  }

  std::vector<Connection> conns(o.threads);
  for (Connection& c : conns) {
    c.channel = NewChannel(server.address());
    if (!c.channel->WaitForConnected(std::chrono::system_clock::now() + std::chrono::seconds(10))) {
      std::fprintf(stderr, "server_load: cannot connect to %s\n", server.address().c_str());
      return 1;
    }
    c.stub = v1::BanditService::NewStub(c.channel);
    c.health_check = std::make_unique<grpc::internal::RpcMethod>(
        "/grpc.health.v1.Health/Check", grpc::internal::RpcMethod::NORMAL_RPC, c.channel);
  }

  const Workload workload("load", arm_pool, context_dim, absl::GetFlag(FLAGS_top_n),
                          o.rpc_timeout_ms);
  {
    v1::CreateModelRequest req;
    v1::ModelSpec* spec = req.mutable_spec();
    spec->set_name(workload.model());
    spec->set_policy(v1::LINUCB);
    spec->set_context_dim(context_dim);
    spec->set_bias(true);
    spec->set_seed(o.seed);
    if (const int w = absl::GetFlag(FLAGS_reward_window_s); w > 0) {
      spec->mutable_reward_window()->set_seconds(w);
    }
    v1::Model resp;
    grpc::ClientContext ctx;
    workload.SetDeadline(&ctx);
    if (grpc::Status s = conns[0].stub->CreateModel(&ctx, req, &resp); !s.ok()) {
      std::fprintf(stderr, "server_load: CreateModel: %s\n", s.error_message().c_str());
      return 1;
    }
  }

  std::printf("server_load: %s, mode %s, %d %s, LinUCB d=%d+bias, K=%s of %d arms, top_n %d, "
              "reward_fraction %.2f after %d decisions\n",
              server.address().c_str(), find_max ? "open (find_max_rate)" : mode.c_str(),
              o.threads, o.open ? "connections" : "client threads", context_dim,
              absl::GetFlag(FLAGS_arms).c_str(), arm_pool, absl::GetFlag(FLAGS_top_n),
              o.reward_fraction, o.reward_delay);
  if (o.open && !find_max) {
    std::printf("open loop: %.0f req/s for %.1f s per phase, at most %d in flight; latency from "
                "the scheduled send time\n",
                o.rate, o.duration_s, o.max_in_flight);
  } else if (!o.open) {
    std::printf("closed loop: %lld requests per thread per phase, at most %.1f s per phase\n",
                static_cast<long long>(o.requests), o.phase_seconds);
  }
  std::fflush(stdout);

  LoadGenerator gen(o, &workload, &conns);
  gen.Warmup(std::max(0, absl::GetFlag(FLAGS_warmup)), ks[0]);

  if (find_max) {
    std::vector<std::pair<std::string, SearchResult>> found;
    if (absl::GetFlag(FLAGS_search_health)) {
      found.emplace_back("health", SearchMaxRate("health", start_rate, step_factor, max_steps,
                                                 step_retries, target_us, search_seconds, [&](double rate) {
                                                   PhaseResult r = gen.Health(rate, step_length(rate));
                                                   return std::make_pair(
                                                       r.Get(0).Quantile(0.99),
                                                       r.Get(0).errors + r.Get(0).shed());
                                                 }));
    }
    for (int k : ks) {
      const std::string name = absl::StrCat("choose_", k);
      found.emplace_back(name, SearchMaxRate(name, start_rate, step_factor, max_steps,
                                             step_retries, target_us, search_seconds, [&](double rate) {
                                               PhaseResult r = gen.ChooseMix(k, rate, step_length(rate));
                                               return std::make_pair(
                                                   r.Get(0).Quantile(0.99),
                                                   r.Get(0).errors + r.Get(0).shed());
                                             }));
    }
    std::printf("\nhighest open-loop rate with p99 <= %.0f us (steps x%.2f, so within %.0f%% "
                "below the true limit):\n",
                target_us, step_factor, 100.0 * (1.0 - 1.0 / step_factor));
    const double health_best = absl::GetFlag(FLAGS_search_health) ? found[0].second.best_rate : 0;
    for (const auto& [name, s] : found) {
      std::printf("  %-12s %8.0f req/s", name.c_str(), s.best_rate);
      if (s.first_fail_rate > 0) {
        std::printf("   (first failing step %.0f req/s, p99 %.1f us)", s.first_fail_rate,
                    s.first_fail_p99);
      } else if (s.out_of_time) {
        std::printf("   (no step failed: the bound of --search_seconds was reached)");
      } else {
        std::printf("   (no step failed: the bound of --max_steps was reached)");
      }
      if (name != "health" && health_best > 0) {
        std::printf("   x%.2f of health", s.best_rate / health_best);
      }
      std::printf("\n");
    }
    if (health_best == 0 && absl::GetFlag(FLAGS_search_health)) {
      std::printf("  note: the empty RPC itself misses p99 <= %.0f us at the lowest rate: the target "
                  "is below this machine's noise floor at the moment, so a 0 for Choose says "
                  "nothing about the server\n",
                  target_us);
    }
    server.Stop();
    return 0;
  }

  if (const int64_t n = absl::GetFlag(FLAGS_reward_stream); n > 0) {
    const int64_t failed = RunRewardStream(workload, conns, ks[0], n,
                                           std::clamp(absl::GetFlag(FLAGS_fill_seconds), 1.0, kMaxPhaseSeconds),
                                           o.seed);
    server.Stop();
    return failed == 0 ? 0 : 3;
  }

  if (absl::GetFlag(FLAGS_burst)) {
    // Capacity: given, or the closed-loop Choose throughput at --threads.
    double capacity = absl::GetFlag(FLAGS_capacity);
    const int k = ks[0];
    if (capacity <= 0) {
      LoadOptions closed = o;
      closed.open = false;
      LoadGenerator measure(closed, &workload, &conns);
      PrintHeader();
      PhaseResult r = measure.ChooseMix(k);
      PrintPhase(r);
      capacity = r.Get(0).Throughput();
      std::printf("measured capacity: %.0f Choose/s (closed loop, %d threads)\n", capacity,
                  o.threads);
    }
    if (!(capacity > 0)) {
      std::fprintf(stderr, "server_load: no capacity to scale the burst by\n");
      return 1;
    }
    struct BurstPhase {
      std::string name;
      double factor;
      double seconds;
    };
    const std::vector<BurstPhase> phases = {
        {"before", absl::GetFlag(FLAGS_base_factor), absl::GetFlag(FLAGS_before_s)},
        {"burst", absl::GetFlag(FLAGS_burst_factor), absl::GetFlag(FLAGS_burst_s)},
        {"after", absl::GetFlag(FLAGS_base_factor), absl::GetFlag(FLAGS_after_s)}};
    RssSampler rss(server.pid());
    const double rss_start = RssSampler::ReadMib(server.pid());
    std::vector<PhaseResult> results;
    for (size_t i = 0; i < phases.size(); ++i) {
      const BurstPhase& ph = phases[i];
      const double rate = std::clamp(capacity * ph.factor, 1.0, kMaxRate);
      const double seconds = std::clamp(ph.seconds, 0.1, kMaxPhaseSeconds);
      std::printf("\n== %s: %.0f Choose/s (%.2f x capacity) for %.0f s\n", ph.name.c_str(), rate,
                  ph.factor, seconds);
      PrintHeader();
      rss.SetPhase(static_cast<int>(i));
      results.push_back(gen.ChooseMix(k, rate, seconds));
      PrintPhase(results.back());
    }
    const double rss_end = RssSampler::ReadMib(server.pid());
    std::printf(
        "\nburst summary: capacity %.0f Choose/s, K=%d; shed = RESOURCE_EXHAUSTED; "
        "latency of admitted (successful) Choose calls from the scheduled send time\n",
        capacity, k);
    // p99 snd: from the actual send, without the generator's lateness.
    std::printf("%-7s %8s %8s %8s %6s %7s %9s %9s %9s %9s %8s %9s %9s\n", "phase", "rate/s", "ok",
                "shed", "err", "shed%", "p50 us", "p99 us", "p99.9 us", "p99 snd", "drain s",
                "RSS max", "RSS end");
    for (size_t i = 0; i < phases.size(); ++i) {
      const CallStats& c = results[i].Get(0);
      const CallStats& rw = results[i].Get(1);
      const RssSampler::Stat st = rss.Get(static_cast<int>(i));
      std::printf(
          "%-7s %8.0f %8lld %8lld %6lld %6.1f%% %9.1f %9.1f %9.1f %9.1f %8.2f %7.1fMi %7.1fMi\n",
          phases[i].name.c_str(), capacity * phases[i].factor, static_cast<long long>(c.ok()),
          static_cast<long long>(c.shed()), static_cast<long long>(c.errors),
          100.0 * c.ShedFraction(), c.Quantile(0.5), c.Quantile(0.99), c.Quantile(0.999),
          c.FromSendQuantile(0.99), results[i].open->seconds - phases[i].seconds, st.max_mib,
          st.last_mib);
      std::printf("%-7s %8s %8lld %8lld %6lld %6.1f%%  (rewards mixed in)\n", "", "",
                  static_cast<long long>(rw.ok()), static_cast<long long>(rw.shed()),
                  static_cast<long long>(rw.errors), 100.0 * rw.ShedFraction());
    }
    const double base_p99 = results[0].Get(0).Quantile(0.99);
    const double base_send_p99 = results[0].Get(0).FromSendQuantile(0.99);
    if (base_send_p99 > 0) {
      std::printf(
          "admitted p99 from the actual send: burst x%.2f, after x%.2f of the unloaded %.1f us\n",
          results[1].Get(0).FromSendQuantile(0.99) / base_send_p99,
          results[2].Get(0).FromSendQuantile(0.99) / base_send_p99, base_send_p99);
    }
    if (base_p99 > 0) {
      std::printf("admitted p99: burst x%.2f, after x%.2f of the unloaded (before) p99 %.1f us\n",
                  results[1].Get(0).Quantile(0.99) / base_p99,
                  results[2].Get(0).Quantile(0.99) / base_p99, base_p99);
    }
    std::printf(
        "server RSS: %.1f MiB at the start, max %.1f before, max %.1f during the burst, "
        "%.1f at the end\n",
        rss_start, rss.Get(0).max_mib, rss.Get(1).max_mib, rss_end);
    std::fflush(stdout);
    int64_t other_errors = 0;
    for (const PhaseResult& r : results) other_errors += r.Get(0).errors + r.Get(1).errors;
    server.Stop();
    return other_errors == 0 ? 0 : 3;
  }

  int64_t errors = 0;
  // Runs one phase and, when this tool started the server, charges the server's CPU time from
  // the phase's start until its learner caught up after it (Drain) to the phase's calls.
  const auto measured = [&](auto run_phase) {
    const pid_t pid = server.pid();
    const double cpu0 = pid > 0 ? ProcessCpuSeconds(pid) : 0;
    PhaseResult r = run_phase();
    if (pid > 0) {
      for (int i = 0; i < 120 && !DrainOnce(*conns[0].stub, 999).caught_up; ++i) {
      }
      int64_t calls = 0;
      for (const CallStats& c : r.calls) calls += c.ok() + c.shed() + c.errors;
      if (calls > 0) {
        r.calls[0].server_cpu_us_per_call = (ProcessCpuSeconds(pid) - cpu0) * 1e6 / calls;
      }
    }
    return r;
  };
  PrintHeader();
  PhaseResult health;
  if (absl::GetFlag(FLAGS_health_phase)) {
    health = measured([&] { return gen.Health(); });
    PrintPhase(health);
  } else {
    CallStats none;
    none.name = "health";
    health.calls.push_back(std::move(none));
  }
  std::vector<CallStats> others;
  if (!o.open) {
    PhaseResult gm = measured([&] { return gen.GetModel(); });
    PrintPhase(gm);
    others.push_back(gm.calls[0]);
  }
  for (int k : ks) {
    PhaseResult r = measured([&] { return gen.ChooseMix(k); });
    PrintPhase(r);
    for (CallStats& c : r.calls) others.push_back(std::move(c));
  }
  if (absl::GetFlag(FLAGS_reward_unary)) {
    PhaseResult r = measured([&] { return gen.RewardUnary(); });
    PrintPhase(r);
    others.push_back(r.calls[0]);
  }
  PrintRatios(health.calls[0], others, o.open);
  server.Stop();
  errors += health.calls[0].errors + health.calls[0].shed();
  for (const CallStats& c : others) errors += c.errors + c.shed();
  return errors == 0 ? 0 : 3;
}
