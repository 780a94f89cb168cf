// bandit-server: flags -> ServerConfig -> BanditCore + gRPC server. Flags are parsed only here.
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>
#include <grpcpp/resource_quota.h>
#include <signal.h>

#include <atomic>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <optional>
#include <sstream>
#include <thread>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "google/protobuf/text_format.h"
#include "server/auth.h"
#include "server/admission.h"
#include "server/bandit_core.h"
#include "server/config.h"
#include "server/grpc_service.h"
#include "server/metrics.h"
#include "server/tls.h"
#ifdef BANDIT_HAVE_NATS
#include "server/replicated/replica.h"
#endif

ABSL_FLAG(std::string, config, "",
          "ServerConfig in protobuf text format (see deploy/server.textproto)");
ABSL_FLAG(std::string, data_dir, "", "RocksDB directory (default ./data)");
ABSL_FLAG(int, port, -1, "port to listen on (0: any free port; overrides listen_address's port)");
ABSL_FLAG(std::string, listen_address, "", "host:port (default 127.0.0.1:50051)");
ABSL_FLAG(std::string, port_file, "", "write the bound host:port here once serving");
ABSL_FLAG(int, expiry_interval_ms, 0, "expiry scan period (default 100)");
ABSL_FLAG(int64_t, max_learner_lag, 0, "learner lag before RESOURCE_EXHAUSTED (default 200000)");
ABSL_FLAG(std::string, metrics_address, "",
          "host:port of the Prometheus /metrics endpoint (port 0: any free port)");
ABSL_FLAG(int, metrics_port, -1,
          "shorthand for --metrics_address=127.0.0.1:PORT; 0 disables the endpoint");
ABSL_FLAG(std::string, metrics_port_file, "",
          "write the bound metrics host:port here once serving");
ABSL_FLAG(std::string, api_tokens, "", "comma-separated admin bearer tokens (see --tokens_file)");
ABSL_FLAG(std::string, tokens_file, "", "file of 'ROLE TOKEN' lines (serve|admin); enables auth");
ABSL_FLAG(std::string, tls_cert, "", "PEM certificate chain: serve gRPC over TLS (with --tls_key)");
ABSL_FLAG(std::string, tls_key, "", "PEM private key of --tls_cert");
ABSL_FLAG(std::string, tls_client_ca, "", "PEM CA of client certificates: require mutual TLS");
ABSL_FLAG(bool, allow_insecure, false, "allow a non-loopback listen address without TLS or tokens");
ABSL_FLAG(bool, sync_writes, false, "fsync the WAL on every acknowledged write");
ABSL_FLAG(int, blocking_workers, -1,
          "threads for Choose/Reward/Activate/RewardStream (they wait for a commit); 0 runs "
          "them on gRPC's callback threads (default 16)");
ABSL_FLAG(int, shutdown_grace_ms, 0, "SIGTERM: time calls in flight get to finish (default 10000)");
ABSL_FLAG(int64_t, max_inflight_choose, 0, "Choose calls in flight at most (default 64)");
ABSL_FLAG(int64_t, max_inflight_rewards, 0,
          "Reward/Activate calls in flight at most (default 64)");
ABSL_FLAG(int64_t, max_reward_streams, 0, "open RewardStreams at most (default 64)");
ABSL_FLAG(int64_t, max_inflight_other, 0, "other calls in flight at most (default 64)");
ABSL_FLAG(std::string, nats_urls, "",
          "comma-separated NATS URLs: run as one replica on the JetStream log (replicated_log)");
ABSL_FLAG(std::string, replicated_stream, "", "replicated_log.stream (default BANDIT_EVENTS)");
ABSL_FLAG(int, stream_replicas, 0, "replicated_log.stream_replicas (default 3)");
ABSL_FLAG(int64_t, stream_max_messages, 0,
          "replicated_log.stream_max_messages: the stream's retention (default 0: no limit)");
ABSL_FLAG(std::string, checkpoint_root, "",
          "absolute directory CreateCheckpoint may write into (default: checkpoints off)");
ABSL_FLAG(int64_t, admission_delay_target_us, -1,
          "refuse Choose/Reward past admission_delay_floor calls in flight while the oldest "
          "was admitted longer ago than this (default 20000; 0: off)");

