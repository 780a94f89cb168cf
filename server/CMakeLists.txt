# The gRPC front, the learner and the configuration.
add_library(server_core STATIC
  arm_cache.cc
  bandit_core.cc
  decision_features.cc
  event_log.cc
  grpc_service.cc
  learner.cc
  metrics.cc
  model_registry.cc
  model_spec.cc
  request_validation.cc)
target_include_directories(server_core PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(server_core PUBLIC storage bandit bandit_proto gRPC::grpc++ absl::synchronization
  absl::strings absl::str_format absl::time Threads::Threads)

add_executable(bandit-server main.cc)
target_link_libraries(bandit-server PRIVATE server_core gRPC::grpc++_reflection absl::flags absl::flags_parse absl::flags_usage)
