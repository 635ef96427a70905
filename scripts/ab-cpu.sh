#!/usr/bin/env bash
# CPU per call of two server builds, interleaved (docs/benchmarks.md): for each round, each
# binary serves on 127.0.0.1 and drives itself with its load generator (a warm-up, then N
# calls); its server's and its client's CPU are divided by N (scripts/lib.sh, cpu_per_call).
# Interleaving keeps this shared machine's drift out of the comparison.
# Usage: N=3000 C=4 ROUNDS=3 scripts/ab-cpu.sh BIN_A BIN_B LOAD-ARGS...
#   e.g. scripts/ab-cpu.sh /tmp/before target/release/clamp-planner \
#          --rpc predict-connectivity --wire columnar --links 1000
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/lib.sh
source scripts/lib.sh
a="$1"; b="$2"; shift 2
n="${N:-3000}"; c="${C:-4}"; rounds="${ROUNDS:-3}"
port="$(free_port)"
for round in $(seq 1 "$rounds"); do
  for label in A B; do
    bin="$a"; [ "$label" = B ] && bin="$b"
    CLAMP_LOG_LEVEL=warn "$bin" serve --listen "127.0.0.1:$port" &
    server=$!
    wait_serving "$bin" "$port" || { kill "$server"; echo "$label: no SERVING" >&2; exit 1; }
    read -r server_us client_us rate codes < <(cpu_per_call "$bin" "$server" "$n" \
      --target "http://127.0.0.1:$port" "$@" --concurrency "$c")
    kill "$server"; wait "$server" 2>/dev/null || true
    echo "round $round $label: server $server_us µs/call, client $client_us, $rate calls/s, status $codes"
  done
done
