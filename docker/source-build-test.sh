#!/usr/bin/env bash
# The from-source path a user elsewhere takes, run here: docker/compose.yaml's planner `build`
# (docker/Dockerfile.build: a static build in a Rust image, then `scratch`) through
# podman-compose, then the image it made: static, non-root, health SERVING on 127.0.0.1 with
# host networking, its own load generator, a clean exit on SIGTERM.
#   docker/source-build-test.sh
# No image can be pulled here, so the Rust image is made locally: Debian bookworm (debootstrap,
# with gcc, libc6-dev and binutils, as in rust:*-bookworm) plus this machine's own toolchain
# (`rustc --print sysroot`) and trust store, passed as RUST_IMAGE. Crates come from crates.io
# over the host's network. CLAMP_BUILD_PROFILE: release (the default) or container, which
# scripts/test (and so CI) uses for its shorter build (docs/deployment.md gives both times).
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"
log_tag=source-build
work="$root/target/source-build"
# say, fail, podman_setup, debian_image, run_planner, stop_cleanly.
# shellcheck source=docker/podman-env.sh
source "$root/docker/podman-env.sh"
# free_port.
# shellcheck source=scripts/lib.sh
source "$root/scripts/lib.sh"
podman_setup
if [ ! -x "$root/.venv/bin/podman-compose" ]; then
  [ -x "$root/.venv/bin/python" ] || python3 -m venv "$root/.venv"
  "$root/.venv/bin/python" -m pip install --quiet -r "$root/docker/requirements-tools.txt"
fi

sysroot="$(rustc --print sysroot)"
version="$(rustc --version | cut -d' ' -f2)"
rust_image="localhost/clamp-rust-base:$version-bookworm"
add_toolchain() { # ROOTFS: cargo, rustc and the host target's libraries under /usr/local/rust
  mkdir -p "$1/usr/local/rust" "$1/usr/local/cargo"
  (cd "$sysroot" && tar -c bin/cargo bin/rustc lib/*.so* lib/rustlib/etc \
    lib/rustlib/x86_64-unknown-linux-gnu) | tar -C "$1/usr/local/rust" -x
  # The host's trust store, not only Debian's: where egress goes through a TLS-inspecting
  # proxy with its own CA (as here), cargo in the build must trust what the host trusts.
  cp /etc/ssl/certs/ca-certificates.crt "$1/etc/ssl/certs/ca-certificates.crt"
}
debian_image "$rust_image" gcc,libc6-dev,binutils,ca-certificates add_toolchain \
  'ENV PATH=/usr/local/cargo/bin:/usr/local/rust/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  'ENV CARGO_HOME=/usr/local/cargo'

image=localhost/clamp-planner:0.1.0
export CLAMP_RUST_IMAGE="$rust_image" CLAMP_BUILD_PROFILE="${CLAMP_BUILD_PROFILE:-release}"
# The commit, marked -dirty when tracked files differ from it (COPY . . takes them).
CLAMP_REVISION="$(git rev-parse HEAD 2>/dev/null || echo unknown)"
git diff --quiet HEAD -- 2>/dev/null || CLAMP_REVISION="$CLAMP_REVISION-dirty"
export CLAMP_REVISION
say "podman-compose build planner (docker/Dockerfile.build on $rust_image, profile $CLAMP_BUILD_PROFILE; about 2.5 min from nothing, under 1 min with podman's caches; log: $work/build.log)"
start=$SECONDS
# podman-compose does not pass compose's build.network on, and a bridge network is not an
# option here: the build's RUN steps use the host's network. podman builds OCI images unless
# told otherwise, and OCI images have no HEALTHCHECK. --no-cache: buildah 1.28 reuses a cached
# LABEL step whatever its build args (a stale revision label); the cache mounts still keep the
# crates and compiled dependencies, so only the crate itself is compiled again.
with_progress "$work/build.log" "$root/.venv/bin/podman-compose" -f docker/compose.yaml \
  --podman-build-args='--network host --format docker --no-cache' build planner \
  || { tail -30 "$work/build.log"; fail "compose build"; }
# The build stage of an earlier run (gigabytes): its cache mounts hold what a rebuild reuses.
podman image prune -f >/dev/null
say "built in $((SECONDS - start)) s; image size $(podman image inspect --format '{{.Size}}' "$image") bytes"
[ "$(podman image inspect --format '{{.Config.User}}' "$image")" = "65532:65532" ] || fail "image runs as root"
label() { podman image inspect --format "{{index .Config.Labels \"org.opencontainers.image.$1\"}}" "$image"; }
[ "$(label title) $(label revision)" = "clamp-planner $CLAMP_REVISION" ] \
  || fail "OCI labels: title '$(label title)', revision '$(label revision)'"
podman image inspect --format '{{.Config.Healthcheck.Test}}' "$image" | grep -q 'clamp-planner health' \
  || fail "the image has no HEALTHCHECK"
# Only the binary is in the image: a `scratch` image with a dynamic binary would not start.
name=clamp-planner-source-build
cleanup() { podman rm -f -t 0 "$name" >/dev/null 2>&1 || true; }
trap cleanup EXIT
cleanup
port="$(free_port)"
run_planner "$name" "$image" "$port"
for _ in $(seq 1 150); do
  podman exec "$name" /clamp-planner health >/dev/null 2>&1 && break
  sleep 0.2
done
status="$(podman exec "$name" /clamp-planner health)" \
  || { podman logs "$name" 2>&1 | tail -20; fail "no SERVING"; }
[ "$status" = SERVING ] || fail "clamp-planner health inside says $status"
podman healthcheck run "$name" >/dev/null || fail "the image's HEALTHCHECK is not healthy"
say "inside it, clamp-planner health: $status; the image's own HEALTHCHECK: healthy"
say "its own load generator, 200 PlanFollowers calls on the paper team"
podman exec "$name" /clamp-planner load --target "http://127.0.0.1:$port" --rpc plan-followers \
  --concurrency 4 --requests 200 --format json >"$work/load.json"
grep -q '"OK": 200' "$work/load.json" || { cat "$work/load.json"; fail "load run had failures"; }
stop_cleanly "$name"
say "passed"
