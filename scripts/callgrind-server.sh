#!/usr/bin/env bash
# Instructions the server executes per call of one RPC, counted by callgrind (repeatable
# whatever else this machine does; docs/benchmarks.md quotes them). Starts the release server
# under valgrind on 127.0.0.1, warms it up, zeroes the counters, drives N calls with the load
# generator and divides the instructions of all server threads by N.
# Usage: scripts/callgrind-server.sh N CONCURRENCY LOAD-ARGS...
#   e.g. scripts/callgrind-server.sh 3000 16 --rpc plan-followers --team paper
#        scripts/callgrind-server.sh 100 1 --rpc predict-connectivity --wire columnar --links 1000
#        scripts/callgrind-server.sh 3000 16 --rpc health
# Use a concurrency at which nothing is shed (under valgrind the server is ~50x slower).
set -euo pipefail
cd "$(dirname "$0")/.."
n="$1"; c="$2"; shift 2
# shellcheck source=scripts/lib.sh
source scripts/lib.sh
cargo build --quiet --release --locked --bin clamp-planner
bin=target/release/clamp-planner
port="$(free_port)"
out="$(mktemp -d)"
CLAMP_LOG_LEVEL=warn valgrind --tool=callgrind --callgrind-out-file="$out/callgrind.out" \
  "$bin" serve --listen "127.0.0.1:$port" 2>"$out/valgrind.log" &
server=$!
trap 'kill -INT "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true; rm -rf "$out"' EXIT
wait_serving "$bin" "$port" 150 || { echo "no SERVING under valgrind" >&2; exit 1; }
"$bin" load --target "http://127.0.0.1:$port" "$@" --concurrency "$c" --requests $((n / 10 + 1)) >/dev/null
callgrind_control --zero "$server" >/dev/null 2>&1
"$bin" load --target "http://127.0.0.1:$port" "$@" --concurrency "$c" --requests "$n" \
  --format json >"$out/summary.json"
callgrind_control --dump "$server" >/dev/null 2>&1
sleep 1 # the dump is written asynchronously
total=0
for dump in "$out"/callgrind.out.*; do
  ir="$(callgrind_annotate --auto=no "$dump" | awk '/PROGRAM TOTALS/ {gsub(",", "", $1); print $1}')"
  total=$((total + ir))
done
python3 - "$total" "$n" "$out/summary.json" <<'PY'
import json, sys
total, n, summary = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
codes = json.load(open(summary))["status_codes"]
print(f"{total:,} instructions over {n} calls: {total / n:,.0f} per call; status {codes}")
if codes.get("OK", 0) != n:
    print("warning: not every call was OK; lower the concurrency", file=sys.stderr)
PY
