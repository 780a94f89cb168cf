# Microbenchmarks of the scoring kernel, the policies and the posterior update, with the
# machine's GEMM rate and memory bandwidth measured in the same run for comparison.
add_executable(bandit_bench bandit_bench.cc)
target_link_libraries(bandit_bench PRIVATE bandit benchmark::benchmark)
