#!/usr/bin/env bash
# Reproduces the tables of docs/benchmarks.md: a release server and the load generator on this
# host (127.0.0.1 only), each RPC at concurrency 1, 4, 16, 64 beside the health-Check baseline,
# then the overload run. Usage: scripts/bench-load.sh [DURATION]   (default 5s per cell)
# Extra `serve` flags through CLAMP_BENCH_SERVE_ARGS, e.g.
#   CLAMP_BENCH_SERVE_ARGS='--max-concurrent-requests 64' scripts/bench-load.sh
set -euo pipefail
cd "$(dirname "$0")/.."
duration="${1:-5s}"
out="target/bench-load"
mkdir -p "$out"

# shellcheck source=scripts/bench-server.sh
source scripts/bench-server.sh
rss() { awk '/VmRSS/ {print $2}' "/proc/$server/status"; }

echo "server pid $server on $target (serve ${CLAMP_BENCH_SERVE_ARGS:-with defaults}, log level warn); $(nproc) cores;"
echo "$duration per cell; RSS at start $(rss) kB; load at start: $(uptime | sed 's/.*load/load/')"
echo
echo "| RPC | concurrency | requests/s (all) | OK/s | p50 ms | p99 ms | not OK % | links/s | health Check req/s (same run) | OK/s ÷ health |"
echo "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
for c in 1 4 16 64; do
  "$bin" load --target "$target" --rpc health --concurrency "$c" --duration "$duration" \
    --format json >"$out/health-c$c.json"
  # PredictConnectivity twice: the same links as nested messages and as packed columns.
  for cell in plan-followers:nested predict-connectivity:nested predict-connectivity:columnar; do
    rpc="${cell%%:*}"; wire="${cell##*:}"
    "$bin" load --target "$target" --rpc "$rpc" --links 1000 --team paper --wire "$wire" \
      --concurrency "$c" --duration "$duration" --format json >"$out/$rpc-$wire-c$c.json"
    python3 - "$out/$rpc-$wire-c$c.json" "$out/health-c$c.json" "$rpc" "$wire" <<'PY'
import json, sys
s = json.load(open(sys.argv[1])); h = json.load(open(sys.argv[2]))
label = sys.argv[3] + (" (columnar)" if sys.argv[3] == "predict-connectivity" and sys.argv[4] == "columnar" else "")
ok = s["status_codes"].get("OK", 0)
secs = s["total_ms"] / 1e3
shed = 100.0 * (s["count"] - ok) / max(s["count"], 1)
links = f'{s["items"]["per_second"]:,.0f}' if s.get("items") else "–"
print(f'| {label} | {s["concurrency"]} | {s["requests_per_second"]:,.0f} | {ok / secs:,.0f} | '
      f'{s["latency_ms"]["p50"]:.3f} | {s["latency_ms"]["p99"]:.3f} | {shed:.1f} | {links} | '
      f'{h["requests_per_second"]:,.0f} | {ok / secs / h["requests_per_second"]:.2f} |')
PY
  done
done
echo
echo "RSS after the table: $(rss) kB; load: $(uptime | sed 's/.*load/load/')"

echo
echo "Overload: 64 PredictConnectivity workers (10000 links each) past the concurrency limit and"
echo "the wait queue, with a health-Check client alongside"
"$bin" load --target "$target" --rpc predict-connectivity --links 10000 --concurrency 64 \
  --duration "$duration" --format json >"$out/overload.json" &
flood=$!
# RSS sampled from /proc every 100 ms while the flood runs.
(while kill -0 "$flood" 2>/dev/null; do rss; sleep 0.1; done) >"$out/overload-rss.txt" &
sampler=$!
sleep 1
"$bin" load --target "$target" --rpc health --concurrency 1 --duration 2s --format json \
  >"$out/overload-health.json"
wait "$flood"
wait "$sampler"
python3 - "$out/overload.json" "$out/overload-health.json" "$out/overload-rss.txt" "$(rss)" <<'PY'
import json, sys
s = json.load(open(sys.argv[1])); h = json.load(open(sys.argv[2]))
samples = [int(line) for line in open(sys.argv[3]) if line.strip()]
print(f'  flood: {s["count"]} calls, {s["requests_per_second"]:,.0f}/s, status codes {s["status_codes"]}')
print(f'  flood latency p50 {s["latency_ms"]["p50"]:.3f} ms, p99 {s["latency_ms"]["p99"]:.3f} ms')
for code, p in s["latency_ms_by_code"].items():
    print(f'    {code}: p50 {p["p50"]:.3f} ms, p99 {p["p99"]:.3f} ms')
if s["errors"]:
    print(f'  errors: {s["errors"]}')
print(f'  health during the flood: {h["count"]} calls, {h["status_codes"]}, '
      f'p50 {h["latency_ms"]["p50"]:.3f} ms, p99 {h["latency_ms"]["p99"]:.3f} ms')
print(f'  RSS during the flood ({len(samples)} samples): min {min(samples)} kB, '
      f'max {max(samples)} kB; after {sys.argv[4]} kB')
PY
echo "load at the end: $(uptime | sed 's/.*load/load/')"
