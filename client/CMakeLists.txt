# Offline client tools: the simulation demo. bandit/ only, no gRPC.
add_library(client_offline STATIC ${CMAKE_CURRENT_SOURCE_DIR}/simulate.cc)
target_include_directories(client_offline PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(client_offline PUBLIC bandit absl::status absl::statusor absl::strings
  absl::str_format absl::span)

# banditctl: a dispatcher over subcommands (client/banditctl_main.cc).
add_executable(banditctl ${CMAKE_CURRENT_SOURCE_DIR}/banditctl_main.cc)
target_link_libraries(banditctl PRIVATE client_offline)
