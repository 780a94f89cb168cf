#!/bin/sh
# Soak: a real bandit-server under steady, realistic load for a bounded time, sampled every few
# seconds, to show that nothing grows without bound (README "Overload and shutdown").
#
# Starts bandit-server on a fresh temporary RocksDB directory (loopback, /metrics on a free
# port), then runs bench/server_load against it in open loop: RATE Choose/s (K candidates, d=32)
# for DURATION_S, a Reward for REWARD_FRACTION of the decisions REWARD_DELAY decisions later,
# on a model whose reward window is WINDOW_S (minutes), so unrewarded decisions expire and
# pending decisions level off at about RATE x (1 - REWARD_FRACTION) x WINDOW_S. Every SAMPLE_S
# it records the server's RSS (/proc VmRSS), pending decisions and decisions (GetRegret, via
# banditctl), the learner lag in events (/metrics bandit_learner_lag_events) and its p99 in ms
# (GetRegret), and prints them as a table. Verdict: the least-squares slope of RSS and of
# pending over the second half of the run against the first half; "flat" when the second-half
# slope is at most a quarter of the first half's or below a small absolute floor (RSS 0.5 MiB/min,
# pending 0.5% of its mean per minute). The learner lag must stay below 10% of max_learner_lag.
# Exit status: 0 flat, 1 growing, 2 setup failure.
#
# Usage: bench/soak.sh [build dir]     (environment, defaults in brackets:)
#   DURATION_S [600] RATE [300] SAMPLE_S [20] WINDOW_S [120] REWARD_FRACTION [0.3]
#   REWARD_DELAY [3000] K [20] SERVER_ARGS [""]
# Every wait is bounded: the load run by DURATION_S (+ 60 s), start-up by 20 s, stop by 30 s.
set -eu
here="$(cd "$(dirname "$0")" && pwd)"
build="${1:-$here/../build}"
DURATION_S="${DURATION_S:-600}"
RATE="${RATE:-300}"
SAMPLE_S="${SAMPLE_S:-20}"
WINDOW_S="${WINDOW_S:-120}"
REWARD_FRACTION="${REWARD_FRACTION:-0.3}"
REWARD_DELAY="${REWARD_DELAY:-3000}"
K="${K:-20}"
SERVER_ARGS="${SERVER_ARGS:-}"
server_bin="$build/server/bandit-server"
load_bin="$build/bench/server_load"
ctl="$build/client/banditctl"
for b in "$server_bin" "$load_bin" "$ctl"; do
  [ -x "$b" ] || { echo "soak: no $b (cmake --build $build --target bandit-server server_load banditctl)" >&2; exit 2; }
done

tmp="$(mktemp -d /tmp/soak-XXXXXX)"
server_pid=""
load_pid=""
cleanup() {
  [ -n "$load_pid" ] && kill "$load_pid" 2>/dev/null || true
  [ -n "$server_pid" ] && kill -KILL "$server_pid" 2>/dev/null || true
  rm -rf "$tmp"
}
trap cleanup EXIT INT TERM

# A free port for /metrics: bind 0 and read what the kernel chose.
metrics_port="$(/usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')"
# shellcheck disable=SC2086
"$server_bin" --data_dir="$tmp/data" --port=0 --port_file="$tmp/port" \
  --metrics_port="$metrics_port" $SERVER_ARGS >"$tmp/server.log" 2>&1 &
server_pid=$!
i=0
while [ ! -s "$tmp/port" ]; do
  i=$((i + 1))
  if [ "$i" -gt 200 ] || ! kill -0 "$server_pid" 2>/dev/null; then
    echo "soak: bandit-server did not start:" >&2; tail -20 "$tmp/server.log" >&2; exit 2
  fi
  sleep 0.1
done
addr="$(cat "$tmp/port")"

echo "soak: bandit-server pid $server_pid on $addr, /metrics :$metrics_port; load: $RATE Choose/s," \
  "K=$K, d=32, rewards for $REWARD_FRACTION of decisions $REWARD_DELAY decisions later," \
  "reward window ${WINDOW_S}s, ${DURATION_S}s, sample every ${SAMPLE_S}s"
timeout $((DURATION_S + 60)) "$load_bin" --server_address="$addr" --mode=open --rate="$RATE" \
  --duration_s="$DURATION_S" --threads=4 --arms="$K" --context_dim=32 \
  --reward_fraction="$REWARD_FRACTION" --reward_delay="$REWARD_DELAY" \
  --reward_window_s="$WINDOW_S" --reward_unary=false --health_phase=false --warmup=50 \
  >"$tmp/load.log" 2>&1 &
load_pid=$!

