# Microbenchmarks of the scoring kernel, the policies and the posterior update, with the
# machine's GEMM rate and memory bandwidth measured in the same run for comparison.
add_executable(bandit_bench bandit_bench.cc)
target_link_libraries(bandit_bench PRIVATE bandit benchmark::benchmark)

# Offline replay throughput (rows/s) on OBD-shaped rows: parsing alone and with one LinUCB target.
if(TARGET replay_lib)
  add_executable(replay_bench replay_bench.cc)
  target_link_libraries(replay_bench PRIVATE replay_lib benchmark::benchmark)
endif()
