# client/: the C++ gRPC client library and the banditctl command-line tool.
#   client_lib        BanditClient (client/bandit_client.h): gRPC stubs, no banditctl code
#   cli               banditctl's flag parser and output (client/flags.h, client/output.h);
#                     Abseil and protobuf (proto JSON), no gRPC
#   offline_commands  `simulate` and `replay` (client/offline_commands.h) over replay/'s
#                     libraries; no gRPC
#   client_commands   the server subcommands (client/commands.h) over client_lib
#   banditctl         main.cc only: a dispatcher over both command sets
add_library(client_lib STATIC bandit_client.cc)
bandit_module(client_lib client)
target_link_libraries(client_lib PUBLIC api_grpc spec absl::status absl::statusor absl::strings
  absl::time absl::span absl::function_ref)

add_library(cli STATIC flags.cc output.cc)
bandit_module(cli client)
target_link_libraries(cli PUBLIC protobuf::libprotobuf absl::status absl::statusor absl::strings
  absl::time absl::span)

add_library(offline_commands STATIC cmd_simulate.cc cmd_replay.cc)
target_link_libraries(offline_commands PUBLIC cli replay simulate model_snapshot
  absl::str_format)

add_library(client_commands STATIC
  commands.cc
  connection.cc
  feature_args.cc
  files.cc
  cmd_arm.cc
  cmd_checkpoint.cc
  cmd_choose.cc
  cmd_export.cc
  cmd_groups.cc
  cmd_models.cc
  cmd_regret.cc
  cmd_reward.cc)
target_link_libraries(client_commands PUBLIC cli client_lib absl::str_format absl::time)

add_executable(banditctl banditctl_main.cc)
target_link_libraries(banditctl PRIVATE offline_commands client_commands)
