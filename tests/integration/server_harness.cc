#include "tests/integration/server_harness.h"

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <system_error>
#include <thread>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"

extern char** environ;

namespace integration {
namespace {

using Clock = std::chrono::system_clock;  // gRPC deadlines take system_clock time points

// Process start-up is the one thing that has no completion signal but the port file, so the
// harness polls for it; 20 s covers a cold RocksDB open on a loaded 2-core machine.
constexpr int kStartupTimeoutMs = 20000;
constexpr int kPollMs = 10;
constexpr int kStopTimeoutMs = 20000;

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

}  // namespace

std::string DefaultServerPath() {
#ifdef BANDIT_SERVER_PATH
  return BANDIT_SERVER_PATH;
#else
  return "";
#endif
}

std::unique_ptr<grpc::ClientContext> MakeContext(int timeout_ms) {
  auto context = std::make_unique<grpc::ClientContext>();
  context->set_deadline(Clock::now() + std::chrono::milliseconds(timeout_ms));
  return context;
}

absl::Status ToAbsl(const grpc::Status& status) {
  // grpc::StatusCode and absl::StatusCode share their numbering (both follow google.rpc.Code).
  return absl::Status(static_cast<absl::StatusCode>(status.error_code()), status.error_message());
}

ServerHarness::ServerHarness(ServerOptions options, std::string root)
    : options_(std::move(options)),
      root_(std::move(root)),
      data_dir_(root_ + "/data"),
      port_file_(root_ + "/port"),
      log_file_(root_ + "/server.log") {}

absl::StatusOr<std::unique_ptr<ServerHarness>> ServerHarness::Start(const ServerOptions& options) {
  ServerOptions resolved = options;
  if (resolved.binary.empty()) resolved.binary = DefaultServerPath();
  if (resolved.binary.empty() || access(resolved.binary.c_str(), X_OK) != 0) {
    return absl::FailedPreconditionError(
        absl::StrCat("no bandit-server executable at '", resolved.binary, "'"));
  }
  char tmpl[] = "/tmp/bandit-integ-XXXXXX";
  if (mkdtemp(tmpl) == nullptr) return absl::InternalError("mkdtemp failed");
  std::unique_ptr<ServerHarness> harness(new ServerHarness(std::move(resolved), tmpl));
  std::error_code ec;
  std::filesystem::create_directory(harness->data_dir_, ec);
  if (ec) return absl::InternalError(absl::StrCat("mkdir ", harness->data_dir_, ": ", ec.message()));
  if (absl::Status s = harness->Launch(); !s.ok()) return s;
  return harness;
}

ServerHarness::~ServerHarness() {
  if (pid_ > 0) {
    kill(pid_, SIGKILL);
    WaitForExit(kStopTimeoutMs);
  }
  std::error_code ec;
  std::filesystem::remove_all(root_, ec);
}

absl::Status ServerHarness::Launch() {
  std::error_code ec;
  std::filesystem::remove(port_file_, ec);
  std::vector<std::string> args = {options_.binary, "--data_dir=" + data_dir_, "--port=0",
                                   "--port_file=" + port_file_};
  if (options_.expiry_interval_ms > 0) {
    args.push_back(absl::StrCat("--expiry_interval_ms=", options_.expiry_interval_ms));
  }
  for (const std::string& flag : options_.extra_flags) args.push_back(flag);
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);

  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, STDOUT_FILENO, log_file_.c_str(),
                                   O_WRONLY | O_CREAT | O_APPEND, 0644);
  posix_spawn_file_actions_adddup2(&actions, STDOUT_FILENO, STDERR_FILENO);
  pid_t pid = -1;
  const int rc = posix_spawn(&pid, options_.binary.c_str(), &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  if (rc != 0) return absl::InternalError(absl::StrCat("posix_spawn: ", strerror(rc)));
  pid_ = pid;

  const auto deadline = Clock::now() + std::chrono::milliseconds(kStartupTimeoutMs);
  std::string contents;
  for (;;) {
    // The server writes the file under a temporary name and renames it, so a complete line
    // means the whole address.
    contents = ReadFile(port_file_);
    if (!contents.empty() && contents.back() == '\n') break;
    int status = 0;
    if (waitpid(pid_, &status, WNOHANG) == pid_) {
      pid_ = -1;
      return absl::UnavailableError(absl::StrCat("bandit-server exited during start-up (status ",
                                                 status, "); log:\n", LogTail()));
    }
    if (Clock::now() > deadline) {
      return absl::UnavailableError(
          absl::StrCat("bandit-server wrote no port file in ", kStartupTimeoutMs, " ms; log:\n",
                       LogTail()));
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(kPollMs));
  }
  address_ = std::string(absl::StripAsciiWhitespace(contents));
  channel_ = grpc::CreateChannel(address_, grpc::InsecureChannelCredentials());
  if (!channel_->WaitForConnected(Clock::now() + std::chrono::seconds(10))) {
    return absl::UnavailableError(
        absl::StrCat("could not connect to ", address_, "; log:\n", LogTail()));
  }
  stub_ = bandit::v1::BanditService::NewStub(channel_);
  return absl::OkStatus();
}

int ServerHarness::WaitForExit(int timeout_ms) {
  const auto deadline = Clock::now() + std::chrono::milliseconds(timeout_ms);
  for (;;) {
    int status = 0;
    const pid_t r = waitpid(pid_, &status, WNOHANG);
    if (r == pid_ || (r < 0 && errno == ECHILD)) {
      pid_ = -1;
      return status;
    }
    if (Clock::now() > deadline) return -1;
    std::this_thread::sleep_for(std::chrono::milliseconds(kPollMs));
  }
}

absl::Status ServerHarness::Kill() {
  if (pid_ <= 0) return absl::FailedPreconditionError("server is not running");
  kill(pid_, SIGKILL);
  WaitForExit(kStopTimeoutMs);
  stub_.reset();
  channel_.reset();
  return absl::OkStatus();
}

absl::Status ServerHarness::Stop() {
  if (pid_ <= 0) return absl::FailedPreconditionError("server is not running");
  kill(pid_, SIGTERM);
  int status = WaitForExit(kStopTimeoutMs);
  stub_.reset();
  channel_.reset();
  if (status == -1) {
    kill(pid_, SIGKILL);
    WaitForExit(kStopTimeoutMs);
    return absl::DeadlineExceededError(
        absl::StrCat("bandit-server ignored SIGTERM for ", kStopTimeoutMs, " ms; log:\n", LogTail()));
  }
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) {
    return absl::InternalError(absl::StrCat("bandit-server did not exit cleanly on SIGTERM (wait status ",
                                            status, "); log:\n", LogTail()));
  }
  return absl::OkStatus();
}

absl::Status ServerHarness::Restart() {
  if (pid_ > 0) return absl::FailedPreconditionError("server is still running");
  return Launch();
}

std::string ServerHarness::LogTail(size_t max_bytes) const {
  std::string log = ReadFile(log_file_);
  if (log.size() > max_bytes) log = "..." + log.substr(log.size() - max_bytes);
  return log;
}

}  // namespace integration
