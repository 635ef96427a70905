# shellcheck shell=bash
# Sourced by the benchmark scripts (bench-load.sh, bench-cpu.sh): builds the release binary and
# starts `serve` on a free 127.0.0.1 port with its defaults (extra flags through
# CLAMP_BENCH_SERVE_ARGS) except the log level: warn, without the per-call access log line of
# the default info (its cost is in docs/benchmarks.md, "How the load generator measures"),
# waits until health answers and stops it on exit. Sets `bin`, `port`, `target` and `server`
# (the PID).

# shellcheck source=scripts/lib.sh
source scripts/lib.sh

# The plain release build (the production image's binary is the same code, linked statically).
cargo build --quiet --release --locked --bin clamp-planner
bin=target/release/clamp-planner
port="$(free_port)"
# shellcheck disable=SC2034 # read by the scripts that source this file
target="http://127.0.0.1:$port"

# shellcheck disable=SC2086 # word splitting of the extra flags is intended
CLAMP_LOG_LEVEL=warn "$bin" serve --listen "127.0.0.1:$port" ${CLAMP_BENCH_SERVE_ARGS:-} &
server=$!
trap 'kill "$server" 2>/dev/null || true; wait "$server" 2>/dev/null || true' EXIT
wait_serving "$bin" "$port" || true