namespace {

// Writes `line` to `path` (write then rename, so a reader never sees a partial file).
bool WriteAnnouncement(const std::string& path, const std::string& line, const char* flag) {
  const std::string tmp = path + ".tmp";
  std::ofstream(tmp) << line << "\n";
  std::error_code error;
  std::filesystem::rename(tmp, path, error);
  if (error) {
    std::fprintf(stderr, "bandit-server: --%s %s: %s\n", flag, path.c_str(),
                 error.message().c_str());
  }
  return !error;
}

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
  if (auto v = absl::GetFlag(FLAGS_metrics_port); v >= 0) {
    config.clear_metrics_port();
    config.set_metrics_address(v > 0 ? absl::StrCat("127.0.0.1:", v) : "");
  }
  if (auto v = absl::GetFlag(FLAGS_metrics_address); !v.empty()) {
    config.clear_metrics_port();
    config.set_metrics_address(v);
  }
  if (absl::GetFlag(FLAGS_sync_writes)) config.set_sync_writes(true);
  if (auto v = absl::GetFlag(FLAGS_shutdown_grace_ms); v > 0) config.set_shutdown_grace_ms(v);
  if (auto v = absl::GetFlag(FLAGS_blocking_workers); v >= 0) config.set_blocking_workers(v);
  if (auto v = absl::GetFlag(FLAGS_max_inflight_choose); v > 0) config.set_max_inflight_choose(v);
  if (auto v = absl::GetFlag(FLAGS_max_inflight_rewards); v > 0) config.set_max_inflight_rewards(v);
  if (auto v = absl::GetFlag(FLAGS_max_reward_streams); v > 0) config.set_max_reward_streams(v);
  if (auto v = absl::GetFlag(FLAGS_max_inflight_other); v > 0) config.set_max_inflight_other(v);
  if (auto v = absl::GetFlag(FLAGS_admission_delay_target_us); v >= 0)
    config.set_admission_delay_target_us(v);
  if (auto v = absl::GetFlag(FLAGS_api_tokens); !v.empty()) {
    config.clear_api_tokens();
    for (absl::string_view t : absl::StrSplit(v, ',', absl::SkipEmpty()))
      config.add_api_tokens(std::string(t));
  }
  if (auto v = absl::GetFlag(FLAGS_tokens_file); !v.empty()) config.set_tokens_file(v);
  if (auto v = absl::GetFlag(FLAGS_checkpoint_root); !v.empty()) config.set_checkpoint_root(v);
  if (auto v = absl::GetFlag(FLAGS_tls_cert); !v.empty()) config.set_tls_cert(v);
  if (auto v = absl::GetFlag(FLAGS_tls_key); !v.empty()) config.set_tls_key(v);
  if (auto v = absl::GetFlag(FLAGS_tls_client_ca); !v.empty()) config.set_tls_client_ca(v);
  if (absl::GetFlag(FLAGS_allow_insecure)) config.set_allow_insecure(true);
  if (auto v = absl::GetFlag(FLAGS_nats_urls); !v.empty()) {
    auto* r = config.mutable_replicated_log();
    r->clear_nats_urls();
    for (absl::string_view u : absl::StrSplit(v, ',', absl::SkipEmpty()))
      r->add_nats_urls(std::string(u));
  }
  if (auto v = absl::GetFlag(FLAGS_replicated_stream); !v.empty())
    config.mutable_replicated_log()->set_stream(v);
  if (auto v = absl::GetFlag(FLAGS_stream_replicas); v > 0)
    config.mutable_replicated_log()->set_stream_replicas(v);
  if (auto v = absl::GetFlag(FLAGS_stream_max_messages); v > 0)
    config.mutable_replicated_log()->set_stream_max_messages(v);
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

// The tokens of tokens_file (serve/admin) plus api_tokens (admin). Errors name the field and
// the line, never a token.
absl::StatusOr<server::TokenTable> LoadTokens(const bandit::server::v1::ServerConfig& config) {
  server::TokenTable tokens;
  if (!config.tokens_file().empty()) {
    absl::StatusOr<server::TokenTable> loaded =
        server::TokenTable::Load(config.tokens_file(), "config.tokens_file");
    if (!loaded.ok()) return loaded.status();
    tokens = *std::move(loaded);
  }
  for (const std::string& t : config.api_tokens()) {
    if (t.empty()) return absl::InvalidArgumentError("config.api_tokens holds an empty token");
    tokens.Add(server::Role::kAdmin, t);
  }
  return tokens;
}

}  // namespace

