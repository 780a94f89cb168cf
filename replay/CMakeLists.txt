# Offline evaluation: no server, no gRPC. Three libraries, each with the "replay/x.h" include root:
#   replay          log readers (OBD CSV, VW DSJSON, the service's decision log) and the replay
#                   engine that evaluates target policies off-policy; bandit/ and nlohmann-json
#                   (Debian nlohmann-json3-dev, header-only) only
#   simulate        the synthetic-environment, multiclass and multitask (task group)
#                   simulations and their SVG plot; bandit/ and nlohmann-json (JSON output)
#   model_snapshot  ModelSnapshot files for warm starts (replay --train --out); spec/ and the
#                   API messages (api_proto), not the gRPC stubs
add_library(replay STATIC
  line_reader.cc
  obd_reader.cc
  dsjson_reader.cc
  decision_log_reader.cc
  replay.cc)
bandit_module(replay replay)
target_link_libraries(replay PUBLIC bandit absl::status absl::statusor absl::strings absl::time
  absl::flat_hash_map nlohmann_json::nlohmann_json)

add_library(simulate STATIC simulate.cc simulate_multiclass.cc simulate_multitask.cc svg_plot.cc)
bandit_module(simulate replay)
target_link_libraries(simulate PUBLIC bandit absl::status absl::statusor absl::strings
  absl::str_format absl::span nlohmann_json::nlohmann_json Threads::Threads)

add_library(model_snapshot STATIC model_snapshot.cc)
bandit_module(model_snapshot replay)
target_link_libraries(model_snapshot PUBLIC bandit spec api_proto absl::status absl::statusor
  absl::strings)
