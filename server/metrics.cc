#include "server/metrics.h"

#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstring>

#include "absl/strings/str_cat.h"
#include "bandit/absl_compat.h"

namespace server {

std::string RenderMetrics(const BanditCore& core) {
  const ServerCounters& c = core.counters();
  std::string out;
  auto counter = [&](std::string_view name, std::string_view help, int64_t v) {
    absl::StrAppend(&out, "# HELP ", bandit::Sv(name), " ", bandit::Sv(help), "\n# TYPE ",
                    bandit::Sv(name), " counter\n", bandit::Sv(name), " ", v, "\n");
  };
  auto gauge = [&](std::string_view name, std::string_view help, double v) {
    absl::StrAppend(&out, "# HELP ", bandit::Sv(name), " ", bandit::Sv(help), "\n# TYPE ",
                    bandit::Sv(name), " gauge\n", bandit::Sv(name), " ", v, "\n");
  };
  counter("bandit_choose_total", "Choose requests answered.", c.choose.load());
  counter("bandit_rewards_accepted_total", "Rewards accepted.", c.rewards_accepted.load());
  counter("bandit_rewards_duplicate_total", "Rewards for an already rewarded event.",
          c.rewards_duplicate.load());
  counter("bandit_rewards_unknown_total", "Rewards for an unknown event id.",
          c.rewards_unknown.load());
  counter("bandit_rewards_late_total", "Rewards after the reward window.", c.rewards_late.load());
  counter("bandit_rewards_invalid_total", "Rewards rejected as invalid.", c.rewards_invalid.load());
  counter("bandit_invalid_requests_total", "Requests rejected as invalid.",
          c.invalid_requests.load());
  counter("bandit_resource_exhausted_total", "Requests shed because the learner lagged.",
          c.resource_exhausted.load());
  absl::StrAppend(&out,
                  "# HELP bandit_errors_total Internal errors by kind (retried or dropped).\n",
                  "# TYPE bandit_errors_total counter\n");
  for (int k = 0; k < static_cast<int>(ErrorKind::kNumKinds); ++k) {
    const auto kind = static_cast<ErrorKind>(k);
    absl::StrAppend(&out, "bandit_errors_total{kind=\"", ErrorKindName(kind), "\"} ",
                    c.error_count(kind), "\n");
  }
  counter("bandit_activations_total", "Deferred decisions activated.", c.activations.load());
  gauge("bandit_learner_lag_p50_ms", "Choose to the posterior that includes it, median (ms).",
        c.learner_lag.QuantileMicros(0.5) / 1000.0);
  gauge("bandit_learner_lag_p99_ms", "Choose to the posterior that includes it, p99 (ms).",
        c.learner_lag.QuantileMicros(0.99) / 1000.0);
  gauge("bandit_learner_lag_events", "Events logged but not yet applied.",
        static_cast<double>(core.learner_lag()));
  gauge("bandit_cached_arms", "Arm posteriors in the hot-arm cache.",
        static_cast<double>(core.cached_arms()));
  absl::StrAppend(&out, "# HELP bandit_model_decisions Decisions answered per model.\n",
                  "# TYPE bandit_model_decisions counter\n");
  for (const auto& m : core.models()) {
    absl::StrAppend(&out, "bandit_model_decisions{model=\"", m->name(), "\"} ",
                    m->runtime->decisions.load(), "\n");
  }
  return out;
}

absl::Status MetricsServer::Start(int port) {
  fd_ = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd_ < 0) return absl::InternalError(absl::StrCat("metrics socket: ", std::strerror(errno)));
  int one = 1;
  ::setsockopt(fd_, SOL_SOCKET, SO_REUSEADDR, &one, sizeof(one));
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_ANY);
  addr.sin_port = htons(static_cast<uint16_t>(port));
  if (::bind(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)) != 0 ||
      ::listen(fd_, 16) != 0) {
    const std::string err = std::strerror(errno);
    ::close(fd_);
    fd_ = -1;
    return absl::UnavailableError(absl::StrCat("metrics port ", port, ": ", err));
  }
  thread_ = std::thread([this] { Loop(); });
  return absl::OkStatus();
}

void MetricsServer::Stop() {
  stop_ = true;
  if (thread_.joinable()) thread_.join();
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

void MetricsServer::Loop() {
  while (!stop_) {
    pollfd p{fd_, POLLIN, 0};
    if (::poll(&p, 1, 200) <= 0) continue;
    int c = ::accept(fd_, nullptr, nullptr);
    if (c < 0) continue;
    timeval tv{1, 0};
    ::setsockopt(c, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
    char buf[2048];
    const ssize_t n = ::recv(c, buf, sizeof(buf) - 1, 0);
    std::string_view req(buf, n > 0 ? static_cast<size_t>(n) : 0);
    std::string resp;
    if (req.substr(0, 13) == "GET /metrics " || req.substr(0, 13) == "GET /metrics?") {
      const std::string body = RenderMetrics(*core_);
      resp = absl::StrCat(
          "HTTP/1.0 200 OK\r\nContent-Type: text/plain; version=0.0.4\r\nContent-Length: ",
          body.size(), "\r\n\r\n", body);
    } else if (req.substr(0, 12) == "GET /healthz") {
      resp = "HTTP/1.0 200 OK\r\nContent-Length: 3\r\n\r\nok\n";
    } else {
      resp = "HTTP/1.0 404 Not Found\r\nContent-Length: 0\r\n\r\n";
    }
    size_t off = 0;
    while (off < resp.size()) {
      const ssize_t w = ::send(c, resp.data() + off, resp.size() - off, MSG_NOSIGNAL);
      if (w <= 0) break;
      off += static_cast<size_t>(w);
    }
    ::close(c);
  }
}

}  // namespace server
