#include "tests/integration/nats_cluster.h"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/inotify.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <utility>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"

extern char** environ;

namespace integration {
namespace {

// A monitoring request that takes longer than this counts as "no answer" (the node is busy
// or gone); it bounds one probe, it is not a wait for a condition.
constexpr int kHttpTimeoutMs = 2000;

bool Executable(const std::string& path) { return !path.empty() && access(path.c_str(), X_OK) == 0; }

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// `count` distinct free loopback TCP ports: all bound at once (so they differ), then released
// for nats-server to bind. Another process could take one in between; the node would then fail
// to start and Start reports it with its log.
absl::StatusOr<std::vector<int>> FreePorts(int count) {
  std::vector<int> fds, ports;
  absl::Status status = absl::OkStatus();
  for (int i = 0; i < count && status.ok(); ++i) {
    const int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd < 0) {
      status = absl::InternalError(absl::StrCat("socket: ", strerror(errno)));
      break;
    }
    fds.push_back(fd);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    addr.sin_port = 0;
    socklen_t len = sizeof(addr);
    if (bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0 ||
        getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len) != 0) {
      status = absl::InternalError(absl::StrCat("bind/getsockname: ", strerror(errno)));
      break;
    }
    ports.push_back(ntohs(addr.sin_port));
  }
  for (int fd : fds) close(fd);
  if (!status.ok()) return status;
  return ports;
}

}  // namespace

std::string FindNatsServer() {
  if (const char* env = std::getenv("BANDIT_NATS_SERVER"); env != nullptr && *env != '\0') {
    return Executable(env) ? std::string(env) : "";
  }
  for (const char* path : {"/usr/sbin/nats-server", "/usr/bin/nats-server"}) {
    if (Executable(path)) return path;
  }
  return "";
}

NatsCluster::NatsCluster(NatsClusterOptions options, std::string root)
    : options_(std::move(options)), root_(std::move(root)) {}

absl::StatusOr<std::unique_ptr<NatsCluster>> NatsCluster::Start(const NatsClusterOptions& options) {
  NatsClusterOptions resolved = options;
  if (resolved.binary.empty()) resolved.binary = FindNatsServer();
  if (!Executable(resolved.binary)) {
    return absl::FailedPreconditionError(
        absl::StrCat("no nats-server executable (tried '", resolved.binary,
                     "', $BANDIT_NATS_SERVER, /usr/sbin/nats-server; Debian: apt-get install "
                     "nats-server)"));
  }
  if (resolved.nodes < 1) return absl::InvalidArgumentError("NatsCluster: nodes must be >= 1");
  char tmpl[] = "/tmp/bandit-nats-XXXXXX";
  if (mkdtemp(tmpl) == nullptr) return absl::InternalError("mkdtemp failed");
  std::unique_ptr<NatsCluster> cluster(new NatsCluster(std::move(resolved), tmpl));
  absl::StatusOr<std::vector<int>> ports = FreePorts(3 * cluster->options_.nodes);
  if (!ports.ok()) return ports.status();
  for (int i = 0; i < cluster->options_.nodes; ++i) {
    Node node;
    node.name = absl::StrCat("n", i);
    node.client_port = (*ports)[3 * i];
    node.monitor_port = (*ports)[3 * i + 1];
    node.cluster_port = (*ports)[3 * i + 2];
    node.config_file = absl::StrCat(cluster->root_, "/", node.name, ".conf");
    node.log_file = absl::StrCat(cluster->root_, "/", node.name, ".log");
    cluster->nodes_.push_back(std::move(node));
  }
  if (absl::Status s = cluster->WriteConfigs(); !s.ok()) return s;
  cluster->inotify_fd_ = inotify_init1(IN_CLOEXEC | IN_NONBLOCK);
  if (cluster->inotify_fd_ < 0) {
    return absl::InternalError(absl::StrCat("inotify_init1: ", strerror(errno)));
  }
  inotify_add_watch(cluster->inotify_fd_, cluster->root_.c_str(), IN_MODIFY);
  for (int i = 0; i < cluster->size(); ++i) {
    if (absl::Status s = cluster->Launch(i); !s.ok()) return s;
  }
  if (absl::Status s = cluster->WaitForMetaLeader(); !s.ok()) return s;
  return cluster;
}

