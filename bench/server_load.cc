// server_load: closed-loop load against the real bandit-server binary over loopback.
//
// Starts bandit-server on a fresh temporary data directory (port 0, --port_file), creates one
// LinUCB model (context_dim 15, bias) and runs, phase by phase, from --threads client threads,
// --requests RPCs per thread of each kind:
//   health    grpc.health.v1.Health/Check: the "empty" RPC, the cost of gRPC + loopback alone
//   getmodel  BanditService/GetModel: an RPC of our own service that touches no RocksDB write
//   choose_K  Choose with a random dense context and K random candidates (one phase per K)
//   reward    Reward for --reward_fraction of the decisions made by the Choose phases
// and prints throughput and latency quantiles for each, plus Choose / empty ratios measured in
// the same run. Every loop is bounded; the server is stopped (SIGTERM, then SIGKILL) at the end
// and the temporary directory removed. A benchmark, not a test: it asserts nothing.
//
// Health/Check is called the way a generated stub calls a method (a RpcMethod registered on the
// channel and grpc::internal::BlockingUnaryCall) but with raw ByteBuffers, because Debian's gRPC
// ships no generated health stub: the request (empty service name) encodes to zero bytes and a
// SERVING response is the two bytes 08 01.
#include <fcntl.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <grpcpp/grpcpp.h>
#include <grpcpp/impl/client_unary_call.h>
#include <grpcpp/impl/rpc_method.h>
#include <grpcpp/support/byte_buffer.h>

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
ABSL_FLAG(int, threads, 2, "client threads (each with its own connection)");
ABSL_FLAG(int, requests, 20000, "RPCs per thread per phase");
ABSL_FLAG(std::string, candidates, "20,100", "comma-separated candidate counts K (one Choose phase each)");
ABSL_FLAG(int, arm_pool, 1000, "distinct arm ids candidates are drawn from");
ABSL_FLAG(int, top_n, 1, "ChooseRequest.top_n (0: the full ranking)");
ABSL_FLAG(double, reward_fraction, 0.1, "fraction of decisions that get a Reward");
ABSL_FLAG(int, warmup, 500, "unmeasured Health/Check calls per thread before the phases");
ABSL_FLAG(uint64_t, seed, 1, "seed of the contexts, candidates and rewards");

namespace {

using Clock = std::chrono::steady_clock;
namespace v1 = bandit::v1;

constexpr int kContextDim = 15;
constexpr int kStartupTimeoutMs = 20000;
constexpr int kRpcTimeoutMs = 10000;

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
                                     "--port=0",
                                     "--port_file=" + port_file,
                                     "--metrics_port=0"};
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

 private:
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

void SetDeadline(grpc::ClientContext* ctx) {
  ctx->set_deadline(std::chrono::system_clock::now() + std::chrono::milliseconds(kRpcTimeoutMs));
}

// One thread's view of the server.
struct Client {
  std::shared_ptr<grpc::Channel> channel;
  std::unique_ptr<v1::BanditService::Stub> stub;
  // Registered on the channel, as a generated stub registers its methods.
  std::unique_ptr<grpc::internal::RpcMethod> health_check;
  std::mt19937_64 rng;
  std::vector<std::string> rewardable;  // event ids of decisions picked for a Reward
};

