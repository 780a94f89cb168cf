#!/bin/sh
# Runs the bandit microbenchmarks (about a minute) and prints, after Google Benchmark's own
# table, a summary of every kernel against the GEMM peak and copy bandwidth of the same run.
# Usage: bench/run_bench.sh [build dir] [extra benchmark flags...]
set -eu
build="${1:-$(dirname "$0")/../build}"
[ $# -gt 0 ] && shift
exec "$build/bench/bandit_bench" --benchmark_min_time=0.1 --benchmark_counters_tabular=true "$@"
