// The Prometheus endpoint of bandit-server, on prometheus-cpp (pull Exposer: civetweb, plain
// HTTP, GET /metrics) bound to the configured metrics_address, never to more than it names.
//
// GET /healthz answers 200 from the same threads without reading the core (Docker HEALTHCHECK).
//
// Two sources feed one exposition:
//  - per-RPC counters and latency histograms, recorded as calls finish by a gRPC interceptor
//    (server/rpc_metrics.h) that main.cc registers with the ServerBuilder;
//  - the core's state, read only when Prometheus scrapes (a prometheus::Collectable over
//    BanditCore): its counters, the learner lag, the hot-arm cache, each model's totals,
//    pending decisions and regret estimate with its interval, RocksDB's gauges and the storage
//    resumes after a fault, and admission (server/admission.h): per RPC class and limit, the
//    calls in flight, the limit and the calls shed. Nothing is pushed on the request path for
//    these.
// The metric names, types and labels are listed in deploy/README.md ("Metrics").
//
// A scrape costs a counters read per model and a few RocksDB property reads. It reports each
// model's last regret estimate (bandit_regret_estimate_age_seconds says how old) and never
// re-scores one itself, except a model's first: an estimate older than 10 s is re-scored on a
// background thread, one model at a time, for the next scrapes (re-scoring a 4,096-sample
// reservoir took seconds under load, bandit/regret.h states its cost).
//
// Threading: the constructor, Serve and Stop on one thread (main); scrapes run on the
// exposer's own threads, the interceptor on gRPC's and the regret refresher on its own; all
// only read the thread-safe core. Stop before the core shuts down.
#ifndef SERVER_METRICS_H_
#define SERVER_METRICS_H_

#include <grpcpp/support/server_interceptor.h>

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "server/admission.h"
#include "server/bandit_core.h"
#include "server/rpc_metrics.h"

namespace prometheus {
class Exposer;
class Registry;
}  // namespace prometheus

namespace server {

class CoreCollector;

// Whether prometheus-cpp's HTTP server (civetweb) was built with IPv6 support, so that a
// metrics_address like "[::1]:9090" can be served. Debian 12's libcivetweb1 1.15 is not
// (USE_IPV6 off): there prometheus-cpp 1.0 binds IPv4 only.
bool HttpServerHasIpv6();

class MetricsExporter {
 public:
  // Registers the metrics; serves nothing until Serve. `core` and `admission` (null: no
  // admission metrics) must outlive this object.
  explicit MetricsExporter(BanditCore* core, const Admission* admission = nullptr);
  ~MetricsExporter();  // Stop()
  MetricsExporter(const MetricsExporter&) = delete;
  MetricsExporter& operator=(const MetricsExporter&) = delete;

  // The per-RPC interceptor factory, for ServerBuilder::experimental().SetInterceptorCreators.
  // This object must outlive the gRPC server.
  std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface> NewInterceptorFactory();

  // Serves GET /metrics on `address` ("host:port", "[v6]:port"; port 0: a free port) from two
  // HTTP threads and returns the bound port. Errors: UNAVAILABLE naming the address when it
  // cannot be bound (in use, no such interface), or when it is an IPv6 address and the HTTP
  // server has no IPv6 support (Debian 12's libcivetweb 1.15 is built without it: see
  // HttpServerHasIpv6); FAILED_PRECONDITION when already serving.
  absl::StatusOr<int> Serve(const std::string& address);
  // Stops the HTTP threads (waits for a scrape in progress) and the regret refresher. Idempotent.
  void Stop();

  // The exposition text a scrape returns now (tests, debugging).
  std::string Render() const;

 private:
  std::shared_ptr<prometheus::Registry> rpc_registry_;
  std::unique_ptr<RpcMetrics> rpc_metrics_;
  std::shared_ptr<CoreCollector> core_collector_;
  std::shared_ptr<prometheus::Registry> health_registry_;  // empty: what /healthz serves
  std::unique_ptr<prometheus::Exposer> exposer_;
};

}  // namespace server

#endif  // SERVER_METRICS_H_
