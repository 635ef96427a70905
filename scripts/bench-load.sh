#!/usr/bin/env bash
# Reproduces the tables of docs/benchmarks.md: a release server and the load generator on this
# host (127.0.0.1 only), each RPC at concurrency 1, 4, 16, 64 beside the health-Check baseline,
# then the overload run. Usage: scripts/bench-load.sh [DURATION]   (default 5s per cell)
set -euo pipefail
cd "$(dirname "$0")/.."
duration="${1:-5s}"
out="target/bench-load"
mkdir -p "$out"

# The same static release binary as the container image (one release build for both).
RUSTFLAGS='-C target-feature=+crt-static' \
  cargo build --quiet --release --locked --target x86_64-unknown-linux-gnu --bin clamp-planner
bin=target/x86_64-unknown-linux-gnu/release/clamp-planner
port="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
target="http://127.0.0.1:$port"

CLAMP_LOG_LEVEL=warn "$bin" serve --listen "127.0.0.1:$port" &
server=$!
trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true' EXIT
for _ in $(seq 1 50); do "$bin" health --addr "127.0.0.1:$port" >/dev/null 2>&1 && break; sleep 0.2; done
rss() { awk '/VmRSS/ {print $2}' "/proc/$server/status"; }

echo "server pid $server on $target; $(nproc) cores; $duration per cell; RSS at start $(rss) kB"
echo
echo "| RPC | concurrency | requests/s (all) | OK/s | p50 ms | p99 ms | shed % | links/s | health Check req/s (same run) |"
echo "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
for c in 1 4 16 64; do
  "$bin" load --target "$target" --rpc health --concurrency "$c" --duration "$duration" \
    --format json >"$out/health-c$c.json"
  for rpc in plan-followers predict-connectivity; do
    "$bin" load --target "$target" --rpc "$rpc" --links 1000 --team paper --concurrency "$c" \
      --duration "$duration" --format json >"$out/$rpc-c$c.json"
    python3 - "$out/$rpc-c$c.json" "$out/health-c$c.json" <<'PY'
import json, sys
s = json.load(open(sys.argv[1])); h = json.load(open(sys.argv[2]))
ok = s["status_codes"].get("OK", 0)
secs = s["total_ms"] / 1e3
shed = 100.0 * (s["count"] - ok) / max(s["count"], 1)
links = f'{s["items"]["per_second"]:,.0f}' if s.get("items") else "–"
print(f'| {s["rpc"]} | {s["concurrency"]} | {s["requests_per_second"]:,.0f} | {ok / secs:,.0f} | '
      f'{s["latency_ms"]["p50"]:.3f} | {s["latency_ms"]["p99"]:.3f} | {shed:.1f} | {links} | '
      f'{h["requests_per_second"]:,.0f} |')
PY
  done
done
echo
echo "RSS after the table: $(rss) kB"

echo
echo "Overload: 64 PredictConnectivity workers (10000 links each) past the concurrency limit,"
echo "with a health-Check client alongside"
"$bin" load --target "$target" --rpc predict-connectivity --links 10000 --concurrency 64 \
  --duration "$duration" --format json >"$out/overload.json" &
flood=$!
sleep 1
"$bin" load --target "$target" --rpc health --concurrency 1 --duration 2s --format json \
  >"$out/overload-health.json"
rss_during="$(rss)"
wait "$flood"
python3 - "$out/overload.json" "$out/overload-health.json" "$rss_during" "$(rss)" <<'PY'
import json, sys
s = json.load(open(sys.argv[1])); h = json.load(open(sys.argv[2]))
print(f'  flood: {s["count"]} calls, {s["requests_per_second"]:,.0f}/s, status codes {s["status_codes"]}')
print(f'  flood latency p50 {s["latency_ms"]["p50"]:.3f} ms, p99 {s["latency_ms"]["p99"]:.3f} ms')
if s["errors"]:
    print(f'  errors: {s["errors"]}')
print(f'  health during the flood: {h["count"]} calls, {h["status_codes"]}, '
      f'p50 {h["latency_ms"]["p50"]:.3f} ms, p99 {h["latency_ms"]["p99"]:.3f} ms')
print(f'  RSS during {sys.argv[3]} kB, after {sys.argv[4]} kB')
PY
