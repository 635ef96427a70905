# shellcheck shell=bash
# Sourced by docker/smoke-test.sh and docker/source-build-test.sh (which set `log_tag` and
# `work` first): their messages, podman on this machine, minimal Debian base images made here
# (no image can be pulled), and running and stopping the planner's container.

say() { printf '  [%s] %s\n' "${log_tag:?}" "$*"; }
fail() { printf '  [%s] FAILED: %s\n' "${log_tag:?}" "$*" >&2; exit 1; }

# Runs COMMAND... with its output in LOG, saying every 30 s how long it has run and the
# log's last line, so that a step of minutes is not silent. Returns the command's status.
with_progress() { # LOG COMMAND...
  local log="$1" pid status start=$SECONDS last
  shift
  "$@" >"$log" 2>&1 &
  pid=$!
  while ! wait_for_exit "$pid" 30; do
    last="$(tail -n 1 "$log" 2>/dev/null | cut -c1-100)"
    say "  ... $((SECONDS - start)) s${last:+: $last}"
  done
  wait "$pid"
  status=$?
  return "$status"
}

# True once PID has exited, false if it still runs after SECONDS.
wait_for_exit() { # PID SECONDS
  local i
  for ((i = 0; i < $2; i++)); do
    kill -0 "$1" 2>/dev/null || return 0
    sleep 1
  done
  ! kill -0 "$1" 2>/dev/null
}

# Installs podman, buildah, runc and debootstrap from Debian's packages where missing, and
# exports CONTAINERS_CONF for this machine (docs/deployment.md): runc, not crun; explicit
# ulimits, or runc fails setting rlimits; cgroup v1 without systemd.
podman_setup() {
  local missing=() tool
  for tool in podman buildah runc debootstrap; do
    command -v "$tool" >/dev/null || missing+=("$tool")
  done
  mkdir -p "${work:?}"
  if [ ${#missing[@]} -gt 0 ]; then
    [ "$(id -u)" = 0 ] || fail "need ${missing[*]} (apt-get install -y ${missing[*]}, as root)"
    say "installing ${missing[*]} from Debian (a minute or two on a fresh machine)"
    # A fresh machine may have no package lists yet.
    with_progress "$work/apt.log" env DEBIAN_FRONTEND=noninteractive apt-get update -q \
      || { tail -20 "$work/apt.log"; fail "apt-get update"; }
    with_progress "$work/apt.log" env DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" \
      || { tail -20 "$work/apt.log"; fail "apt-get install ${missing[*]}"; }
  fi
  cat >"$work/containers.conf" <<'CONF'
[containers]
default_ulimits = ["nofile=20000:20000", "nproc=4096:4096"]

[engine]
runtime = "runc"
cgroup_manager = "cgroupfs"
events_logger = "file"
CONF
  export CONTAINERS_CONF="$work/containers.conf"
}

# Imports IMAGE, unless podman has it already: Debian bookworm (debootstrap, minbase variant,
# with the comma-separated PACKAGES), on which `HOOK ROOTFS` runs before the import (`:` for
# none), with the Dockerfile instructions CHANGE... (podman import --change).
debian_image() { # IMAGE PACKAGES HOOK CHANGE...
  local image="$1" packages="$2" hook="$3" rootfs="$work/rootfs" change args=()
  shift 3
  podman image exists "$image" && return 0
  for change in "$@"; do args+=(--change "$change"); done
  rm -rf "$rootfs"
  say "building $image (debootstrap bookworm, minbase + $packages; a minute or two, once)"
  with_progress "$work/debootstrap.log" debootstrap --variant=minbase --include="$packages" \
    bookworm "$rootfs" "${CLAMP_DEBIAN_MIRROR:-http://deb.debian.org/debian}" \
    || { tail -20 "$work/debootstrap.log"; fail "debootstrap"; }
  "$hook" "$rootfs"
  tar -C "$rootfs" -c . | podman import --quiet "${args[@]}" - "$image" >/dev/null
  rm -rf "$rootfs"
}

# Starts IMAGE as the container NAME on the host's network, listening on 127.0.0.1:PORT only
# (never a bridge network), read-only and without capabilities.
run_planner() { # NAME IMAGE PORT
  say "podman run --network host on 127.0.0.1:$3"
  podman run -d --name "$1" --network host --read-only --cap-drop ALL \
    -e "CLAMP_LISTEN=127.0.0.1:$3" -e "CLAMP_HEALTH_ADDR=127.0.0.1:$3" "$2" >/dev/null
}

# Stops CONTAINER with SIGTERM (podman stop) and fails unless it exited 0; WHAT prefixes the
# messages.
stop_cleanly() { # CONTAINER [WHAT]
  local code
  podman stop -t 20 "$1" >/dev/null
  code="$(podman inspect --format '{{.State.ExitCode}}' "$1")"
  [ "$code" = 0 ] || { podman logs "$1" 2>&1 | tail -20; fail "${2:-}exit code $code after SIGTERM"; }
  say "${2:-}clean exit (0) after SIGTERM"
}
