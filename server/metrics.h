// Prometheus text exposition of the server's counters, served over plain HTTP on its own port
// (GET /metrics; anything else is 404). A deliberately tiny HTTP/1.0 responder: one thread,
// one connection at a time, which is all a scraper needs.
//
// Threading: Start() launches the thread; Stop() ends it.
#ifndef SERVER_METRICS_H_
#define SERVER_METRICS_H_

#include <atomic>
#include <string>
#include <thread>

#include "absl/status/status.h"
#include "server/bandit_core.h"

namespace server {

// The exposition text for the current state.
std::string RenderMetrics(const BanditCore& core);

class MetricsServer {
 public:
  explicit MetricsServer(const BanditCore* core) : core_(core) {}
  ~MetricsServer() { Stop(); }
  // Binds 0.0.0.0:port. Fails if the port is taken.
  absl::Status Start(int port);
  void Stop();

 private:
  void Loop();
  const BanditCore* core_;
  int fd_ = -1;
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

}  // namespace server

#endif  // SERVER_METRICS_H_
