#!/usr/bin/env bash
# CPU per call of two server builds, interleaved (docs/benchmarks.md): for each round, each
# binary serves on 127.0.0.1, drives itself with its load generator (a warm-up, then N calls),
# and its server's CPU (utime + stime from /proc) and the client's (/usr/bin/time) are divided
# by N. Interleaving keeps this shared machine's drift out of the comparison.
# Usage: N=3000 C=4 ROUNDS=3 scripts/ab-cpu.sh BIN_A BIN_B LOAD-ARGS...
#   e.g. scripts/ab-cpu.sh /tmp/before target/release/clamp-planner \
#          --rpc predict-connectivity --wire columnar --links 1000
set -euo pipefail
a="$1"; b="$2"; shift 2
n="${N:-3000}"; c="${C:-4}"; rounds="${ROUNDS:-3}"
port="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
ticks() { awk '{print $14 + $15}' "/proc/$1/stat"; }
for round in $(seq 1 "$rounds"); do
  for label in A B; do
    bin="$a"; [ "$label" = B ] && bin="$b"
    CLAMP_LOG_LEVEL=warn "$bin" serve --listen "127.0.0.1:$port" &
    server=$!
    for _ in $(seq 1 50); do "$bin" health --addr "127.0.0.1:$port" >/dev/null 2>&1 && break; sleep 0.1; done
    "$bin" load --target "http://127.0.0.1:$port" "$@" --concurrency "$c" --requests $((n / 10 + 1)) >/dev/null
    before="$(ticks "$server")"
    /usr/bin/time -f '%U %S' -o "$out/time" "$bin" load --target "http://127.0.0.1:$port" "$@" \
      --concurrency "$c" --requests "$n" --format json >"$out/summary.json"
    after="$(ticks "$server")"
    kill "$server"; wait "$server" 2>/dev/null || true
    python3 - "$label" "$round" "$n" "$before" "$after" "$(getconf CLK_TCK)" "$out/time" "$out/summary.json" <<'PY'
import json, sys
label, round_, n, before, after, tck, time_file, summary = sys.argv[1:]
n, tck = int(n), int(tck)
user, system = map(float, open(time_file).read().split()[-2:])
server = (int(after) - int(before)) / tck / n * 1e6
client = (user + system) / n * 1e6
s = json.load(open(summary))
print(f"round {round_} {label}: server {server:.1f} µs/call, client {client:.1f}, "
      f"{s['requests_per_second']:,.0f} calls/s, status {s['status_codes']}")
PY
  done
done
