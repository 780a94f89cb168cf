#!/bin/sh
# Runs the standard server_load set against a fresh bandit-server on loopback and writes the
# figures, with the command lines and the machine they came from, into bench/RESULTS.md:
#   1. closed loop saturation, K=20 and K=100, d=32 (with 10% Rewards mixed in), then Reward unary
#   2. open loop at 2,000 Choose/s, K=20, d=32 (and Health, Reward unary at the same rate)
#   3. find_max_rate: the highest open-loop rate with Choose p99 <= 1 ms (and Health's, for scale),
#      then the same with p99 <= 10 ms, which still says something when the machine is busy
#   4. sync_writes off and on: the closed-loop Choose + Reward set again, once per mode, then
#      both again with --blocking_workers=0 (the calls on gRPC's own callback threads)
#   5. RewardStream: 100,000 decisions, then a Reward for each over 4 streams; the learner's lag
# Sections of bench/RESULTS.md written by other tools (any "## " section other than this
# script's "## Summary" and "## Full output") are kept, after this script's.
# About 2-4 minutes (at most about 5); every run is bounded by its flags (find_max_rate: 75 s and
# 50 s per search) and, in case, by `timeout`.
# Usage: bench/run_server_load.sh [build dir] [output file]
set -eu
here="$(cd "$(dirname "$0")" && pwd)"
build="${1:-$here/../build}"
out="${2:-$here/RESULTS.md}"
bin="$build/bench/server_load"
[ -x "$bin" ] || { echo "no $bin: cmake --build $build --target server_load bandit-server" >&2; exit 1; }

tmp="$(mktemp)"
summary="$(mktemp)"
others="$(mktemp)"
trap 'rm -f "$tmp" "$summary" "$tmp.run" "$others"' EXIT
# Other tools' sections of the results file, kept as they are.
if [ -f "$out" ]; then
  awk '/^## /{keep = ($0 != "## Summary" && $0 != "## Full output" && index($0, "## Notes (bench/server_load_notes.md") != 1)} keep' "$out" >"$others"
fi
started=$(date +%s)

# run TITLE ARGS...: one server_load invocation, its command line and output into $tmp.
run() {
  title="$1"; shift
  echo "== $title" >&2
  t0=$(date +%s)
  status=0
  timeout 240 "$bin" "$@" >"$tmp.run" 2>&1 || status=$?
  t1=$(date +%s)
  cat "$tmp.run" >&2
  {
    printf '\n### %s\n\n```\n$ bench/server_load %s\n' "$title" "$*"
    cat "$tmp.run"
    printf '```\n(%s s, exit status %s)\n' "$((t1 - t0))" "$status"
  } >>"$tmp"
  {
    printf '\n**%s** (`%s`)\n\n```\n' "$title" "$*"
    grep -E '^(call |health |getmodel |choose_|reward_|reward_stream:|find_max_rate |highest|  [a-z_0-9]+ +(p50|[0-9])|  note)' "$tmp.run" || true
    printf '```\n'
  } >>"$summary"
}

load_before="$(cut -d' ' -f1-3 /proc/loadavg)"

run "Closed loop saturation, K=20 and K=100, d=32, 4 client threads, Reward unary" \
  --mode=closed --threads=4 --arms=20,100 --context_dim=32 --requests=20000 --phase_seconds=8 \
  --reward_fraction=0.1 --reward_delay=100
run "Open loop, 2,000 Choose/s, K=20, d=32" \
  --mode=open --rate=2000 --duration_s=8 --threads=4 --arms=20 --context_dim=32 \
  --reward_fraction=0.1 --reward_delay=100
run "find_max_rate: highest open-loop rate with Choose p99 <= 1 ms, K=20, d=32" \
  --find_max_rate --threads=4 --arms=20 --context_dim=32 --start_rate=200 --step_factor=1.25 \
  --max_steps=22 --step_seconds=2 --min_step_calls=1000 --step_retries=2 --p99_target_us=1000 --search_seconds=75 \
  --reward_fraction=0.1 --reward_delay=100

run "find_max_rate with a relaxed target, p99 <= 10 ms, for scale on a noisy machine, K=20, d=32" \
  --find_max_rate --threads=4 --arms=20 --context_dim=32 --start_rate=200 --step_factor=1.25 \
  --max_steps=22 --step_seconds=2 --min_step_calls=1000 --step_retries=2 --p99_target_us=10000 --search_seconds=50 \
  --reward_fraction=0.1 --reward_delay=100

