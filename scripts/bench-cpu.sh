#!/usr/bin/env bash
# CPU time per call of the server and of the load generator, per RPC (docs/benchmarks.md,
# "CPU per call"). Throughput on this shared 2-core machine swings by ±30 % with whatever else
# runs; the CPU each process spends per call swings less, and it is what bounds throughput when
# both share the cores: calls/s ≤ cores / (server + client CPU per call).
# Usage: scripts/bench-cpu.sh [REQUESTS] [CONCURRENCY] [CONNECTIONS]   (default 30000 4 1)
set -euo pipefail
cd "$(dirname "$0")/.."
requests="${1:-30000}"
concurrency="${2:-4}"
connections="${3:-1}"

# shellcheck source=scripts/bench-server.sh
source scripts/bench-server.sh
# utime + stime of the server, in clock ticks (fields 14 and 15 of /proc/PID/stat).
server_ticks() { awk '{print $14 + $15}' "/proc/$server/stat"; }
out="$(mktemp -d)"

echo "$requests calls per RPC at concurrency $concurrency over $connections connection(s); $(nproc) cores;"
echo "load at start: $(uptime | sed 's/.*load/load/')"
echo
echo "| RPC | server CPU µs/call | client CPU µs/call | total µs/call | calls/s (this run) | bound 2 cores / total |"
echo "| --- | ---: | ---: | ---: | ---: | ---: |"
for cell in health:nested plan-followers:nested predict-connectivity:nested \
  predict-connectivity:columnar; do
  rpc="${cell%%:*}"; wire="${cell##*:}"
  n="$requests"
  # 1000 exact links per PredictConnectivity call: a tenth of the calls is plenty.
  [ "$rpc" = predict-connectivity ] && n=$((requests / 10))
  args=(--target "$target" --rpc "$rpc" --team paper --links 1000 --wire "$wire"
    --concurrency "$concurrency" --connections "$connections")
  "$bin" load "${args[@]}" --requests $((n / 10 + 1)) >/dev/null # warm-up
  before="$(server_ticks)"
  /usr/bin/time -f '%U %S' -o "$out/time" "$bin" load "${args[@]}" --requests "$n" \
    --format json >"$out/summary.json"
  after="$(server_ticks)"
  label="$rpc"; [ "$wire" = columnar ] && label="$rpc (columnar)"
  python3 - "$label" "$n" "$before" "$after" "$(getconf CLK_TCK)" "$out/time" "$out/summary.json" <<'PY'
import json, sys
rpc, n, before, after, tck, time_file, summary = sys.argv[1:]
n, tck = int(n), int(tck)
user, system = map(float, open(time_file).read().split()[-2:])
server = (int(after) - int(before)) / tck / n * 1e6
client = (user + system) / n * 1e6
rate = json.load(open(summary))["requests_per_second"]
print(f"| {rpc} | {server:.1f} | {client:.1f} | {server + client:.1f} | {rate:,.0f} | "
      f"{2e6 / (server + client):,.0f} |")
PY
done
echo
echo "load at the end: $(uptime | sed 's/.*load/load/')"