NatsCluster::~NatsCluster() {
  for (Node& node : nodes_) {
    if (node.pid > 0) {
      kill(node.pid, SIGKILL);
      while (waitpid(node.pid, nullptr, 0) < 0 && errno == EINTR) {
      }
      node.pid = -1;
    }
  }
  if (inotify_fd_ >= 0) close(inotify_fd_);
  std::error_code ec;
  std::filesystem::remove_all(root_, ec);
}

absl::Status NatsCluster::WriteConfigs() {
  std::vector<std::string> routes;
  for (const Node& node : nodes_) {
    routes.push_back(absl::StrCat("nats-route://127.0.0.1:", node.cluster_port));
  }
  for (const Node& node : nodes_) {
    const std::string store = absl::StrCat(root_, "/", node.name, "/jetstream");
    std::error_code ec;
    std::filesystem::create_directories(store, ec);
    if (ec) return absl::InternalError(absl::StrCat("mkdir ", store, ": ", ec.message()));
    std::ofstream out(node.config_file);
    // Small JetStream limits: a test never needs more, and several clusters may run at once.
    out << "server_name: " << node.name << "\n"
        << "listen: 127.0.0.1:" << node.client_port << "\n"
        << "http: 127.0.0.1:" << node.monitor_port << "\n"
        << "jetstream {\n  store_dir: \"" << store << "\"\n"
        << "  max_memory_store: 64MB\n  max_file_store: 1GB\n}\n"
        << "cluster {\n  name: bandit-test\n  listen: 127.0.0.1:" << node.cluster_port << "\n"
        << "  routes: [\n    " << absl::StrJoin(routes, "\n    ") << "\n  ]\n}\n";
    if (!out) return absl::InternalError(absl::StrCat("cannot write ", node.config_file));
  }
  return absl::OkStatus();
}

