// bandit-server: flags -> ServerConfig -> BanditCore + gRPC server. Flags are parsed only here.
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <grpcpp/resource_quota.h>
#include <signal.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "google/protobuf/text_format.h"
#include "server/admission.h"
#include "server/bandit_core.h"
#include "server/config.h"
#include "server/grpc_service.h"
#include "server/metrics.h"

ABSL_FLAG(std::string, config, "",
          "ServerConfig in protobuf text format (see deploy/server.textproto)");
ABSL_FLAG(std::string, data_dir, "", "RocksDB directory (default ./data)");
ABSL_FLAG(int, port, -1, "port to listen on (0: any free port; overrides listen_address's port)");
ABSL_FLAG(std::string, listen_address, "", "host:port (default 0.0.0.0:50051)");
ABSL_FLAG(std::string, port_file, "", "write the bound host:port here once serving");
ABSL_FLAG(int, expiry_interval_ms, 0, "expiry scan period (default 100)");
ABSL_FLAG(int64_t, max_learner_lag, 0, "learner lag before RESOURCE_EXHAUSTED (default 200000)");
ABSL_FLAG(int, metrics_port, -1, "Prometheus /metrics port (0 disables)");
ABSL_FLAG(std::string, api_tokens, "", "comma-separated bearer tokens; empty disables auth");
ABSL_FLAG(bool, sync_writes, false, "fsync the WAL on every acknowledged write");
ABSL_FLAG(int, shutdown_grace_ms, 0, "SIGTERM: time calls in flight get to finish (default 10000)");
ABSL_FLAG(int64_t, max_inflight_choose, 0, "Choose calls in flight at most (default 64)");
ABSL_FLAG(int64_t, max_inflight_rewards, 0,
          "Reward/Activate calls in flight at most (default 64)");
ABSL_FLAG(int64_t, max_reward_streams, 0, "open RewardStreams at most (default 64)");
ABSL_FLAG(int64_t, max_inflight_other, 0, "other calls in flight at most (default 64)");

namespace {

absl::StatusOr<bandit::server::v1::ServerConfig> LoadConfig() {
  bandit::server::v1::ServerConfig config;
  if (const std::string path = absl::GetFlag(FLAGS_config); !path.empty()) {
    std::ifstream in(path);
    if (!in) return absl::NotFoundError(absl::StrCat("config file ", path, " cannot be read"));
    std::stringstream text;
    text << in.rdbuf();
    if (!google::protobuf::TextFormat::ParseFromString(text.str(), &config)) {
      return absl::InvalidArgumentError(
          absl::StrCat("config file ", path, " is not a valid ServerConfig"));
    }
  }
  if (auto v = absl::GetFlag(FLAGS_data_dir); !v.empty()) config.set_data_dir(v);
  if (auto v = absl::GetFlag(FLAGS_listen_address); !v.empty()) config.set_listen_address(v);
  if (auto v = absl::GetFlag(FLAGS_expiry_interval_ms); v > 0) config.set_expiry_interval_ms(v);
  if (auto v = absl::GetFlag(FLAGS_max_learner_lag); v > 0) config.set_max_learner_lag(v);
  if (auto v = absl::GetFlag(FLAGS_metrics_port); v >= 0) config.set_metrics_port(v);
  if (absl::GetFlag(FLAGS_sync_writes)) config.set_sync_writes(true);
  if (auto v = absl::GetFlag(FLAGS_shutdown_grace_ms); v > 0) config.set_shutdown_grace_ms(v);
  if (auto v = absl::GetFlag(FLAGS_max_inflight_choose); v > 0) config.set_max_inflight_choose(v);
  if (auto v = absl::GetFlag(FLAGS_max_inflight_rewards); v > 0) config.set_max_inflight_rewards(v);
  if (auto v = absl::GetFlag(FLAGS_max_reward_streams); v > 0) config.set_max_reward_streams(v);
  if (auto v = absl::GetFlag(FLAGS_max_inflight_other); v > 0) config.set_max_inflight_other(v);
  if (auto v = absl::GetFlag(FLAGS_api_tokens); !v.empty()) {
    config.clear_api_tokens();
    for (absl::string_view t : absl::StrSplit(v, ',', absl::SkipEmpty()))
      config.add_api_tokens(std::string(t));
  }
  server::ApplyConfigDefaults(&config);
  if (const int port = absl::GetFlag(FLAGS_port); port >= 0) {
    std::string host = config.listen_address();
    host = host.substr(0, host.rfind(':'));
    if (absl::GetFlag(FLAGS_listen_address).empty() && absl::GetFlag(FLAGS_config).empty()) {
      host = "127.0.0.1";  // --port alone: loopback, the safe default for a dev run
    }
    config.set_listen_address(absl::StrCat(host, ":", port));
  }
  if (absl::Status s = server::ValidateConfig(config); !s.ok()) return s;
  return config;
}

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage("bandit-server --data_dir=DIR --port=PORT [--config=FILE]");
  absl::ParseCommandLine(argc, argv);
  absl::StatusOr<bandit::server::v1::ServerConfig> config = LoadConfig();
  if (!config.ok()) {
    std::fprintf(stderr, "bandit-server: %s\n", config.status().ToString().c_str());
    return 2;
  }