samples="$tmp/samples"
printf '%8s %9s %10s %10s %11s %11s\n' "t s" "RSS MiB" "decisions" "pending" "lag events" "lag p99 ms"
start=$(date +%s)
next=$start
while kill -0 "$load_pid" 2>/dev/null; do
  now=$(date +%s)
  if [ "$now" -ge "$next" ]; then
    t=$((now - start))
    rss_kb="$(awk '/^VmRSS:/ {print $2}' "/proc/$server_pid/status" 2>/dev/null || echo 0)"
    # A sample whose GetRegret fails (the model not created yet, a deadline under load) is shown
    # as "-" and left out of the verdict.
    regret="$("$ctl" regret --server="$addr" --model=load --json --timeout=30s 2>/dev/null || echo '{}')"
    decisions="$(echo "$regret" | jq -r '.decisions // "-"')"
    pending="$(echo "$regret" | jq -r '.pending // "-"')"
    lag_ms="$(echo "$regret" | jq -r '(.learnerLagP99Ms // .learner_lag_p99_ms // 0) | . * 10 | round / 10')"
    lag_events="$(curl -s --max-time 2 "http://127.0.0.1:$metrics_port/metrics" |
      awk '/^bandit_learner_lag_events[ {]/ {print $NF; exit}')"
    [ -n "$lag_events" ] || lag_events=0
    printf '%8d %9.1f %10s %10s %11s %11s\n' "$t" "$(echo "$rss_kb" | awk '{print $1/1024}')" \
      "$decisions" "$pending" "$lag_events" "$lag_ms"
    [ "$decisions" = "-" ] || echo "$t $rss_kb $pending $lag_events" >>"$samples"
    next=$((next + SAMPLE_S))
  fi
  sleep 1
done
load_status=0
wait "$load_pid" || load_status=$?
load_pid=""

echo
echo "load tool (exit status $load_status):"
grep -E '^(call |choose_|reward_|  +send lag| +first )' "$tmp/load.log" || tail -20 "$tmp/load.log"

# Graceful stop, bounded: SIGTERM, then SIGKILL after 30 s.
kill -TERM "$server_pid"
i=0
while kill -0 "$server_pid" 2>/dev/null && [ "$i" -lt 300 ]; do i=$((i + 1)); sleep 0.1; done
server_status=0
if kill -0 "$server_pid" 2>/dev/null; then
  kill -KILL "$server_pid"; server_status=killed
else
  wait "$server_pid" || server_status=$?
fi
server_pid=""
echo "bandit-server stopped with SIGTERM: exit status $server_status"

max_lag="$(grep -o 'max_learner_lag=[0-9]*' "$tmp/server.log" 2>/dev/null | tail -1 | cut -d= -f2)"
[ -n "$max_lag" ] || max_lag=200000
echo
awk -v max_lag="$max_lag" -v load_status="$load_status" '
  function slope(lo, hi,   i, n, sx, sy, sxx, sxy, mx, my) {
    n = 0; sx = sy = sxx = sxy = 0
    for (i = lo; i <= hi; i++) { n++; sx += T[i]; sy += Y[i]; sxx += T[i]*T[i]; sxy += T[i]*Y[i] }
    if (n < 2 || n * sxx - sx * sx == 0) return 0
    return (n * sxy - sx * sy) / (n * sxx - sx * sx) * 60   # per minute
  }
  function mean(lo, hi,   i, s) { s = 0; for (i = lo; i <= hi; i++) s += Y[i]; return s / (hi - lo + 1) }
  function judge(name, unit, floor_abs, rel_floor,   a, b, m, floor, flat) {
    a = slope(1, half); b = slope(half + 1, n); m = mean(half + 1, n)
    floor = floor_abs; if (rel_floor > 0 && rel_floor * m > floor) floor = rel_floor * m
    flat = (b <= 0.25 * a || b <= floor)
    printf "%-8s slope first half %+10.2f %s/min, second half %+10.2f %s/min (floor %.2f): %s\n",
           name, a, unit, b, unit, floor, flat ? "flat" : "GROWING"
    return flat
  }
  { n++; T[n] = $1; rss[n] = $2 / 1024; pend[n] = $3; lag[n] = $4 }
  END {
    if (n < 4) { print "verdict: too few samples"; exit 2 }
    half = int(n / 2)
    for (i = 1; i <= n; i++) Y[i] = rss[i];  ok_rss = judge("RSS", "MiB", 0.5, 0)
    for (i = 1; i <= n; i++) Y[i] = pend[i]; ok_pend = judge("pending", "", 0, 0.005)
    maxlag = 0; for (i = 1; i <= n; i++) if (lag[i] > maxlag) maxlag = lag[i]
    ok_lag = maxlag < 0.1 * max_lag
    printf "learner lag: max %d events sampled (limit max_learner_lag %d): %s\n", maxlag, max_lag,
           ok_lag ? "ok" : "HIGH"
    # The load tool status (shed or failed calls) is reported above, not judged here.
    ok = ok_rss && ok_pend && ok_lag
    if (ok) print "verdict: BOUNDED (RSS and pending flat in the second half, lag low)"
    else print "verdict: NOT BOUNDED (see above)"
    if (ok) exit 0
    exit 1
  }' "$samples"
