// Per-RPC Prometheus metrics, recorded by a gRPC server interceptor so the handlers in
// server/grpc_service.cc stay metric-free. The names and labels are go-grpc-prometheus's, so
// its dashboards and alerts apply unchanged:
//   grpc_server_handled_total{grpc_service, grpc_method, grpc_type, grpc_code}   counter
//   grpc_server_handling_seconds{grpc_service, grpc_method, grpc_type}          histogram
// grpc_code is the status name ("OK", "INVALID_ARGUMENT", ...). The latency runs from the moment
// gRPC hands the call to the server (the interceptor is created) to the moment its status is
// sent; for a streaming RPC that is the whole stream. Calls that end without the server sending
// a status (the client cancelled) are not counted.
//
// Every method's series (all 17 codes) are created at its first call, so a rate() over a code
// that has not happened yet is 0, not absent.
//
// Threading: thread-safe; Record runs on gRPC's threads (one reader lock and the histogram's own
// mutex per call).
#ifndef SERVER_RPC_METRICS_H_
#define SERVER_RPC_METRICS_H_

#include <grpcpp/support/server_interceptor.h>

#include <array>
#include <memory>
#include <string>
#include <string_view>

#include "absl/base/thread_annotations.h"
#include "absl/container/node_hash_map.h"
#include "absl/synchronization/mutex.h"

namespace prometheus {
class Counter;
class Histogram;
class Registry;
template <typename T>
class Family;
}  // namespace prometheus

namespace server {

class RpcMetrics {
 public:
  // Adds the two families to `registry`, which must outlive this object.
  explicit RpcMetrics(prometheus::Registry& registry);
  ~RpcMetrics();

  // A factory for grpc::ServerBuilder::experimental().SetInterceptorCreators. It refers to this
  // object, which must outlive the server it is registered with.
  std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface> NewInterceptorFactory();

  // Counts one finished call of `method` ("/package.Service/Method") and its latency.
  void Record(std::string_view method, grpc::experimental::ServerRpcInfo::Type type,
              grpc::StatusCode code, double seconds);

 private:
  static constexpr int kNumCodes = 17;  // grpc::StatusCode OK .. UNAUTHENTICATED
  struct Method {
    prometheus::Histogram* latency = nullptr;
    std::array<prometheus::Counter*, kNumCodes> handled{};
  };
  Method& For(std::string_view method, grpc::experimental::ServerRpcInfo::Type type);

  prometheus::Family<prometheus::Counter>& handled_;
  prometheus::Family<prometheus::Histogram>& latency_;
  absl::Mutex mu_;
  // Keyed by method name; node_hash_map keeps each Method at a stable address for For()'s callers.
  absl::node_hash_map<std::string, Method> methods_ ABSL_GUARDED_BY(mu_);
};

}  // namespace server

#endif  // SERVER_RPC_METRICS_H_