  // Block the stop signals in every thread; main waits for them with sigwait.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGTERM);
  sigaddset(&stop_signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);

  absl::StatusOr<std::unique_ptr<server::BanditCore>> core = server::BanditCore::Create(*config);
  if (!core.ok()) {
    std::fprintf(stderr, "bandit-server: %s\n", core.status().ToString().c_str());
    return 1;
  }
  std::vector<std::string> tokens(config->api_tokens().begin(), config->api_tokens().end());
  server::Admission admission(server::AdmissionLimitsOf(*config));
  server::GrpcService service(core->get(), tokens, &admission);

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int bound_port = 0;
  builder.AddListeningPort(config->listen_address(), grpc::InsecureServerCredentials(),
                           &bound_port);
  builder.RegisterService(&service);
  builder.SetMaxReceiveMessageSize(64 << 20);
  // Bounds of gRPC's own queues (README "Overload and shutdown"): streams per connection, and
  // the memory of the transport's buffers.
  builder.AddChannelArgument(GRPC_ARG_MAX_CONCURRENT_STREAMS, config->max_concurrent_streams());
  grpc::ResourceQuota quota("bandit-server");
  quota.Resize(static_cast<size_t>(config->rpc_memory_limit_mb()) << 20);
  builder.SetResourceQuota(quota);
  std::unique_ptr<grpc::Server> grpc_server = builder.BuildAndStart();
  if (grpc_server == nullptr || bound_port == 0) {
    std::fprintf(stderr, "bandit-server: cannot listen on %s\n", config->listen_address().c_str());
    return 1;
  }
  grpc_server->GetHealthCheckService()->SetServingStatus(true);
  grpc_server->GetHealthCheckService()->SetServingStatus("bandit.v1.BanditService", true);

  std::unique_ptr<server::MetricsServer> metrics;
  if (config->metrics_port() > 0) {
    metrics = std::make_unique<server::MetricsServer>(core->get());
    if (absl::Status s = metrics->Start(config->metrics_port()); !s.ok()) {
      std::fprintf(stderr, "bandit-server: %s\n", s.ToString().c_str());
      return 1;
    }
  }

  const std::string host = config->listen_address().substr(0, config->listen_address().rfind(':'));
  const std::string address = absl::StrCat(host == "0.0.0.0" ? "127.0.0.1" : host, ":", bound_port);
  std::printf("bandit-server: serving on %s (data %s)\n", address.c_str(),
              config->data_dir().c_str());
  std::fflush(stdout);
  if (const std::string path = absl::GetFlag(FLAGS_port_file); !path.empty()) {
    // Write then rename, so a reader never sees a partial file.
    const std::string tmp = path + ".tmp";
    std::ofstream(tmp) << address << "\n";
    std::error_code error;
    std::filesystem::rename(tmp, path, error);
    if (error) {
      std::fprintf(stderr, "bandit-server: --port_file %s: %s\n", path.c_str(),
                   error.message().c_str());
      return 1;
    }
  }

  int sig = 0;
  sigwait(&stop_signals, &sig);
  // Graceful stop: first tell load balancers (health NOT_SERVING) and refuse new calls
  // (UNAVAILABLE: retry elsewhere); admitted calls, open RewardStreams included, get the grace
  // time to finish; whatever is left is cancelled; then the learner applies its backlog.
  const auto grace = std::chrono::milliseconds(config->shutdown_grace_ms());
  std::printf("bandit-server: signal %d: NOT_SERVING, draining (grace %lld ms)\n", sig,
              static_cast<long long>(grace.count()));
  std::fflush(stdout);
  // Both at the same moment; the refusal is switched on first, so a client that has seen
  // NOT_SERVING is never served a new call by this process.
  admission.StartDraining();
  grpc_server->GetHealthCheckService()->SetServingStatus(false);
  const bool idle = admission.WaitIdle(absl::Now() + absl::FromChrono(grace));
  std::printf("bandit-server: %s; stopping gRPC\n",
              idle ? "calls drained" : "grace time over, cancelling the calls still in flight");
  std::fflush(stdout);
  grpc_server->Shutdown(std::chrono::system_clock::now());
  if (metrics) metrics->Stop();
  (*core)->Shutdown();
  std::printf("bandit-server: learner flushed, exiting\n");
  return 0;
}
