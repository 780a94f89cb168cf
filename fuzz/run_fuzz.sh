#!/usr/bin/env bash
# Builds the libFuzzer targets with clang-14 in build-fuzz/ (BANDIT_FUZZ=ON: libFuzzer, ASan,
# UBSan) and runs each for a bounded time, one at a time, single process; prints libFuzzer's final
# figures per target (executions, exec/s, cov, ft, corpus size) and any crash input.
#
#   fuzz/run_fuzz.sh [seconds per target, default 60] [target ...]   (targets without _fuzzer)
#
# Seeds: fuzz/corpus/<target>_fuzzer/ and fuzz/regressions/<target>_fuzzer/ (read, not written).
# New inputs go to build-fuzz/fuzz-work/<target>/corpus/, crashes to build-fuzz/fuzz-work/<target>/.
# Exit status 1 when a target crashed or failed to run. Needs clang-14 and libfuzzer-14-dev (or
# clang's own libFuzzer runtime, which Debian's clang-14 package ships).
set -euo pipefail
secs=${1:-60}
shift || true
root=$(cd "$(dirname "$0")/.." && pwd)
build=$root/build-fuzz
all=(request_validation core posterior model_snapshot obd_reader dsjson_reader
     decision_log_reader line_reader)
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=("${all[@]}")

launcher=()
command -v ccache >/dev/null && launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
# -O1 -g without NDEBUG: asserts (Eigen's dimension checks included) stay on while fuzzing.
cmake -S "$root" -B "$build" -G Ninja -DCMAKE_CXX_COMPILER=clang++-14 "${launcher[@]}" \
  -DBANDIT_FUZZ=ON -DBANDIT_BUILD_TESTS=OFF -DBANDIT_BUILD_BENCH=OFF \
  -DCMAKE_BUILD_TYPE=RelWithDebInfo "-DCMAKE_CXX_FLAGS_RELWITHDEBINFO=-O1 -g" >/dev/null
cmake --build "$build" -j"${JOBS:-2}" --target "${targets[@]/%/_fuzzer}"

status=0
summary=()
for t in "${targets[@]}"; do
  bin=$build/fuzz/${t}_fuzzer
  work=$build/fuzz-work/$t
  mkdir -p "$work/corpus"
  log=$work/last_run.log
  echo "== $t: ${secs}s"
  # libFuzzer stops at a missing directory; a target may have no regressions yet.
  dirs=("$work/corpus")
  for d in "$root/fuzz/corpus/${t}_fuzzer" "$root/fuzz/regressions/${t}_fuzzer"; do
    [ -d "$d" ] && dirs+=("$d")
  done
  set +e
  "$bin" -max_total_time="$secs" -timeout=25 -rss_limit_mb=2048 -print_final_stats=1 \
    -artifact_prefix="$work/" "${dirs[@]}" >"$log" 2>&1
  rc=$?
  set -e
  done_line=$(grep -E '^#[0-9]+[[:space:]]+DONE' "$log" | tail -1 || true)
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
  cov=$(sed -n 's/.*cov: \([0-9]*\) ft: \([0-9]*\) corp: \([0-9]*\).*/cov \1 ft \2 corpus \3/p' \
        "$log" | tail -1)
  if [ $rc -ne 0 ] || [ -z "$done_line" ]; then
    status=1
    crash=$(ls -t "$work"/crash-* "$work"/leak-* "$work"/timeout-* "$work"/oom-* 2>/dev/null | head -1 || true)
    summary+=("$t: FAILED (exit $rc) after ${execs:-?} execs; input: ${crash:-none}; log: $log")
    grep -m5 -E 'ERROR|FUZZ_CHECK|runtime error|answered' "$log" || true
  else
    summary+=("$t: ${execs} execs, ${rate} exec/s, ${cov}")
  fi
done
echo
echo "== summary (${secs}s per target)"
printf '%s\n' "${summary[@]}"
exit $status