run "sync_writes off: closed loop, K=20, d=32, 4 client threads, Reward unary" \
  --mode=closed --threads=4 --arms=20 --context_dim=32 --requests=20000 --phase_seconds=6 \
  --reward_fraction=0.1 --reward_delay=100
run "sync_writes on (every commit fsyncs the WAL): closed loop, K=20, d=32, 4 client threads, Reward unary" \
  --mode=closed --threads=4 --arms=20 --context_dim=32 --requests=20000 --phase_seconds=6 \
  --reward_fraction=0.1 --reward_delay=100 --server_args=--sync_writes

run "sync_writes off, storage-bound calls on gRPC's callback threads (--blocking_workers=0), for comparison" \
  --mode=closed --threads=4 --arms=20 --context_dim=32 --requests=20000 --phase_seconds=6 \
  --reward_fraction=0.1 --reward_delay=100 --server_args=--blocking_workers=0
run "sync_writes on, storage-bound calls on gRPC's callback threads (--blocking_workers=0), for comparison" \
  --mode=closed --threads=4 --arms=20 --context_dim=32 --requests=20000 --phase_seconds=6 \
  --reward_fraction=0.1 --reward_delay=100 "--server_args=--sync_writes --blocking_workers=0"

run "RewardStream: 100,000 decisions, then one Reward each over 4 streams, learner lag" \
  --reward_stream=100000 --fill_seconds=60 --threads=4 --arms=20 --context_dim=32

load_after="$(cut -d' ' -f1-3 /proc/loadavg)"
finished=$(date +%s)
cpu="$(grep -m1 'model name' /proc/cpuinfo | sed 's/.*: //')"
commit="$(git -C "$here" describe --always --dirty 2>/dev/null || echo unknown)"

{
  printf '# bandit-server load: results\n\n'
  printf 'Written by `bench/run_server_load.sh` (%s s in all). ' "$((finished - started))"
  printf 'Date: %s. Commit: %s.\n' "$(date -u '+%Y-%m-%d %H:%M:%S UTC')" "$commit"
  printf 'Machine: `nproc` = %s, CPU: %s. ' "$(nproc)" "$cpu"
  printf 'Load average (1/5/15 min) before: %s, after: %s.\n\n' "$load_before" "$load_after"
  cat <<'EOF'
**Read the ratios, not the absolute figures.** The machine is shared with other engineers'
builds and runs and is noisy; the server, its RocksDB and the load generator compete for the same
cores, so absolute throughput and tails move from run to run. Each run measures the empty RPC
(grpc.health.v1.Health/Check) on the same server in the same mode at the same concurrency (closed
loop) or rate (open loop), and every call type is also reported as a multiple of it.

How to read it: closed loop = each client thread sends its next call when the previous one
returned (saturation throughput). Open loop = calls are sent on a fixed schedule whatever is
outstanding, and latency is measured from the *scheduled* send time (coordinated omission
corrected), so queueing shows in the tail; "send lag" is how late the generator itself was.
"server CPU/call" is the server process's CPU time (all threads, user + sys, from /proc) from a
phase's start until its learner caught up after it (Drain), per call of the phase: what a call
costs the server, its learning included. Other load on the machine moves it far less than
throughput, so it is the steadier ratio on a shared machine.
choose_K rows are Choose with K candidates and a d=32 dense context, top_n 1; reward_in_K are the
Rewards mixed into that phase (10% of decisions, 100 decisions after their Choose); reward_unary
is Reward alone for decisions that got none. getmodel is our own service's read path (a registry
lookup and one RocksDB point read of the model's counters, no write). find_max_rate steps the rate x1.25 from 200/s (each step at
least 2 s and 1,000 calls) and stops at the first step whose p99 exceeds 1 ms in three attempts,
so the figure is within 20% below the limit the machine allowed at the time. When even the
empty RPC misses 1 ms at the lowest rate, the machine's noise floor is above the target and the
1 ms search says nothing about the server; the 10 ms search is then the one to compare.

## Summary
EOF
  cat "$summary"
  cat "$here/server_load_notes.md"
  printf '\n## Full output\n'
  cat "$tmp"
  if [ -s "$others" ]; then
    printf '\n'
    cat "$others"
  fi
} >"$out"
echo "wrote $out" >&2
