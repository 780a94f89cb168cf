# Offline replay: log readers (OBD CSV, VW DSJSON, the service's decision log) and the replay
# engine that evaluates target policies off-policy. Needs only bandit/ and nlohmann-json
# (Debian package nlohmann-json3-dev, header-only), not gRPC.
add_library(replay_lib STATIC
  ${CMAKE_CURRENT_LIST_DIR}/obd_reader.cc
  ${CMAKE_CURRENT_LIST_DIR}/dsjson_reader.cc
  ${CMAKE_CURRENT_LIST_DIR}/decision_log_reader.cc
  ${CMAKE_CURRENT_LIST_DIR}/replay.cc)
target_include_directories(replay_lib PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(replay_lib PUBLIC bandit absl::status absl::statusor absl::strings
  absl::time absl::flat_hash_map nlohmann_json::nlohmann_json)

# ModelSnapshot files (client/model_snapshot.h): needs the generated proto, so only with it.
# banditctl's replay subcommand (client/cmd_replay.cc, in client_commands) uses both libraries.
add_library(replay_snapshot STATIC ${CMAKE_CURRENT_LIST_DIR}/model_snapshot.cc)
  target_include_directories(replay_snapshot PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(replay_snapshot PUBLIC bandit spec api_proto absl::status absl::statusor
    absl::strings)
target_link_libraries(client_commands PUBLIC replay_lib replay_snapshot)
