# Offline replay: log readers (OBD CSV, VW DSJSON, the service's decision log) and the replay
# engine that evaluates target policies off-policy. Needs only bandit/ and nlohmann-json
# (Debian package nlohmann-json3-dev, header-only), not gRPC.
find_package(nlohmann_json 3 REQUIRED)
add_library(replay_lib STATIC
  ${CMAKE_CURRENT_LIST_DIR}/obd_reader.cc
  ${CMAKE_CURRENT_LIST_DIR}/dsjson_reader.cc
  ${CMAKE_CURRENT_LIST_DIR}/decision_log_reader.cc
  ${CMAKE_CURRENT_LIST_DIR}/replay.cc)
target_include_directories(replay_lib PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(replay_lib PUBLIC bandit absl::status absl::statusor absl::strings
  absl::time absl::flat_hash_map nlohmann_json::nlohmann_json)
