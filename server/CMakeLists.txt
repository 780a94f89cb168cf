# server_core: the behaviour (model admin, decisions, rewards, reports, event log, learner,
# caches, config); storage and the API messages, no gRPC. server_grpc: the gRPC adapter, the
# metrics endpoint, bearer-token roles (auth) and the listener's TLS credentials (tls).
# bandit-server: main.cc only.
add_library(server_core STATIC
  admission.cc
  arm_cache.cc
  arm_reads.cc
  bandit_core.cc
  checkpoint.cc
  config.cc
  decisions.cc
  event_log.cc
  group_admin.cc
  learner.cc
  learner_batch.cc
  model_admin.cc
  model_registry.cc
  reports.cc
  rewards.cc
  stored_records.cc
  task_groups.cc)
bandit_module(server_core server)
target_link_libraries(server_core PUBLIC storage spec bandit api_proto config_proto
  absl::synchronization absl::strings absl::str_format absl::time absl::function_ref Threads::Threads)

# auth (token roles, SHA-256 digests) and tls (PEM checks) use OpenSSL's libcrypto, which
# libgrpc-dev already depends on (libssl-dev).
find_package(OpenSSL REQUIRED COMPONENTS Crypto)
add_library(server_grpc STATIC grpc_service.cc metrics.cc rpc_metrics.cc auth.cc tls.cc)
target_link_libraries(server_grpc PUBLIC server_core api_grpc absl::strings PRIVATE OpenSSL::Crypto)
# The Prometheus endpoint (metrics.cc, rpc_metrics.cc): prometheus-cpp's registry and its pull
# Exposer (civetweb; libcivetweb-dev, a dependency of prometheus-cpp-dev, also directly for
# its feature query: IPv6 or not).
target_link_libraries(server_grpc PRIVATE prometheus-cpp::core prometheus-cpp::pull
  absl::node_hash_map civetweb)

add_executable(bandit-server main.cc)
target_link_libraries(bandit-server PRIVATE server_grpc gRPC::grpc++_reflection absl::flags
  absl::flags_parse absl::flags_usage)

# The replicated event log on NATS JetStream (issue 12; server/replicated/README.md).
add_subdirectory(replicated)
