# shellcheck shell=bash
# Sourced by the benchmark scripts: a free port, waiting for a server, and the CPU per call of
# a load run (server from /proc, client from /usr/bin/time), so each script says only what it
# measures.

# A free TCP port on 127.0.0.1.
free_port() {
  python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

# Waits (up to ~TRIES × 0.2 s) until BIN's health check answers SERVING on 127.0.0.1:PORT.
wait_serving() { # BIN PORT [TRIES]
  for _ in $(seq 1 "${3:-50}"); do
    "$1" health --addr "127.0.0.1:$2" >/dev/null 2>&1 && return 0
    sleep 0.2
  done
  return 1
}

# Runs BIN's load generator with LOAD-ARGS (target included) for a warm-up of N/10 + 1 calls,
# then N calls, and prints "SERVER_US CLIENT_US CALLS_PER_S STATUS_CODES": the CPU time per
# call of the server (utime + stime of SERVER_PID, /proc/PID/stat fields 14 and 15) and of
# the load generator, the call rate, and the status codes as JSON.
cpu_per_call() { # BIN SERVER_PID N LOAD-ARGS...
  local bin="$1" pid="$2" n="$3" dir before after
  shift 3
  dir="$(mktemp -d)"
  "$bin" load "$@" --requests $((n / 10 + 1)) >/dev/null
  before="$(awk '{print $14 + $15}' "/proc/$pid/stat")"
  /usr/bin/time -f '%U %S' -o "$dir/time" "$bin" load "$@" --requests "$n" --format json \
    >"$dir/summary.json"
  after="$(awk '{print $14 + $15}' "/proc/$pid/stat")"
  python3 - "$n" "$before" "$after" "$(getconf CLK_TCK)" "$dir/time" "$dir/summary.json" <<'PY'
import json, sys
n, before, after, tck = (int(v) for v in sys.argv[1:5])
user, system = map(float, open(sys.argv[5]).read().split()[-2:])
summary = json.load(open(sys.argv[6]))
print(f"{(after - before) / tck / n * 1e6:.1f} {(user + system) / n * 1e6:.1f} "
      f"{summary['requests_per_second']:.0f} {json.dumps(summary['status_codes'], separators=(',', ':'))}")
PY
  rm -rf "$dir"
}