absl::Status NatsCluster::Launch(int i) {
  Node& node = nodes_[i];
  std::vector<std::string> args = {options_.binary, "-c", node.config_file};
  std::vector<char*> argv;
  for (std::string& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_addopen(&actions, STDOUT_FILENO, node.log_file.c_str(),
                                   O_WRONLY | O_CREAT | O_APPEND, 0644);
  posix_spawn_file_actions_adddup2(&actions, STDOUT_FILENO, STDERR_FILENO);
  pid_t pid = -1;
  const int rc = posix_spawn(&pid, options_.binary.c_str(), &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  if (rc != 0) return absl::InternalError(absl::StrCat("posix_spawn nats-server: ", strerror(rc)));
  node.pid = pid;
  // Up means its monitoring endpoint answers (it opens it after the client listener).
  return WaitUntil(absl::StrCat(node.name, " answers /varz"), [&](std::string* last) -> absl::StatusOr<bool> {
    int status = 0;
    if (waitpid(node.pid, &status, WNOHANG) == node.pid) {
      node.pid = -1;
      return absl::UnavailableError(absl::StrCat("nats-server ", node.name,
                                                 " exited during start-up (status ", status,
                                                 "); log:\n", LogTail(i)));
    }
    absl::StatusOr<std::string> varz = HttpGet(i, "/varz");
    *last = varz.ok() ? "answering" : varz.status().ToString();
    return varz.ok();
  });
}

std::vector<std::string> NatsCluster::client_urls() const {
  std::vector<std::string> urls;
  for (int i = 0; i < size(); ++i) urls.push_back(client_url(i));
  return urls;
}

std::string NatsCluster::client_url(int node) const {
  return absl::StrCat("nats://127.0.0.1:", nodes_[node].client_port);
}

std::string NatsCluster::server_name(int node) const { return nodes_[node].name; }

bool NatsCluster::running(int node) const { return nodes_[node].pid > 0; }

absl::Status NatsCluster::Kill(int i) {
  Node& node = nodes_[i];
  if (node.pid <= 0) return absl::FailedPreconditionError(node.name + " is not running");
  kill(node.pid, SIGKILL);
  while (waitpid(node.pid, nullptr, 0) < 0 && errno == EINTR) {
  }
  node.pid = -1;
  return absl::OkStatus();
}

absl::Status NatsCluster::Restart(int i, bool wait_for_meta_leader) {
  if (nodes_[i].pid > 0) return absl::FailedPreconditionError(nodes_[i].name + " is running");
  if (absl::Status s = Launch(i); !s.ok()) return s;
  return wait_for_meta_leader ? WaitForMetaLeader() : absl::OkStatus();
}

absl::StatusOr<std::string> NatsCluster::HttpGet(int i, const std::string& path) const {
  const Node& node = nodes_[i];
  const int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) return absl::InternalError(absl::StrCat("socket: ", strerror(errno)));
  timeval tv{kHttpTimeoutMs / 1000, (kHttpTimeoutMs % 1000) * 1000};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
  setsockopt(fd, SOL_SOCKET, SO_SNDTIMEO, &tv, sizeof(tv));
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  addr.sin_port = htons(static_cast<uint16_t>(node.monitor_port));
  if (connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0) {
    const std::string err = strerror(errno);
    close(fd);
    return absl::UnavailableError(absl::StrCat(node.name, " monitoring port ", node.monitor_port,
                                               ": ", err));
  }
  const std::string request =
      absl::StrCat("GET ", path, " HTTP/1.0\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n");
  if (send(fd, request.data(), request.size(), MSG_NOSIGNAL) != static_cast<ssize_t>(request.size())) {
    close(fd);
    return absl::UnavailableError(absl::StrCat(node.name, ": monitoring request not sent"));
  }
  std::string response;
  char buf[8192];
  for (;;) {
    const ssize_t n = recv(fd, buf, sizeof(buf), 0);
    if (n > 0) {
      response.append(buf, static_cast<size_t>(n));
      continue;
    }
    if (n < 0 && errno == EINTR) continue;
    break;  // EOF, timeout or error: judge what arrived
  }
  close(fd);
  const size_t body = response.find("\r\n\r\n");
  const std::string status_line = response.substr(0, response.find("\r\n"));
  if (body == std::string::npos || status_line.find(" 200") == std::string::npos) {
    return absl::UnavailableError(absl::StrCat(node.name, " GET ", path, ": '", status_line, "'"));
  }
  return response.substr(body + 4);
}

absl::StatusOr<JetStreamView> NatsCluster::Inspect(int i, const std::string& stream) const {
  absl::StatusOr<std::string> body = HttpGet(i, "/jsz?accounts=true&streams=true&consumers=true");
  if (!body.ok()) return body.status();
  const nlohmann::json jsz = nlohmann::json::parse(*body, nullptr, /*allow_exceptions=*/false);
  if (jsz.is_discarded()) return absl::UnavailableError(nodes_[i].name + ": /jsz is not JSON");
  JetStreamView view;
  if (jsz.contains("meta_cluster") && jsz["meta_cluster"].is_object()) {
    view.meta_leader = jsz["meta_cluster"].value("leader", "");
  }
  if (jsz.contains("account_details") && jsz["account_details"].is_array()) {
    for (const nlohmann::json& account : jsz["account_details"]) {
      if (!account.contains("stream_detail") || !account["stream_detail"].is_array()) continue;
      for (const nlohmann::json& s : account["stream_detail"]) {
        if (s.value("name", "") != stream) continue;
        view.has_stream = true;
        if (s.contains("cluster")) view.stream_leader = s["cluster"].value("leader", "");
        if (s.contains("state")) view.stream_last_seq = s["state"].value("last_seq", uint64_t{0});
        if (s.contains("consumer_detail") && s["consumer_detail"].is_array()) {
          view.consumers_hosted = static_cast<int>(s["consumer_detail"].size());
        }
      }
    }
  }
  return view;
}

bool NatsCluster::IsRunningNode(const std::string& name) const {
  for (const Node& node : nodes_) {
    if (node.name == name) return node.pid > 0;
  }
  return false;
}

absl::Status NatsCluster::WaitForMetaLeader() {
  return WaitUntil("every running node reports the same meta leader",
                   [&](std::string* last) -> absl::StatusOr<bool> {
                     std::string leader;
                     last->clear();
                     bool agreed = true;
                     for (int i = 0; i < size(); ++i) {
                       if (!running(i)) continue;
                       absl::StatusOr<JetStreamView> view = Inspect(i, "");
                       const std::string seen = view.ok() ? view->meta_leader : "?";
                       absl::StrAppend(last, nodes_[i].name, "->'", seen, "' ");
                       if (!view.ok() || !IsRunningNode(seen) ||
                           (!leader.empty() && seen != leader)) {
                         agreed = false;
                       }
                       if (leader.empty()) leader = seen;
                     }
                     return agreed;
                   });
}

absl::Status NatsCluster::WaitForNoStreamLeader(int node, const std::string& stream) {
  return WaitUntil(absl::StrCat(nodes_[node].name, " reports no leader for stream ", stream),
                   [&](std::string* last) -> absl::StatusOr<bool> {
                     absl::StatusOr<JetStreamView> view = Inspect(node, stream);
                     if (!view.ok()) {
                       *last = view.status().ToString();
                       return false;
                     }
                     *last = absl::StrCat("has_stream=", view->has_stream, " leader='",
                                          view->stream_leader, "' meta='", view->meta_leader, "'");
                     return view->has_stream && view->stream_leader.empty();
                   });
}

absl::Status NatsCluster::WaitForStreamCurrent(const std::string& stream, uint64_t min_last_seq) {
  return WaitUntil(absl::StrCat("every running node holds stream ", stream, " up to sequence ",
                                min_last_seq, " with a leader"),
                   [&](std::string* last) -> absl::StatusOr<bool> {
                     last->clear();
                     bool current = true;
                     std::string leader;
                     for (int i = 0; i < size(); ++i) {
                       if (!running(i)) continue;
                       absl::StatusOr<JetStreamView> view = Inspect(i, stream);
                       if (!view.ok()) {
                         absl::StrAppend(last, nodes_[i].name, ": ", view.status().message(), "; ");
                         current = false;
                         continue;
                       }
                       absl::StrAppend(last, nodes_[i].name, ": last_seq=", view->stream_last_seq,
                                       " leader='", view->stream_leader, "'; ");
                       // A node goes on naming a killed leader until it hears of the next.
                       if (!view->has_stream || !IsRunningNode(view->stream_leader) ||
                           (!leader.empty() && view->stream_leader != leader) ||
                           view->stream_last_seq < min_last_seq) {
                         current = false;
                       }
                       if (leader.empty()) leader = view->stream_leader;
                     }
                     return current;
                   });
}

absl::Status NatsCluster::WaitUntil(
    const std::string& what, const std::function<absl::StatusOr<bool>(std::string* last)>& check) {
  std::string last;
  for (int poll = 0;; ++poll) {
    if (poll > 0) AwaitLogActivity();
    absl::StatusOr<bool> done = check(&last);
    if (!done.ok()) return done.status();
    if (*done) return absl::OkStatus();
    if (poll + 1 >= options_.poll.max_polls) {
      return absl::UnavailableError(absl::StrCat("'", what, "' still false after ",
                                                 options_.poll.max_polls, " polls; last: ", last,
                                                 "\n", AllLogTails()));
    }
  }
}

void NatsCluster::AwaitLogActivity() const {
  pollfd pfd{inotify_fd_, POLLIN, 0};
  if (::poll(&pfd, 1, static_cast<int>(options_.poll.max_wait.count())) > 0) {
    char events[4096];
    while (read(inotify_fd_, events, sizeof(events)) > 0) {
    }
  }
}

std::string NatsCluster::LogTail(int node, size_t max_bytes) const {
  std::string log = ReadFile(nodes_[node].log_file);
  if (log.size() > max_bytes) log = "..." + log.substr(log.size() - max_bytes);
  return log;
}

std::string NatsCluster::AllLogTails(size_t max_bytes) const {
  std::string out;
  for (int i = 0; i < size(); ++i) {
    absl::StrAppend(&out, "--- ", nodes_[i].name, running(i) ? "" : " (not running)", " log:\n",
                    LogTail(i, max_bytes), "\n");
  }
  return out;
}

}  // namespace integration
