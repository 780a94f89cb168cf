// Runs the real bandit-server binary as a child process for integration tests.
//
// Each harness owns a fresh temporary root (mkdtemp under /tmp) holding the RocksDB directory
// (root/data), the port file and the server's combined stdout/stderr (root/server.log). The
// server binds a free loopback port (--port=0) and announces it through the port file; Start and
// Restart wait (a bounded number of polls) for that file and then until grpc.health.v1.Health/Check
// answers SERVING. Kill (SIGKILL) and Stop (SIGTERM) end the process and reap it with a blocking
// waitpid; Restart starts it again on the same data directory, on a new port, so callers must
// re-read stub() after a restart. The destructor kills a running server and removes the root.
//
// Waiting: tests never sleep and never assert how long something took. They
// wait for a condition the server reports (GetRegret counters, GetArm update counts, health) with
// WaitFor / WaitForRegret / WaitForArms below: a bounded number of polls, waiting on the server
// between them (Drain: the learner's progress), failing with the last observed values when the
// condition never holds.
//
// Threading: stub() and channel() may be used from several threads while the server runs; Start,
// Kill, Stop and Restart must not race with each other or with stub() calls on other threads.
#ifndef TESTS_INTEGRATION_SERVER_HARNESS_H_
#define TESTS_INTEGRATION_SERVER_HARNESS_H_

#include <grpcpp/grpcpp.h>
#include <grpcpp/impl/rpc_method.h>
#include <grpcpp/support/sync_stream.h>
#include <sys/types.h>

#include <atomic>
#include <chrono>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "bandit/v1/bandit.grpc.pb.h"

namespace integration {

struct ServerOptions {
  // Path of the bandit-server executable. Default: BANDIT_SERVER_PATH from the build.
  std::string binary;
  // --expiry_interval_ms; 0 keeps the server's default (100 ms).
  int expiry_interval_ms = 0;
  // Further flags passed verbatim, e.g. "--max_learner_lag=10".
  std::vector<std::string> extra_flags;
  // Credentials of channel() (and the start-up health checks); null means plaintext. A server
  // started with --tls_cert needs grpc::SslCredentials here.
  std::shared_ptr<grpc::ChannelCredentials> credentials;
  // Start and Restart return once Health/Check answers SERVING; with this set, once it answers
  // NOT_SERVING too (a server whose background checksum pass found its data directory damaged
  // may turn NOT_SERVING before the first check).
  bool accept_not_serving = false;
};

// The server path the build configured, or "" when the build has no bandit-server target.
std::string DefaultServerPath();

class ServerHarness {
 public:
  // Creates the temporary root and starts the server. Returns FailedPrecondition when there is no
  // server binary, Unavailable (with the tail of the server log) when it does not come up.
  static absl::StatusOr<std::unique_ptr<ServerHarness>> Start(const ServerOptions& options);

  ServerHarness(const ServerHarness&) = delete;
  ServerHarness& operator=(const ServerHarness&) = delete;
  // Kills a running server (SIGKILL) and removes the temporary root.
  ~ServerHarness();

  // SIGKILL and reap: no shutdown code runs, exactly like a crash.
  absl::Status Kill();
  // SIGTERM and wait for exit (blocking waitpid; a server that ignores SIGTERM hangs the test
  // until ctest's TIMEOUT). Internal if the exit is not clean (status 0).
  absl::Status Stop();
  // Starts the server again on the same data directory (after Kill or Stop).
  absl::Status Restart();

  bool running() const { return pid_ > 0; }
  pid_t pid() const { return pid_; }
  const std::string& address() const { return address_; }
  const std::string& data_dir() const { return data_dir_; }
  std::shared_ptr<grpc::Channel> channel() const { return channel_; }
  bandit::v1::BanditService::Stub& stub() const { return *stub_; }

  // Blocks until the server's learner applies an event past the last one this harness saw (a
  // Drain RPC; the server waits at most `max_wait`). What WaitForRegret / WaitForArms wait on
  // between polls. Thread-safe.
  void AwaitLearnerProgress(std::chrono::milliseconds max_wait);

  // Last `max_bytes` of the server's stdout/stderr, for failure messages.
  std::string LogTail(size_t max_bytes = 4000) const;

 private:
  ServerHarness(ServerOptions options, std::string root);
  absl::Status Launch();
  // Blocks until the child exits; returns its wait status.
  int Reap();

