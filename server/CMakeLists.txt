# server_core: the behaviour (model admin, decisions, rewards, reports, event log, learner,
# caches, config); storage and the API messages, no gRPC. server_grpc: the gRPC adapter and the
# metrics endpoint. bandit-server: main.cc only.
add_library(server_core STATIC
  admission.cc
  arm_cache.cc
  arm_reads.cc
  bandit_core.cc
  config.cc
  decisions.cc
  event_log.cc
  learner.cc
  learner_batch.cc
  model_admin.cc
  model_registry.cc
  reports.cc
  rewards.cc
  stored_records.cc)
bandit_module(server_core server)
target_link_libraries(server_core PUBLIC storage spec bandit api_proto config_proto
  absl::synchronization absl::strings absl::str_format absl::time absl::function_ref Threads::Threads)

add_library(server_grpc STATIC grpc_service.cc metrics.cc)
target_link_libraries(server_grpc PUBLIC server_core api_grpc)

add_executable(bandit-server main.cc)
target_link_libraries(bandit-server PRIVATE server_grpc gRPC::grpc++_reflection absl::flags
  absl::flags_parse absl::flags_usage)
