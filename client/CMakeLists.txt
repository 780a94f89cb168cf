# Offline client tools: the simulation demo. bandit/ only, no gRPC.
add_library(client_offline STATIC ${CMAKE_CURRENT_SOURCE_DIR}/simulate.cc
  ${CMAKE_CURRENT_SOURCE_DIR}/simulate_multiclass.cc ${CMAKE_CURRENT_SOURCE_DIR}/svg_plot.cc)
target_include_directories(client_offline PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(client_offline PUBLIC bandit absl::status absl::statusor absl::strings
  absl::str_format absl::span)

# banditctl: a dispatcher over subcommands (client/banditctl_main.cc).
add_executable(banditctl ${CMAKE_CURRENT_SOURCE_DIR}/banditctl_main.cc)
target_link_libraries(banditctl PRIVATE client_offline)

# gRPC client (client/bandit_client.h) and banditctl's RPC subcommands (client/commands.h).
  add_library(client_lib STATIC ${CMAKE_CURRENT_SOURCE_DIR}/bandit_client.cc)
  target_include_directories(client_lib PUBLIC ${PROJECT_SOURCE_DIR})
  target_link_libraries(client_lib PUBLIC api_grpc spec absl::status absl::statusor
    absl::strings absl::time absl::span absl::function_ref client_offline)
  file(GLOB CLIENT_COMMAND_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cmd_*.cc)
  add_library(client_commands STATIC ${CMAKE_CURRENT_SOURCE_DIR}/commands.cc
    ${CLIENT_COMMAND_SOURCES})
  target_link_libraries(client_commands PUBLIC client_lib absl::str_format)
  target_link_libraries(banditctl PRIVATE client_commands)
  target_compile_definitions(banditctl PRIVATE BANDITCTL_WITH_RPC=1)
include(${CMAKE_CURRENT_SOURCE_DIR}/replay.cmake)