grpc::Status HealthCheck(Client& c) {
  grpc::ClientContext ctx;
  SetDeadline(&ctx);
  // HealthCheckRequest{service: ""} is zero bytes (one empty slice: a ByteBuffer with no slice
  // at all is not a message).
  grpc::Slice empty;
  grpc::ByteBuffer request(&empty, 1);
  grpc::ByteBuffer response;
  grpc::Status status = grpc::internal::BlockingUnaryCall(c.channel.get(), *c.health_check, &ctx,
                                                          request, &response);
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

struct PhaseResult {
  std::string name;
  int64_t ok = 0;
  int64_t errors = 0;
  std::string first_error;
  double seconds = 0.0;
  std::vector<double> latency_us;  // sorted
  double Throughput() const { return seconds > 0 ? ok / seconds : 0.0; }
  double Quantile(double q) const {
    if (latency_us.empty()) return 0.0;
    const size_t i = std::min(latency_us.size() - 1,
                              static_cast<size_t>(q * static_cast<double>(latency_us.size())));
    return latency_us[i];
  }
};

// Runs `calls(t)` RPCs of `call` on every client thread at once and collects the latencies.
template <typename Call>
PhaseResult RunPhase(const std::string& name, std::vector<Client>& clients,
                     const std::vector<int>& calls, Call call) {
  const int n = static_cast<int>(clients.size());
  std::vector<std::vector<double>> lat(n);
  std::vector<int64_t> errors(n, 0);
  std::vector<std::string> first_error(n);
  std::atomic<int> ready{0};
  std::atomic<bool> go{false};
  std::vector<std::thread> threads;
  Clock::time_point start;
  for (int t = 0; t < n; ++t) {
    threads.emplace_back([&, t] {
      lat[t].reserve(calls[t]);
      ready.fetch_add(1);
      while (!go.load(std::memory_order_acquire)) std::this_thread::yield();
      for (int i = 0; i < calls[t]; ++i) {
        const auto t0 = Clock::now();
        grpc::Status s = call(clients[t], i);
        const auto t1 = Clock::now();
        if (s.ok()) {
          lat[t].push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
        } else if (errors[t]++ == 0) {
          first_error[t] = absl::StrCat(s.error_code(), ": ", s.error_message());
        }
      }
    });
  }
  while (ready.load() < n) std::this_thread::yield();
  start = Clock::now();
  go.store(true, std::memory_order_release);
  for (std::thread& th : threads) th.join();
  PhaseResult r;
  r.name = name;
  r.seconds = std::chrono::duration<double>(Clock::now() - start).count();
  for (int t = 0; t < n; ++t) {
    r.latency_us.insert(r.latency_us.end(), lat[t].begin(), lat[t].end());
    r.errors += errors[t];
    if (r.first_error.empty()) r.first_error = first_error[t];
  }
  r.ok = static_cast<int64_t>(r.latency_us.size());
  std::sort(r.latency_us.begin(), r.latency_us.end());
  return r;
}

void Print(const PhaseResult& r) {
  std::printf("%-12s %8lld ok %5lld err %9.0f req/s   p50 %8.1f us  p90 %8.1f us  p99 %8.1f us\n",
              r.name.c_str(), static_cast<long long>(r.ok), static_cast<long long>(r.errors),
              r.Throughput(), r.Quantile(0.5), r.Quantile(0.9), r.Quantile(0.99));
  if (r.errors > 0) std::printf("             first error: %s\n", r.first_error.c_str());
  std::fflush(stdout);
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage(
      "server_load [--server_path=PATH] [--threads=2] [--requests=20000] [--candidates=20,100]");
  absl::ParseCommandLine(argc, argv);
  const int threads = std::max(1, absl::GetFlag(FLAGS_threads));
  const int requests = std::max(1, absl::GetFlag(FLAGS_requests));
  const int arm_pool = std::max(1, absl::GetFlag(FLAGS_arm_pool));
  std::vector<int> ks;
  for (absl::string_view k : absl::StrSplit(absl::GetFlag(FLAGS_candidates), ',', absl::SkipEmpty())) {
    const int v = std::atoi(std::string(k).c_str());
    if (v < 1 || v > arm_pool) {
      std::fprintf(stderr, "server_load: candidate count %d must be in [1, --arm_pool]\n", v);
      return 2;
    }
    ks.push_back(v);
  }

  ServerProcess server;
  if (std::string err = server.Start(absl::GetFlag(FLAGS_server_path)); !err.empty()) {
    std::fprintf(stderr, "server_load: %s\n", err.c_str());
    return 1;
  }

  std::vector<Client> clients(threads);
  for (int t = 0; t < threads; ++t) {
    clients[t].channel = NewChannel(server.address());
    if (!clients[t].channel->WaitForConnected(std::chrono::system_clock::now() +
                                              std::chrono::seconds(10))) {
      std::fprintf(stderr, "server_load: cannot connect to %s\n", server.address().c_str());
      return 1;
    }
    clients[t].stub = v1::BanditService::NewStub(clients[t].channel);
    clients[t].health_check = std::make_unique<grpc::internal::RpcMethod>(
        "/grpc.health.v1.Health/Check", grpc::internal::RpcMethod::NORMAL_RPC, clients[t].channel);
    clients[t].rng.seed(absl::GetFlag(FLAGS_seed) * 7919 + t);
  }

  const std::string model = "load";
  {
    v1::CreateModelRequest req;
    v1::ModelSpec* spec = req.mutable_spec();
    spec->set_name(model);
    spec->set_policy(v1::LINUCB);
    spec->set_context_dim(kContextDim);
    spec->set_bias(true);
    spec->set_seed(absl::GetFlag(FLAGS_seed));
    v1::Model resp;
    grpc::ClientContext ctx;
    SetDeadline(&ctx);
    if (grpc::Status s = clients[0].stub->CreateModel(&ctx, req, &resp); !s.ok()) {
      std::fprintf(stderr, "server_load: CreateModel: %s\n", s.error_message().c_str());
      return 1;
    }
  }
  std::vector<std::string> arm_ids(arm_pool);
  for (int a = 0; a < arm_pool; ++a) arm_ids[a] = absl::StrCat("arm-", a);

  std::printf("server_load: %s, %d threads x %d requests per phase, LinUCB d=%d+bias, top_n %d\n",
              server.address().c_str(), threads, requests, kContextDim, absl::GetFlag(FLAGS_top_n));

  const std::vector<int> per_thread(threads, requests);
  RunPhase("warmup", clients, std::vector<int>(threads, std::max(0, absl::GetFlag(FLAGS_warmup))),
           [](Client& c, int) { return HealthCheck(c); });

  std::vector<PhaseResult> results;
  results.push_back(
      RunPhase("health", clients, per_thread, [](Client& c, int) { return HealthCheck(c); }));
  Print(results.back());
  results.push_back(RunPhase("getmodel", clients, per_thread, [&](Client& c, int) {
    v1::GetModelRequest req;
    req.set_name(model);
    v1::Model resp;
    grpc::ClientContext ctx;
    SetDeadline(&ctx);
    return c.stub->GetModel(&ctx, req, &resp);
  }));
  Print(results.back());

  const double reward_fraction = std::clamp(absl::GetFlag(FLAGS_reward_fraction), 0.0, 1.0);
  const int top_n = absl::GetFlag(FLAGS_top_n);
  std::vector<PhaseResult> choose;
  for (int k : ks) {
    choose.push_back(RunPhase(absl::StrCat("choose_", k), clients, per_thread, [&](Client& c, int) {
      // Request building is inside the timed call; at d=15, K<=100 it is a few microseconds.
      v1::ChooseRequest req;
      req.set_model(model);
      req.set_top_n(top_n);
      std::normal_distribution<double> normal(0.0, 1.0);
      for (int j = 0; j < kContextDim; ++j) req.mutable_context()->add_dense(normal(c.rng));
      // K distinct arms: Floyd's sampling over the pool.
      std::vector<int> picked;
      picked.reserve(k);
      for (int j = arm_pool - k; j < arm_pool; ++j) {
        const int r = std::uniform_int_distribution<int>(0, j)(c.rng);
        picked.push_back(std::find(picked.begin(), picked.end(), r) == picked.end() ? r : j);
      }
      for (int a : picked) req.add_candidates()->set_arm_id(arm_ids[a]);
      v1::ChooseResponse resp;
      grpc::ClientContext ctx;
      SetDeadline(&ctx);
      grpc::Status s = c.stub->Choose(&ctx, req, &resp);
      if (s.ok() && std::uniform_real_distribution<double>(0, 1)(c.rng) < reward_fraction) {
        c.rewardable.push_back(resp.event_id());
      }
      return s;
    }));
    Print(choose.back());
  }

  std::vector<int> reward_calls(threads);
  for (int t = 0; t < threads; ++t) reward_calls[t] = static_cast<int>(clients[t].rewardable.size());
  PhaseResult reward = RunPhase("reward", clients, reward_calls, [&](Client& c, int i) {
    v1::RewardRequest req;
    req.set_event_id(c.rewardable[i]);
    req.set_model(model);
    req.set_reward(std::bernoulli_distribution(0.3)(c.rng) ? 1.0 : 0.0);
    v1::RewardResponse resp;
    grpc::ClientContext ctx;
    SetDeadline(&ctx);
    return c.stub->Reward(&ctx, req, &resp);
  });
  Print(reward);

  const PhaseResult& empty = results[0];
  std::printf("\nratios against the empty RPC (health), same run:\n");
  for (const PhaseResult& r : choose) {
    std::printf("  %-10s p50 latency x%.2f  throughput x%.2f  (vs getmodel: p50 x%.2f, "
                "throughput x%.2f)\n",
                r.name.c_str(), r.Quantile(0.5) / empty.Quantile(0.5),
                r.Throughput() / empty.Throughput(), r.Quantile(0.5) / results[1].Quantile(0.5),
                r.Throughput() / results[1].Throughput());
  }
  server.Stop();
  int64_t errors = reward.errors + empty.errors + results[1].errors;
  for (const PhaseResult& r : choose) errors += r.errors;
  return errors == 0 ? 0 : 3;
}
