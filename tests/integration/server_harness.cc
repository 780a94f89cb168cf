#include "tests/integration/server_harness.h"

#include <fcntl.h>
#include <grpcpp/generic/generic_stub.h>
#include <signal.h>
#include <poll.h>
#include <spawn.h>
#include <sys/inotify.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <future>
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

// Start-up signals completion through the port file and then the health service; both are
// polled (PollPolicy's defaults cover a cold RocksDB open on a loaded 2-core machine).
constexpr int kHealthRpcTimeoutMs = 2000;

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
  if (ec)
    return absl::InternalError(absl::StrCat("mkdir ", harness->data_dir_, ": ", ec.message()));
  if (absl::Status s = harness->Launch(); !s.ok()) return s;
  return harness;
}

ServerHarness::~ServerHarness() {
  if (pid_ > 0) {
    kill(pid_, SIGKILL);
    Reap();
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
  const int rc =
      posix_spawn(&pid, options_.binary.c_str(), &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  if (rc != 0) return absl::InternalError(absl::StrCat("posix_spawn: ", strerror(rc)));
  pid_ = pid;

  // The server writes the port file under a temporary name and renames it into place, so a
  // complete line means the whole address. Wait for that rename with inotify (an event the
  // kernel reports), re-checking the child between events.
  const PollPolicy policy;
  const int inotify = inotify_init1(IN_CLOEXEC);
  if (inotify < 0) return absl::InternalError(absl::StrCat("inotify_init1: ", strerror(errno)));
  inotify_add_watch(inotify, root_.c_str(), IN_MOVED_TO | IN_CLOSE_WRITE);
  std::string contents;
  for (int poll = 0;; ++poll) {
    contents = ReadFile(port_file_);
    if (!contents.empty() && contents.back() == '\n') break;
    int status = 0;
    if (waitpid(pid_, &status, WNOHANG) == pid_) {
      pid_ = -1;
      close(inotify);
      return absl::UnavailableError(absl::StrCat("bandit-server exited during start-up (status ",
                                                 status, "); log:\n", LogTail()));
    }
    if (poll + 1 >= policy.max_polls) {
      close(inotify);
      return absl::UnavailableError(absl::StrCat("bandit-server wrote no port file in ",
                                                 policy.max_polls, " polls; log:\n", LogTail()));
    }
    // Returns at the next file event in the root (or after max_wait, to look at the child).
    pollfd pfd{inotify, POLLIN, 0};
    if (::poll(&pfd, 1, static_cast<int>(policy.max_wait.count())) > 0) {
      char events[4096];
      static_cast<void>(read(inotify, events, sizeof(events)));
    }
  }
  close(inotify);
  address_ = std::string(absl::StripAsciiWhitespace(contents));
  channel_ = grpc::CreateChannel(address_, options_.credentials ? options_.credentials
                                                                : grpc::InsecureChannelCredentials());
  // Ready means the health service says so. Until the channel connects a Check fails fast with
  // UNAVAILABLE, which is one more poll.
  absl::StatusOr<ServingStatus> health = WaitFor<ServingStatus>(
      "Health/Check answers SERVING",
      [&]() -> absl::StatusOr<ServingStatus> {
        absl::StatusOr<ServingStatus> s = CheckHealth(channel_);
        if (s.ok() || absl::IsUnavailable(s.status()) || absl::IsDeadlineExceeded(s.status())) {
          return s.ok() ? *s : ServingStatus::kUnknown;
        }
        return s;
      },
      [&](ServingStatus s) {
        return s == ServingStatus::kServing ||
               (options_.accept_not_serving && s == ServingStatus::kNotServing);
      },
      [](ServingStatus s) { return absl::StrCat("status ", static_cast<int>(s)); },
      // Between checks: gRPC reports when the channel connects.
      [&] {
        channel_->WaitForConnected(std::chrono::system_clock::now() + policy.max_wait);
      },
      policy);
  if (!health.ok()) {
    return absl::UnavailableError(absl::StrCat("bandit-server at ", address_, " is not serving: ",
                                               health.status().ToString(), "; log:\n", LogTail()));
  }
  stub_ = bandit::v1::BanditService::NewStub(channel_);
  return absl::OkStatus();
}

int ServerHarness::Reap() {
  int status = 0;
  while (waitpid(pid_, &status, 0) < 0 && errno == EINTR) {
  }
  pid_ = -1;
  return status;
}

absl::Status ServerHarness::Kill() {
  if (pid_ <= 0) return absl::FailedPreconditionError("server is not running");
  kill(pid_, SIGKILL);
  Reap();
  stub_.reset();
  channel_.reset();
  return absl::OkStatus();
}

absl::Status ServerHarness::Stop() {
  if (pid_ <= 0) return absl::FailedPreconditionError("server is not running");
  kill(pid_, SIGTERM);
  const int status = Reap();
  stub_.reset();
  channel_.reset();
  if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) {
    return absl::InternalError(
        absl::StrCat("bandit-server did not exit cleanly on SIGTERM (wait status ", status,
                     "); log:\n", LogTail()));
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

absl::StatusOr<ServingStatus> CheckHealth(const std::shared_ptr<grpc::Channel>& channel,
                                          const std::string& service) {
  // grpc.health.v1.HealthCheckRequest{service = 1}, encoded by hand: the health proto's generated
  // code is not installed.
  std::string request_bytes;
  if (!service.empty()) {
    request_bytes.push_back(0x0A);
    request_bytes.push_back(static_cast<char>(service.size()));
    request_bytes += service;
  }
  grpc::Slice slice(request_bytes);
  grpc::ByteBuffer request(&slice, 1);
  grpc::ByteBuffer response;
  grpc::GenericStub generic(channel);
  auto context = MakeContext(kHealthRpcTimeoutMs);
  std::promise<grpc::Status> done;
  generic.UnaryCall(context.get(), "/grpc.health.v1.Health/Check", grpc::StubOptions(), &request,
                    &response, [&](grpc::Status s) { done.set_value(s); });
  const grpc::Status status = done.get_future().get();
  if (!status.ok()) return ToAbsl(status);
  return DecodeHealthResponse(response);
}

absl::StatusOr<ServingStatus> DecodeHealthResponse(const grpc::ByteBuffer& response) {
  std::vector<grpc::Slice> slices;
  if (!response.Dump(&slices).ok()) return absl::InternalError("unreadable health response");
  std::string bytes;
  for (const grpc::Slice& s : slices)
    bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
  // HealthCheckResponse{status = 1 (varint)}; an empty message is status 0 (UNKNOWN).
  if (bytes.empty()) return ServingStatus::kUnknown;
  if (bytes.size() == 2 && bytes[0] == 0x08 && bytes[1] >= 0 && bytes[1] <= 3) {
    return static_cast<ServingStatus>(bytes[1]);
  }
  return absl::InternalError("unexpected health response bytes");
}

void ServerHarness::AwaitLearnerProgress(std::chrono::milliseconds max_wait) {
  bandit::v1::DrainRequest req;
  req.set_after_applied(last_applied_.load());
  req.mutable_max_wait()->set_nanos(static_cast<int32_t>(
      std::min<int64_t>(max_wait.count(), 999) * 1000 * 1000));
  bandit::v1::DrainResponse resp;
  if (stub().Drain(MakeContext().get(), req, &resp).ok()) last_applied_.store(resp.applied());
}

absl::StatusOr<bandit::v1::GetRegretResponse> GetRegret(ServerHarness& server,
                                                        const std::string& model) {
  bandit::v1::GetRegretRequest req;
  req.set_model(model);
  bandit::v1::GetRegretResponse resp;
  grpc::Status s = server.stub().GetRegret(MakeContext().get(), req, &resp);
  if (!s.ok()) return ToAbsl(s);
  return resp;
}

absl::StatusOr<bandit::v1::GetArmResponse> GetArm(ServerHarness& server, const std::string& model,
                                                  const std::string& arm) {
  bandit::v1::GetArmRequest req;
  req.set_model(model);
  req.set_arm_id(arm);
  bandit::v1::GetArmResponse resp;
  grpc::Status s = server.stub().GetArm(MakeContext().get(), req, &resp);
  if (!s.ok()) return ToAbsl(s);
  return resp;
}

std::string RegretCounters(const bandit::v1::GetRegretResponse& r) {
  return absl::StrCat("decisions=", r.decisions(), " finalized=", r.finalized(),
                      " pending=", r.pending(), " rewards_received=", r.rewards_received(),
                      " defaulted=", r.defaulted(), " late_rewards=", r.late_rewards(),
                      " duplicate_rewards=", r.duplicate_rewards(),
                      " unknown_rewards=", r.unknown_rewards());
}

absl::StatusOr<bandit::v1::GetRegretResponse> WaitForRegret(
    ServerHarness& server, const std::string& model, const std::string& what,
    const std::function<bool(const bandit::v1::GetRegretResponse&)>& done,
    const PollPolicy& policy) {
  return WaitFor<bandit::v1::GetRegretResponse>(
      absl::StrCat(model, ": ", what), [&] { return GetRegret(server, model); }, done,
      RegretCounters, [&] { server.AwaitLearnerProgress(policy.max_wait); }, policy);
}

int64_t TotalUpdates(const std::vector<bandit::v1::GetArmResponse>& arms) {
  int64_t total = 0;
  for (const bandit::v1::GetArmResponse& arm : arms) total += arm.update_count();
  return total;
}

absl::StatusOr<std::vector<bandit::v1::GetArmResponse>> WaitForArms(
    ServerHarness& server, const std::string& model, const std::vector<std::string>& arms,
    const std::string& what,
    const std::function<bool(const std::vector<bandit::v1::GetArmResponse>&)>& done,
    const PollPolicy& policy) {
  using Arms = std::vector<bandit::v1::GetArmResponse>;
  return WaitFor<Arms>(
      absl::StrCat(model, ": ", what),
      [&]() -> absl::StatusOr<Arms> {
        Arms out;
        for (const std::string& arm : arms) {
          absl::StatusOr<bandit::v1::GetArmResponse> got = GetArm(server, model, arm);
          if (!got.ok()) return got.status();
          out.push_back(*std::move(got));
        }
        return out;
      },
      done,
      [](const Arms& got) {
        std::string s = "update_count";
        for (const bandit::v1::GetArmResponse& arm : got) {
          absl::StrAppend(&s, " ", arm.arm_id(), "=", arm.update_count());
        }
        return absl::StrCat(s, " (total ", TotalUpdates(got), ")");
      },
      [&] { server.AwaitLearnerProgress(policy.max_wait); }, policy);
}

}  // namespace integration
