#include "server/rpc_metrics.h"

#include <prometheus/counter.h>
#include <prometheus/family.h>
#include <prometheus/histogram.h>
#include <prometheus/registry.h>

#include <chrono>

#include "absl/status/status.h"
#include "bandit/absl_compat.h"

namespace server {
namespace {

using grpc::experimental::ServerRpcInfo;

const char* TypeName(ServerRpcInfo::Type type) {
  switch (type) {
    case ServerRpcInfo::Type::UNARY:
      return "unary";
    case ServerRpcInfo::Type::CLIENT_STREAMING:
      return "client_stream";
    case ServerRpcInfo::Type::SERVER_STREAMING:
      return "server_stream";
    case ServerRpcInfo::Type::BIDI_STREAMING:
      return "bidi_stream";
  }
  return "unknown";
}

// Seconds; a loopback Choose takes ~50-100 us, a Drain up to 1 s, an export of a large log
// minutes.
prometheus::Histogram::BucketBoundaries LatencyBuckets() {
  return {0.000025, 0.00005, 0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025,
          0.05,     0.1,     0.25,   0.5,     1,      2.5,   5,      10,    30,   60};
}

// One per call: created when gRPC hands the call to the server, deleted by gRPC when it ends.
class RpcInterceptor final : public grpc::experimental::Interceptor {
 public:
  RpcInterceptor(RpcMetrics* metrics, const ServerRpcInfo* info)
      : metrics_(metrics),
        method_(info->method() != nullptr ? info->method() : ""),
        type_(info->type()),
        start_(std::chrono::steady_clock::now()) {}

  void Intercept(grpc::experimental::InterceptorBatchMethods* methods) override {
    if (methods->QueryInterceptionHookPoint(
            grpc::experimental::InterceptionHookPoints::PRE_SEND_STATUS)) {
      const std::chrono::duration<double> took = std::chrono::steady_clock::now() - start_;
      metrics_->Record(method_, type_, methods->GetSendStatus().error_code(), took.count());
    }
    methods->Proceed();
  }

 private:
  RpcMetrics* const metrics_;
  const std::string_view method_;  // gRPC's registered method name: lives as long as the server
  const ServerRpcInfo::Type type_;
  const std::chrono::steady_clock::time_point start_;
};

class RpcInterceptorFactory final : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  explicit RpcInterceptorFactory(RpcMetrics* metrics) : metrics_(metrics) {}
  grpc::experimental::Interceptor* CreateServerInterceptor(ServerRpcInfo* info) override {
    return new RpcInterceptor(metrics_, info);
  }

 private:
  RpcMetrics* const metrics_;
};

}  // namespace

RpcMetrics::RpcMetrics(prometheus::Registry& registry)
    : handled_(prometheus::BuildCounter()
                   .Name("grpc_server_handled_total")
                   .Help("RPCs completed on the server, by method and status code.")
                   .Register(registry)),
      latency_(prometheus::BuildHistogram()
                   .Name("grpc_server_handling_seconds")
                   .Help("Time from receiving an RPC to sending its status, by method.")
                   .Register(registry)) {}

RpcMetrics::~RpcMetrics() = default;

std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>
RpcMetrics::NewInterceptorFactory() {
  return std::make_unique<RpcInterceptorFactory>(this);
}

RpcMetrics::Method& RpcMetrics::For(std::string_view method, ServerRpcInfo::Type type) {
  {
    absl::ReaderMutexLock lock(&mu_);
    auto it = methods_.find(bandit::Sv(method));
    if (it != methods_.end()) return it->second;
  }
  absl::MutexLock lock(&mu_);
  auto [it, inserted] = methods_.try_emplace(std::string(method));
  if (!inserted) return it->second;
  // "/bandit.v1.BanditService/Choose" -> service "bandit.v1.BanditService", method "Choose".
  std::string_view service = method, name = method;
  if (const size_t slash = method.rfind('/'); slash != std::string_view::npos) {
    service = method.substr(0, slash);
    if (!service.empty() && service.front() == '/') service.remove_prefix(1);
    name = method.substr(slash + 1);
  }
  const prometheus::Labels labels = {{"grpc_service", std::string(service)},
                                     {"grpc_method", std::string(name)},
                                     {"grpc_type", TypeName(type)}};
  Method& m = it->second;
  m.latency = &latency_.Add(labels, LatencyBuckets());
  for (int code = 0; code < kNumCodes; ++code) {
    prometheus::Labels with_code = labels;
    with_code["grpc_code"] = absl::StatusCodeToString(static_cast<absl::StatusCode>(code));
    m.handled[code] = &handled_.Add(with_code);
  }
  return m;
}

void RpcMetrics::Record(std::string_view method, ServerRpcInfo::Type type, grpc::StatusCode code,
                        double seconds) {
  Method& m = For(method, type);
  const int c = static_cast<int>(code);
  // gRPC never sends a code outside the canonical 17; count one as UNKNOWN rather than crash.
  m.handled[c >= 0 && c < kNumCodes ? c : static_cast<int>(grpc::StatusCode::UNKNOWN)]->Increment();
  m.latency->Observe(seconds);
}

}  // namespace server
