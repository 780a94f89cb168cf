# bench/quantile.h: the latency quantile the in-process tools share (header only).
add_library(bench_quantile INTERFACE)
bandit_module(bench_quantile bench)

# Microbenchmarks of the scoring kernel, the policies and the posterior update, with the
# machine's GEMM rate and memory bandwidth measured in the same run for comparison.
add_executable(bandit_bench bandit_bench.cc)
target_link_libraries(bandit_bench PRIVATE bandit benchmark::benchmark)

# Offline replay throughput (rows/s) on OBD-shaped rows: parsing alone and with one LinUCB target.
add_executable(replay_bench replay_bench.cc)
target_link_libraries(replay_bench PRIVATE replay benchmark::benchmark)

# Load generator against the real bandit-server over loopback, closed loop (saturation) or open
# loop at a fixed rate (latency from the scheduled send time), with --find_max_rate: Health/Check
# (the empty RPC), GetModel, Choose at K candidates mixed with Reward, Reward alone; throughput,
# p50/p99/p99.9 and ratios to the empty RPC of the same run. Not a test (not in ctest): run
# build-*/bench/server_load, or bench/run_server_load.sh for the standard set and RESULTS.md.
add_executable(server_load server_load.cc)
target_link_libraries(server_load PRIVATE api_grpc absl::flags absl::flags_parse absl::flags_usage
  absl::strings Threads::Threads)
target_compile_definitions(server_load PRIVATE BANDIT_SERVER_PATH="$<TARGET_FILE:bandit-server>")
add_dependencies(server_load bandit-server)

# Scale of the serving core, in process: a 1,000,000-arm model vs a 1,000-arm one (Choose latency
# ratio, RSS, bytes per arm, restart time) and 5,000,000 pending decisions vs none (Choose latency
# ratio, expiry sweep rate). Not a test: run build/bench/scale_bench (minutes, a few GB of disk).
add_executable(scale_bench scale_bench.cc)
target_link_libraries(scale_bench PRIVATE bench_quantile server_core storage absl::flags absl::flags_parse
  absl::strings)

# The regret estimate on a loaded core, in process: a /metrics scrape (last estimate, re-scored in
# the background) vs a re-scoring GetRegret (what each scrape did before), and Choose latency
# beside each. Not a test: run build/bench/regret_bench.
add_executable(regret_bench regret_bench.cc)
target_link_libraries(regret_bench PRIVATE bench_quantile server_grpc server_core absl::flags absl::flags_parse)
