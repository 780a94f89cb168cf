# The gRPC front, the learner and the configuration.
add_library(server_core STATIC
  arm_cache.cc
  bandit_core.cc
  decision_features.cc
  event_log.cc
  grpc_service.cc
  learner.cc
  metrics.cc
  model_registry.cc)
bandit_module(server_core server)
target_link_libraries(server_core PUBLIC storage spec bandit api_grpc config_proto absl::synchronization
  absl::strings absl::str_format absl::time Threads::Threads)

add_executable(bandit-server main.cc)
target_link_libraries(bandit-server PRIVATE server_core gRPC::grpc++_reflection absl::flags absl::flags_parse absl::flags_usage)
