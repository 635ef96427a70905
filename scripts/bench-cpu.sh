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
  read -r server_us client_us rate _ < <(cpu_per_call "$bin" "$server" "$n" "${args[@]}")
  label="$rpc"; [ "$wire" = columnar ] && label="$rpc (columnar)"
  python3 -c "s, c, r = $server_us, $client_us, $rate
print(f'| $label | {s:.1f} | {c:.1f} | {s + c:.1f} | {r:,.0f} | {2e6 / (s + c):,.0f} |')"
done
echo
echo "load at the end: $(uptime | sed 's/.*load/load/')"