  ServerOptions options_;
  std::string root_;
  std::string data_dir_;
  std::string port_file_;
  std::string log_file_;
  pid_t pid_ = -1;
  std::atomic<uint64_t> last_applied_{0};  // from the last Drain answer
  std::string address_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<bandit::v1::BanditService::Stub> stub_;
};

// A ClientContext with a deadline `timeout_ms` from now (default 60 s), so a hung server fails a
// test instead of blocking it. Generous because a slow call is not a failure: under ASan on a
// loaded 2-core machine one GetRegret over 20,000 pending decisions took more than 10 s.
std::unique_ptr<grpc::ClientContext> MakeContext(int timeout_ms = 60000);

// The same code and message as an absl::Status, so testutil::StatusIs applies to RPC results.
absl::Status ToAbsl(const grpc::Status& status);

// grpc.health.v1.HealthCheckResponse.ServingStatus.
enum class ServingStatus { kUnknown = 0, kServing = 1, kNotServing = 2, kServiceUnknown = 3 };

// One grpc.health.v1.Health/Check call for `service` ("" = the whole server) over `channel`.
absl::StatusOr<ServingStatus> CheckHealth(const std::shared_ptr<grpc::Channel>& channel,
                                          const std::string& service = "");
// A grpc.health.v1.HealthCheckResponse, as raw bytes (the health proto's generated code is not
// installed): its status, or INTERNAL for bytes that are not one.
absl::StatusOr<ServingStatus> DecodeHealthResponse(const grpc::ByteBuffer& response);

// grpc.health.v1.Health/Watch for the whole server: each Read returns the next status the
// server reports (it sends one at once, then one per change). The health proto's generated code
// is not installed, so the messages are raw bytes (see CheckHealth).
class HealthWatch {
 public:
  explicit HealthWatch(std::shared_ptr<grpc::Channel> channel)
      : channel_(std::move(channel)),
        method_("/grpc.health.v1.Health/Watch", grpc::internal::RpcMethod::SERVER_STREAMING,
                channel_),
        context_(MakeContext(60000)) {
    grpc::Slice empty;
    const grpc::ByteBuffer request(&empty, 1);  // HealthCheckRequest{service: ""}
    reader_.reset(grpc::internal::ClientReaderFactory<grpc::ByteBuffer>::Create(
        channel_.get(), method_, context_.get(), request));
  }
  ~HealthWatch() { context_->TryCancel(); }

  absl::StatusOr<ServingStatus> Next() {
    grpc::ByteBuffer response;
    if (!reader_->Read(&response)) return absl::UnavailableError("health watch ended");
    return DecodeHealthResponse(response);
  }

 private:
  std::shared_ptr<grpc::Channel> channel_;
  grpc::internal::RpcMethod method_;
  std::unique_ptr<grpc::ClientContext> context_;
  std::unique_ptr<grpc::ClientReader<grpc::ByteBuffer>> reader_;
};

// How WaitFor polls: at most `max_polls` probes. Between two probes the caller's `between`
// waits on the server, never on a client-side timer: WaitForRegret / WaitForArms call Drain,
// which returns as soon as the learner applies an event past the last one seen (or after
// `max_wait`, server-side, when nothing happens, e.g. while a reward window runs out). The bound
// is a number of polls, not a time; the defaults are generous on purpose: a loaded machine makes
// the wait longer, never the test fail.
struct PollPolicy {
  int max_polls = 4000;
  std::chrono::milliseconds max_wait{50};
};

// Probes until `done(value)` holds and returns that value, calling `between()` before every
// probe but the first. Errors: the probe's own error (an RPC that failed ends the wait);
// DeadlineExceeded after policy.max_polls probes, naming `what` and describe(last value).
template <typename T>
absl::StatusOr<T> WaitFor(const std::string& what, const std::function<absl::StatusOr<T>()>& probe,
                          const std::function<bool(const T&)>& done,
                          const std::function<std::string(const T&)>& describe,
                          const std::function<void()>& between,
                          const PollPolicy& policy = PollPolicy()) {
  for (int poll = 0;; ++poll) {
    if (poll > 0) between();
    absl::StatusOr<T> value = probe();
    if (!value.ok() || done(*value)) return value;
    if (poll + 1 >= policy.max_polls) {
      return absl::DeadlineExceededError(absl::StrCat(
          "'", what, "' still false after ", policy.max_polls, " polls; last: ", describe(*value)));
    }
  }
}

// GetRegret / GetArm for a model on the running server (MakeContext's default deadline).
absl::StatusOr<bandit::v1::GetRegretResponse> GetRegret(ServerHarness& server,
                                                        const std::string& model);
absl::StatusOr<bandit::v1::GetArmResponse> GetArm(ServerHarness& server, const std::string& model,
                                                  const std::string& arm);

// The counters of a GetRegretResponse on one line, for failure messages.
std::string RegretCounters(const bandit::v1::GetRegretResponse& regret);

// Polls GetRegret(model) until `done` holds; the error names `what` and the last counters.
absl::StatusOr<bandit::v1::GetRegretResponse> WaitForRegret(
    ServerHarness& server, const std::string& model, const std::string& what,
    const std::function<bool(const bandit::v1::GetRegretResponse&)>& done,
    const PollPolicy& policy = PollPolicy());

// Polls GetArm for each of `arms` until `done` holds for their responses (in `arms` order); the
// error names `what` and the last update counts.
absl::StatusOr<std::vector<bandit::v1::GetArmResponse>> WaitForArms(
    ServerHarness& server, const std::string& model, const std::vector<std::string>& arms,
    const std::string& what,
    const std::function<bool(const std::vector<bandit::v1::GetArmResponse>&)>& done,
    const PollPolicy& policy = PollPolicy());

// The sum of update_count over `arms`: how many finalised decisions the posteriors learned from.
int64_t TotalUpdates(const std::vector<bandit::v1::GetArmResponse>& arms);

}  // namespace integration

#endif  // TESTS_INTEGRATION_SERVER_HARNESS_H_
