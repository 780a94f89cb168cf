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

# ModelSnapshot files (client/model_snapshot.h): needs the generated proto, so only with it.
# banditctl's replay subcommand (client/cmd_replay.cc, in client_commands) uses both libraries.
if(TARGET bandit_proto)
  add_library(replay_snapshot STATIC ${CMAKE_CURRENT_LIST_DIR}/model_snapshot.cc)
  target_include_directories(replay_snapshot PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(replay_snapshot PUBLIC bandit bandit_proto absl::status absl::statusor
    absl::strings)
endif()
if(TARGET client_commands)
  target_link_libraries(client_commands PUBLIC replay_lib replay_snapshot)
endif()