int main(int argc, char** argv) {
  // Block the stop signals before any thread exists (building TLS credentials already starts
  // gRPC's threads), so every thread inherits the mask; main waits for them with sigwait.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGTERM);
  sigaddset(&stop_signals, SIGINT);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);
  // Debian's Abseil is built without NDEBUG, so every absl::Mutex acquisition would also
  // update the deadlock-detection graph (GraphCycles, ~2% of the server's CPU under Choose load
  // in a perf profile). Lock-order bugs are the tests' and TSan's business, not production's.
  absl::SetMutexDeadlockDetectionMode(absl::OnDeadlockCycle::kIgnore);
  absl::SetProgramUsageMessage("bandit-server --data_dir=DIR --port=PORT [--config=FILE]");
  absl::ParseCommandLine(argc, argv);
  absl::StatusOr<bandit::server::v1::ServerConfig> config = LoadConfig();
  if (!config.ok()) {
    std::fprintf(stderr, "bandit-server: %s\n", config.status().ToString().c_str());
    return 2;
  }
  // Read before anything is opened, so a bad file is a config error (exit 2), like a bad field.
  absl::StatusOr<server::TokenTable> tokens = LoadTokens(*config);
  absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> credentials =
      tokens.ok() ? server::ListenerCredentials(*config) : tokens.status();
  if (!tokens.ok() || !credentials.ok()) {
    const absl::Status& s = tokens.ok() ? credentials.status() : tokens.status();
    std::fprintf(stderr, "bandit-server: %s\n", s.ToString().c_str());
    return 2;
  }

  // On a replicated log the core's clock is the log clock (server/replicated/replica.h), which
  // the replica moves as it applies the stream.
  static std::atomic<int64_t> log_clock_us{0};
  const bool replicated = config->has_replicated_log();
#ifndef BANDIT_HAVE_NATS
  if (replicated) {
    std::fprintf(stderr,
                 "bandit-server: config.replicated_log needs a build with the NATS C client "
                 "(libnats-dev; server/replicated/README.md)\n");
    return 2;
  }
#endif
  absl::StatusOr<std::unique_ptr<server::BanditCore>> core =
      replicated ? server::BanditCore::Create(*config, [] { return log_clock_us.load(); })
                 : server::BanditCore::Create(*config);
  if (!core.ok()) {
    std::fprintf(stderr, "bandit-server: %s\n", core.status().ToString().c_str());
    return 1;
  }
#ifdef BANDIT_HAVE_NATS
  std::unique_ptr<server::replicated::Replica> replica;
  if (replicated) {
    absl::StatusOr<std::unique_ptr<server::replicated::Replica>> r =
        server::replicated::Replica::Start(core->get(), config->replicated_log(), &log_clock_us);
    if (!r.ok()) {
      std::fprintf(stderr, "bandit-server: replicated log: %s\n", r.status().ToString().c_str());
      return 1;
    }
    replica = *std::move(r);
    (*core)->AttachSharedLog(replica.get());
    std::printf("bandit-server: replica on stream %s (%s)\n",
                config->replicated_log().stream().c_str(),
                absl::StrJoin(config->replicated_log().nats_urls(), ",").c_str());
  }
#endif
  const std::string service_auth_summary =
      tokens->empty() ? std::string("no tokens") : absl::StrCat(tokens->size(), " bearer token(s)");
  server::Admission admission(server::AdmissionLimitsOf(*config));
  server::GrpcService service(core->get(), *std::move(tokens), &admission,
                              config->blocking_workers());

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  int bound_port = 0;
  builder.AddListeningPort(config->listen_address(), *credentials, &bound_port);
  builder.RegisterService(&service);
  builder.SetMaxReceiveMessageSize(64 << 20);
  std::unique_ptr<server::MetricsExporter> metrics;
  if (!config->metrics_address().empty()) {
    metrics = std::make_unique<server::MetricsExporter>(core->get(), &admission);
    std::vector<std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>> creators;
    creators.push_back(metrics->NewInterceptorFactory());
    builder.experimental().SetInterceptorCreators(std::move(creators));
  }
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
  // A replica serves once it has caught up with the stream (Replica::serving); it starts
  // NOT_SERVING when it is behind, so a load balancer never sees it SERVING before then.
  bool initially_serving = true;
#ifdef BANDIT_HAVE_NATS
  if (replica != nullptr) initially_serving = replica->serving();
