// Runs the real bandit-server binary as a child process for integration tests.
//
// Each harness owns a fresh temporary root (mkdtemp under /tmp) holding the RocksDB directory
// (root/data), the port file and the server's combined stdout/stderr (root/server.log). The
// server binds a free loopback port (--port=0) and announces it through the port file; Start and
// Restart wait for that file (bounded, ~20 s) and for the channel to connect. Kill (SIGKILL) and
// Stop (SIGTERM) end the process; Restart starts it again on the same data directory, on a new
// port, so callers must re-read stub() after a restart. The destructor kills a running server
// and removes the root.
//
// Threading: stub() and channel() may be used from several threads while the server runs; Start,
// Kill, Stop and Restart must not race with each other or with stub() calls on other threads.
#ifndef TESTS_INTEGRATION_SERVER_HARNESS_H_
#define TESTS_INTEGRATION_SERVER_HARNESS_H_

#include <sys/types.h>

#include <memory>
#include <string>
#include <vector>

#include <grpcpp/grpcpp.h>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "bandit/v1/bandit.grpc.pb.h"

namespace integration {

struct ServerOptions {
  // Path of the bandit-server executable. Default: BANDIT_SERVER_PATH from the build.
  std::string binary;
  // --expiry_interval_ms; 0 keeps the server's default (100 ms).
  int expiry_interval_ms = 0;
  // Further flags passed verbatim, e.g. "--max_learner_lag=10".
  std::vector<std::string> extra_flags;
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
  // SIGTERM and wait for exit (SIGKILL after 20 s). Internal if the exit is not clean (status 0).
  absl::Status Stop();
  // Starts the server again on the same data directory (after Kill or Stop).
  absl::Status Restart();

  bool running() const { return pid_ > 0; }
  pid_t pid() const { return pid_; }
  const std::string& address() const { return address_; }
  const std::string& data_dir() const { return data_dir_; }
  std::shared_ptr<grpc::Channel> channel() const { return channel_; }
  bandit::v1::BanditService::Stub& stub() const { return *stub_; }

  // Last `max_bytes` of the server's stdout/stderr, for failure messages.
  std::string LogTail(size_t max_bytes = 4000) const;

 private:
  ServerHarness(ServerOptions options, std::string root);
  absl::Status Launch();
  // Waits for the child; returns its wait status, or -1 if `timeout_ms` passed first.
  int WaitForExit(int timeout_ms);

  ServerOptions options_;
  std::string root_;
  std::string data_dir_;
  std::string port_file_;
  std::string log_file_;
  pid_t pid_ = -1;
  std::string address_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<bandit::v1::BanditService::Stub> stub_;
};

// A ClientContext with a deadline `timeout_ms` from now (default 10 s), so a hung server fails a
// test instead of blocking it.
std::unique_ptr<grpc::ClientContext> MakeContext(int timeout_ms = 10000);

// The same code and message as an absl::Status, so testutil::StatusIs applies to RPC results.
absl::Status ToAbsl(const grpc::Status& status);

}  // namespace integration

#endif  // TESTS_INTEGRATION_SERVER_HARNESS_H_
