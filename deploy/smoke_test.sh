#!/usr/bin/env bash
# Smoke test of a bandit-server binary with deploy/server.textproto:
#   config parses -> server serves -> /metrics and /healthz answer (and promtool accepts the
#   exposition, if installed) -> gRPC health says SERVING
#   (if python3-grpcio is installed) -> the Docker HEALTHCHECK command works -> SIGTERM exits 0.
# Usage: deploy/smoke_test.sh path/to/bandit-server [metrics_port]
# Uses a fresh temporary data directory; loopback only; removes everything it created.
set -euo pipefail

server=${1:?usage: $0 path/to/bandit-server [metrics_port]}
metrics_port=${2:-0}
here=$(cd "$(dirname "$0")" && pwd)
dir=$(mktemp -d /tmp/bandit-smoke.XXXXXX)
pid=""
cleanup() {
  if [[ -n "$pid" ]] && kill -0 "$pid" 2>/dev/null; then kill -KILL "$pid"; fi
  rm -rf "$dir"
}
trap cleanup EXIT
fail() { echo "FAIL: $*" >&2; echo "--- server log" >&2; cat "$dir/log" >&2 || true; exit 1; }

# Port 0 (the default) picks a free port; the server announces it in --metrics_port_file.
"$server" --config="$here/server.textproto" --data_dir="$dir/data" \
  --listen_address=127.0.0.1:0 --metrics_address="127.0.0.1:$metrics_port" \
  --metrics_port_file="$dir/metrics" --port_file="$dir/port" >"$dir/log" 2>&1 &
pid=$!
for _ in $(seq 1 300); do
  [[ -s "$dir/port" ]] && break
  kill -0 "$pid" 2>/dev/null || fail "server exited early"
  sleep 0.1
done
[[ -s "$dir/port" ]] || fail "no port file after 30 s"
addr=$(cat "$dir/port")
metrics_port=$(cat "$dir/metrics") && metrics_port=${metrics_port##*:}
echo "serving on $addr, metrics on 127.0.0.1:$metrics_port"

curl -fsS -o /dev/null --max-time 5 "http://127.0.0.1:$metrics_port/healthz" || fail "/healthz"
echo "/healthz: 200"
metrics=$(curl -fsS --max-time 5 "http://127.0.0.1:$metrics_port/metrics") || fail "/metrics"
grep -q '^# TYPE bandit_decisions_total counter$' <<<"$metrics" || fail "/metrics lacks bandit_decisions_total"
echo "/metrics: $(grep -c '^# TYPE ' <<<"$metrics") metric families"
if command -v promtool >/dev/null; then
  promtool check metrics <<<"$metrics" || fail "promtool check metrics"
  echo "promtool check metrics: ok"
fi
code=$(curl -s -o /dev/null -w '%{http_code}' --max-time 5 "http://127.0.0.1:$metrics_port/nope")
[[ "$code" == "404" ]] || fail "unknown path answered $code, want 404"

# The Dockerfile's HEALTHCHECK command, with the port substituted.
/bin/bash -c "exec 3<>/dev/tcp/127.0.0.1/$metrics_port && printf 'GET /healthz HTTP/1.0\r\n\r\n' >&3 && head -n1 <&3 | grep -q ' 200 '" \
  || fail "Docker HEALTHCHECK command"
echo "Docker HEALTHCHECK command: ok"

# What Kubernetes' grpc probe does: grpc.health.v1.Health/Check, for "" and the service name.
if /usr/bin/python3 -c 'import grpc' 2>/dev/null; then
  /usr/bin/python3 - "$addr" <<'EOF' || fail "gRPC health check"
import sys, grpc
ch = grpc.insecure_channel(sys.argv[1])
grpc.channel_ready_future(ch).result(timeout=10)
check = ch.unary_unary('/grpc.health.v1.Health/Check')  # raw bytes in and out
for service in ['', 'bandit.v1.BanditService']:
    name = service.encode()
    req = (b'\x0a' + bytes([len(name)]) + name) if name else b''  # HealthCheckRequest.service = 1
    resp = check(req, timeout=5)
    assert resp == b'\x08\x01', (service, resp)  # HealthCheckResponse.status = SERVING (1)
    print(f'gRPC health "{service}": SERVING')
try:
    check(b'\x0a\x03bad', timeout=5)
    sys.exit('unknown service should be NOT_FOUND')
except grpc.RpcError as e:
    assert e.code() == grpc.StatusCode.NOT_FOUND, e.code()
    print('gRPC health "bad": NOT_FOUND')
EOF
else
  echo "gRPC health: skipped (python3-grpcio not installed)"
fi

kill -TERM "$pid"
rc=0
wait "$pid" || rc=$?
pid=""
[[ "$rc" == 0 ]] || fail "exit status $rc after SIGTERM, want 0"
echo "SIGTERM: exit 0"
grep -q 'shutting down' "$dir/log" || fail "no shutdown line in the log"
echo "PASS"