#endif
  grpc_server->GetHealthCheckService()->SetServingStatus(initially_serving);
  grpc_server->GetHealthCheckService()->SetServingStatus("bandit.v1.BanditService",
                                                         initially_serving);

  std::string metrics_address;
  if (metrics != nullptr) {
    absl::StatusOr<int> metrics_port = metrics->Serve(config->metrics_address());
    if (!metrics_port.ok()) {
      std::fprintf(stderr, "bandit-server: %s\n", metrics_port.status().ToString().c_str());
      return 1;
    }
    // Announce an address a local scraper can dial (a wildcard host is not one).
    std::string metrics_host =
        config->metrics_address().substr(0, config->metrics_address().rfind(':'));
    if (metrics_host == "0.0.0.0") metrics_host = "127.0.0.1";
    if (metrics_host == "[::]") metrics_host = "[::1]";
    metrics_address = absl::StrCat(metrics_host, ":", *metrics_port);
    std::printf("bandit-server: metrics on http://%s/metrics\n", metrics_address.c_str());
  }

  const std::string host = config->listen_address().substr(0, config->listen_address().rfind(':'));
  const std::string address = absl::StrCat(host == "0.0.0.0" ? "127.0.0.1" : host, ":", bound_port);
  // What protects the listener, never the tokens themselves.
  std::printf("bandit-server: serving on %s (data %s; %s; %s)\n", address.c_str(),
              config->data_dir().c_str(),
              config->tls_cert().empty()        ? "plaintext"
              : config->tls_client_ca().empty() ? "TLS"
                                                : "mutual TLS",
              service_auth_summary.c_str());
  std::fflush(stdout);
  // The metrics file first: a reader of --port_file may then rely on both.
  if (const std::string path = absl::GetFlag(FLAGS_metrics_port_file); !path.empty()) {
    if (metrics_address.empty()) {
      std::fprintf(stderr, "bandit-server: --metrics_port_file needs a metrics address\n");
      return 2;
    }
    if (!WriteAnnouncement(path, metrics_address, "metrics_port_file")) return 1;
  }
  if (const std::string path = absl::GetFlag(FLAGS_port_file); !path.empty()) {
    if (!WriteAnnouncement(path, address, "port_file")) return 1;
  }

  // The store checks every SST file's checksums in the background (so the start does not wait
  // for a read of the whole directory): corruption it finds turns health NOT_SERVING; writes
  // then fail with DATA_LOSS naming the file (storage/store.h).
  std::atomic<bool> stopping{false};
  std::thread verification_watch([&] {
    while (!stopping.load()) {
      std::optional<absl::Status> r = (*core)->WaitForStorageVerification(absl::Milliseconds(200));
      if (!r.has_value()) continue;
      if (!r->ok()) {
        std::fprintf(stderr, "bandit-server: %s: NOT_SERVING\n", r->ToString().c_str());
        grpc_server->GetHealthCheckService()->SetServingStatus(false);
      }
      return;
    }
  });

#ifdef BANDIT_HAVE_NATS
  // A replica without its log can only answer UNAVAILABLE: NOT_SERVING meanwhile.
  std::thread log_watch([&] {
    bool serving = initially_serving;
    if (!serving) {
      std::fprintf(stderr, "bandit-server: NOT_SERVING: %s\n",
                   std::string(replica->CheckServing().message()).c_str());
    }
    while (replica != nullptr && !stopping.load()) {
      const bool now = replica->serving();
      if (now != serving) {
        serving = now;
        const absl::Status why = replica->CheckServing();
        std::fprintf(stderr, "bandit-server: replica %s: %s\n",
                     now ? "serving" : std::string(why.message()).c_str(),
                     now ? "SERVING" : "NOT_SERVING");
        grpc_server->GetHealthCheckService()->SetServingStatus(now);
        grpc_server->GetHealthCheckService()->SetServingStatus("bandit.v1.BanditService", now);
      }
      absl::SleepFor(absl::Milliseconds(100));
    }
  });
#endif

  int sig = 0;
  sigwait(&stop_signals, &sig);
  stopping.store(true);
  verification_watch.join();
#ifdef BANDIT_HAVE_NATS
  log_watch.join();
#endif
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
  // Admitted calls give their slot back when their answer is ready; WaitCallsDone waits until
  // the answers are written too.
  const absl::Time drained_by = absl::Now() + absl::FromChrono(grace);
  const bool idle = admission.WaitIdle(drained_by) && service.WaitCallsDone(drained_by);
  std::printf("bandit-server: %s; stopping gRPC\n",
              idle ? "calls drained" : "grace time over, cancelling the calls still in flight");
  std::fflush(stdout);
  grpc_server->Shutdown(std::chrono::system_clock::now());
  if (metrics) metrics->Stop();
#ifdef BANDIT_HAVE_NATS
  if (replica != nullptr) replica->Stop();
#endif
  (*core)->Shutdown();
  std::printf("bandit-server: learner flushed, exiting\n");
  return 0;
}
