# Microbenchmarks of the scoring kernel, the policies and the posterior update, with the
# machine's GEMM rate and memory bandwidth measured in the same run for comparison.
add_executable(bandit_bench bandit_bench.cc)
target_link_libraries(bandit_bench PRIVATE bandit benchmark::benchmark)

# Offline replay throughput (rows/s) on OBD-shaped rows: parsing alone and with one LinUCB target.
add_executable(replay_bench replay_bench.cc)
target_link_libraries(replay_bench PRIVATE replay benchmark::benchmark)

# Closed-loop load against the real bandit-server over loopback: Health/Check (the empty RPC),
# GetModel, Choose at K candidates and Reward, with throughput and p50/p90/p99 for each. Not a
# test (not in ctest): run build-*/bench/server_load.
add_executable(server_load server_load.cc)
target_link_libraries(server_load PRIVATE api_grpc absl::flags absl::flags_parse absl::flags_usage
  absl::strings Threads::Threads)
target_compile_definitions(server_load PRIVATE BANDIT_SERVER_PATH="$<TARGET_FILE:bandit-server>")
add_dependencies(server_load bandit-server)
