#!/usr/bin/env bash
# Container smoke test: builds the image from the host-built static binary, runs it with host
# networking on 127.0.0.1 (never a bridge network), waits for health SERVING, drives it with
# the Python client's demo loop and the load generator, sends SIGTERM and checks a clean exit;
# then does the same through `podman kube play`, then the TLS Deployment (docker/k8s/tls/) with
# a throwaway CA made here: mutual TLS, the plaintext health port, refusals, a certificate
# rotated by SIGHUP; and runs docker/compose.yaml (planner and fleet client containers) with
# podman-compose. Idempotent; run from any directory.
#   docker/smoke-test.sh
# Needs root (or podman/buildah/runc already installed) on Debian 12.
set -euo pipefail
cd "$(dirname "$0")/.."
root="$PWD"

log_tag=smoke
work="$root/target/smoke"
# say, fail, podman_setup, debian_image, run_planner, stop_cleanly.
# shellcheck source=docker/podman-env.sh
source "$root/docker/podman-env.sh"
# debootstrap: the fleet client's Python base image is built here (see "compose" below).
podman_setup
mkdir -p "$root/target/image"

# --- image --------------------------------------------------------------------------------
# scripts/test passes CLAMP_IMAGE_PROFILE=dev: its tests were built for the same static target,
# so the binary is already there. Run alone, the light `container` profile (Cargo.toml) is the
# default; CLAMP_IMAGE_PROFILE=release tests the production build (docs/deployment.md).
profile="${CLAMP_IMAGE_PROFILE:-container}"
say "building the static binary (profile $profile, crt-static)"
RUSTFLAGS='-C target-feature=+crt-static' \
  cargo build --quiet --profile "$profile" --locked --target x86_64-unknown-linux-gnu --bin clamp-planner
profile_dir="$profile"
[ "$profile" = dev ] && profile_dir=debug
binary="$root/target/x86_64-unknown-linux-gnu/$profile_dir/clamp-planner"
# A static-pie has no program interpreter (`ldd` exits 0 on it too, so it cannot tell).
if readelf -lW "$binary" | grep -q 'Requesting program interpreter'; then
  fail "$binary is dynamically linked"
fi
# Only the binary goes into the build context; debug info stays on the host.
strip -o "$root/target/image/clamp-planner" "$binary"

image=localhost/clamp-planner:0.1.0
version="$("$binary" --version | cut -d' ' -f2)"
# The commit, marked -dirty when tracked files differ from it (the binary is built from them).
revision="$(git -C "$root" rev-parse HEAD 2>/dev/null || echo unknown)"
git -C "$root" diff --quiet HEAD -- 2>/dev/null || revision="$revision-dirty"
say "building $image (version $version, revision $revision)"
previous="$(podman image inspect --format '{{.Id}}' "$image" 2>/dev/null || true)"
# --no-cache: buildah 1.28 reuses a cached LABEL step whatever its build args, so the image
# kept the revision of the first build (caught by the label check below); the layers here are
# one COPY of the binary, so nothing is lost.
podman build --quiet --no-cache --format docker --build-arg VERSION="$version" \
  --build-arg REVISION="$revision" -f docker/Dockerfile -t "$image" "$root/target/image" >/dev/null
# The tag's earlier image, untagged now (unless a container still uses it).
if [ -n "$previous" ] && [ "$previous" != "$(podman image inspect --format '{{.Id}}' "$image")" ]; then
  podman rmi "$previous" >/dev/null 2>&1 || true
fi
say "image size: $(podman image inspect --format '{{.Size}}' "$image") bytes"
[ "$(podman image inspect --format '{{.Config.User}}' "$image")" = "65532:65532" ] || fail "image runs as root"
label() { podman image inspect --format "{{index .Config.Labels \"org.opencontainers.image.$1\"}}" "$image"; }
[ "$(label version) $(label revision)" = "$version $revision" ] \
  || fail "OCI labels: version '$(label version)', revision '$(label revision)'"

# free_port, wait_serving BIN PORT [TRIES] (0.2 s apart).
# shellcheck source=scripts/lib.sh
source "$root/scripts/lib.sh"

# The project venv: the Python client (the demo loop), and docker/requirements-tools.txt
# (kube-play.py's PyYAML, podman-compose); scripts/test has installed both already.
[ -x "$root/.venv/bin/python" ] || python3 -m venv "$root/.venv"
if ! "$root/.venv/bin/python" -c 'import clamp_planner' 2>/dev/null; then
  "$root/.venv/bin/python" -m pip install --quiet -e "$root/clients/python"
fi
if [ ! -x "$root/.venv/bin/podman-compose" ] || ! "$root/.venv/bin/python" -c 'import yaml' 2>/dev/null; then
  "$root/.venv/bin/python" -m pip install --quiet -r "$root/docker/requirements-tools.txt"
fi

demo_steps=3
load_calls=50
exercise() { # PORT: the Python demo loop and a short load run against the container
  say "python demo loop, $demo_steps steps"
  "$root/.venv/bin/python" -m clamp_planner.demo --target "127.0.0.1:$1" --steps "$demo_steps" \
    | sed 's/^/    /'
  say "load generator, $load_calls PlanFollowers calls on the paper team"
  "$binary" load --target "http://127.0.0.1:$1" --rpc plan-followers --concurrency 4 \
    --requests "$load_calls" --format json >"$work/load.json"
  grep -q "\"OK\": $load_calls" "$work/load.json" || { cat "$work/load.json"; fail "load run had failures"; }
}

# --- podman run ---------------------------------------------------------------------------
name=clamp-planner-smoke
compose() { "$root/.venv/bin/podman-compose" -f "$root/docker/compose.yaml" "$@"; }
cleanup() {
  podman rm -f -t 0 "$name" >/dev/null 2>&1 || true
  [ -f "$work/kube.yaml" ] && podman kube down "$work/kube.yaml" >/dev/null 2>&1 || true
  [ -f "$work/kube-tls.yaml" ] && podman kube down "$work/kube-tls.yaml" >/dev/null 2>&1 || true
  [ -x "$root/.venv/bin/podman-compose" ] && compose down -t 0 >/dev/null 2>&1 || true
}
trap cleanup EXIT
cleanup

port="$(free_port)"
run_planner "$name" "$image" "$port"
wait_serving "$binary" "$port" 150 || { podman logs "$name" | tail -20; fail "no SERVING on 127.0.0.1:$port"; }
podman healthcheck run "$name" >/dev/null || fail "the image's HEALTHCHECK is not healthy"
[ "$(podman inspect --format '{{.EffectiveCaps}}' "$name")" = "[]" ] || fail "the container has capabilities"
say "health SERVING; the image's own HEALTHCHECK: healthy; no capabilities"
exercise "$port"

say "SIGTERM (podman stop)"
stop_cleanly "$name"
podman rm "$name" >/dev/null

# --- podman kube play ---------------------------------------------------------------------
# The Deployment Kubernetes runs, changed only where one podman host needs it (host network on
# 127.0.0.1, one replica, this image; docker/k8s/kube-play.py says what and why).
port="$(free_port)"
metrics_port="$(free_port)"
"$root/.venv/bin/python" docker/k8s/kube-play.py docker/k8s/deployment.yaml "$image" "$port" \
  "$metrics_port" >"$work/kube.yaml"
say "podman kube play docker/k8s/deployment.yaml (hostNetwork) on 127.0.0.1:$port"
podman kube play --replace "$work/kube.yaml" >/dev/null
# podman 4.3 names a Deployment's pod `<name>-pod-<replica>` and its containers
# `<pod>-<container>`: clamp-planner-pod-0-clamp-planner.
container="$(podman ps --format '{{.Names}}' | grep -E '^clamp-planner-pod(-[0-9]+)?-clamp-planner$' | head -1)"
[ -n "$container" ] || { podman ps -a; fail "kube play: no planner container"; }
wait_serving "$binary" "$port" 150 || { podman logs "$container" 2>&1 | tail -20; fail "kube play: no SERVING"; }
# What podman made of the Deployment's pod and container security contexts and limits.
applied="$(podman inspect --format '{{.Config.User}} {{.HostConfig.ReadonlyRootfs}} {{.HostConfig.SecurityOpt}} caps={{.EffectiveCaps}} {{.HostConfig.Memory}} {{.HostConfig.NanoCpus}}' "$container")"
[ "$applied" = "65532:65532 true [no-new-privileges] caps=[] 402653184 2000000000" ] \
  || fail "kube play: user, read-only root, no-new-privileges, capabilities, limits: got '$applied'"
say "kube play: $container SERVING as 65532, read-only, no capabilities, limits 384Mi and 2 CPUs"
# podman runs no `grpc:` probe (nor the image's HEALTHCHECK under kube play): the probe's
# check, run inside the container by the image's own binary.
status="$(podman exec "$container" /clamp-planner health)" || fail "kube play: health inside: $status"
[ "$status" = SERVING ] || fail "kube play: health inside says $status"
say "kube play: inside it, clamp-planner health: $status"
exercise "$port"
# The Deployment's CLAMP_METRICS_ADDR: the demo's plans (one a step) and the load run's.
"$root/.venv/bin/python" -c 'import sys, urllib.request
sys.stdout.write(urllib.request.urlopen(sys.argv[1], timeout=5).read().decode())' \
  "http://127.0.0.1:$metrics_port/metrics" >"$work/kube-metrics.txt" || fail "kube play: no /metrics on 127.0.0.1:$metrics_port"
plans=$((demo_steps + load_calls))
grep -q "^clamp_requests_total{service=\"clamp.v1.PlannerService\",rpc=\"PlanFollowers\",code=\"OK\"} $plans\$" \
  "$work/kube-metrics.txt" || { grep clamp_requests_total "$work/kube-metrics.txt"; fail "kube play: metrics"; }
say "kube play: /metrics on 127.0.0.1:$metrics_port counts the $plans plans"
stop_cleanly "$container" "kube play: "
podman kube down "$work/kube.yaml" >/dev/null

# --- TLS: podman kube play docker/k8s/tls/deployment.yaml ---------------------------------
# A throwaway CA, the server's certificate (clamp-planner, 127.0.0.1) and a robot's client
# certificate, made here with openssl, in cert-manager's Secret layout (tls.crt, tls.key,
# ca.crt): kube-play.py mounts the directory where the Deployment mounts the Secret.
tls_dir="$work/tls"
rm -rf "$tls_dir"
mkdir -p "$tls_dir"
tls_cert() { # NAME CN EXTENSIONS: NAME.key and NAME.crt, signed by the CA
  openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj "/CN=$2" \
    -keyout "$tls_dir/$1.key" -out "$tls_dir/$1.csr" 2>/dev/null
  printf '%b\n' "$3" >"$tls_dir/$1.ext"
  openssl x509 -req -in "$tls_dir/$1.csr" -CA "$tls_dir/ca.crt" -CAkey "$tls_dir/ca.key" \
    -CAcreateserial -days 2 -extfile "$tls_dir/$1.ext" -out "$tls_dir/$1.crt" 2>/dev/null
}
openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 2 \
  -subj "/CN=clamp-planner smoke CA" -keyout "$tls_dir/ca.key" -out "$tls_dir/ca.crt" 2>/dev/null
server_ext='subjectAltName=DNS:clamp-planner,IP:127.0.0.1\nextendedKeyUsage=serverAuth'
tls_cert tls clamp-planner "$server_ext"
tls_cert robot r1 'extendedKeyUsage=clientAuth'
# The container's user (65532) reads them; the CA's key never leaves this directory's use.
chmod 0755 "$tls_dir"
chmod 0644 "$tls_dir"/*
tls_client=(--tls-ca "$tls_dir/ca.crt" --tls-cert "$tls_dir/robot.crt" --tls-key "$tls_dir/robot.key"
  --tls-server-name clamp-planner)

port="$(free_port)"
metrics_port="$(free_port)"
health_port="$(free_port)"
"$root/.venv/bin/python" docker/k8s/kube-play.py docker/k8s/tls/deployment.yaml "$image" "$port" \
  "$metrics_port" "$health_port" "$tls_dir" >"$work/kube-tls.yaml"
say "podman kube play docker/k8s/tls/deployment.yaml: mutual TLS on 127.0.0.1:$port, plaintext health on $health_port"
podman kube play --replace "$work/kube-tls.yaml" >/dev/null
container="$(podman ps --format '{{.Names}}' | grep -E '^clamp-planner-pod(-[0-9]+)?-clamp-planner$' | head -1)"
[ -n "$container" ] || { podman ps -a; fail "TLS kube play: no planner container"; }
wait_serving "$binary" "$health_port" 150 || { podman logs "$container" 2>&1 | tail -20; fail "TLS: no SERVING on the health port"; }
status="$(podman exec "$container" /clamp-planner health)" || fail "TLS: health inside: $status"
say "TLS: the health port (the probes' and the HEALTHCHECK's, CLAMP_HEALTH_ADDR) says $status"
status="$("$binary" health --addr "https://127.0.0.1:$port" "${tls_client[@]}")" || fail "TLS: mutual TLS health: $status"
say "TLS: clamp-planner health over mutual TLS on $port: $status"
if "$binary" health --addr "127.0.0.1:$port" >/dev/null 2>&1; then fail "TLS: plaintext served on the TLS port"; fi
if "$binary" health --addr "https://127.0.0.1:$port" --tls-ca "$tls_dir/ca.crt" \
  --tls-server-name clamp-planner >/dev/null 2>&1; then fail "TLS: served without a client certificate"; fi
say "TLS: refused a plaintext client and a client without a certificate"
say "TLS: python demo loop over mutual TLS, $demo_steps steps"
"$root/.venv/bin/python" -m clamp_planner.demo --target "127.0.0.1:$port" --steps "$demo_steps" \
  "${tls_client[@]}" | sed 's/^/    /'
"$binary" load --target "https://127.0.0.1:$port" "${tls_client[@]}" --rpc plan-followers \
  --concurrency 4 --requests "$load_calls" --format json >"$work/load-tls.json"
grep -q "\"OK\": $load_calls" "$work/load-tls.json" || { cat "$work/load-tls.json"; fail "TLS: load run had failures"; }
say "TLS: load generator over mutual TLS, $load_calls PlanFollowers calls: all OK"
# Rotation: a new server certificate renamed into place, SIGHUP, and new handshakes use it.
tls_cert tls.new clamp-planner "$server_ext"
chmod 0644 "$tls_dir"/tls.new.*
mv "$tls_dir/tls.new.key" "$tls_dir/tls.key"
mv "$tls_dir/tls.new.crt" "$tls_dir/tls.crt"
podman kill --signal HUP "$container" >/dev/null
for _ in $(seq 1 150); do
  podman logs "$container" 2>&1 | grep -q 'TLS certificate, key and client CA reloaded' && break
  sleep 0.2
done
podman logs "$container" 2>&1 | grep -q 'TLS certificate, key and client CA reloaded' \
  || { podman logs "$container" 2>&1 | tail -20; fail "TLS: no reload after SIGHUP"; }
served_serial="$(openssl s_client -connect "127.0.0.1:$port" -servername clamp-planner -alpn h2 \
  -cert "$tls_dir/robot.crt" -key "$tls_dir/robot.key" </dev/null 2>/dev/null | openssl x509 -noout -serial)"
[ "$served_serial" = "$(openssl x509 -noout -serial -in "$tls_dir/tls.crt")" ] \
  || fail "TLS: after SIGHUP the server still presents the old certificate ($served_serial)"
"$binary" health --addr "https://127.0.0.1:$port" "${tls_client[@]}" >/dev/null || fail "TLS: health after the rotation"
say "TLS: SIGHUP reloaded; new handshakes get the new certificate ($served_serial)"
"$root/.venv/bin/python" -c 'import sys, urllib.request
sys.stdout.write(urllib.request.urlopen(sys.argv[1], timeout=5).read().decode())' \
  "http://127.0.0.1:$metrics_port/metrics" >"$work/kube-tls-metrics.txt" || fail "TLS: no /metrics"
grep -E '^clamp_tls_(handshake_failures|reloads)_total\{.*\} [1-9]' "$work/kube-tls-metrics.txt" | sed 's/^/    /'
for series in 'reason="not_tls"' 'reason="no_client_certificate"' 'result="ok"'; do
  grep -qE "^clamp_tls_[a-z_]+_total\{$series\} [1-9]" "$work/kube-tls-metrics.txt" \
    || fail "TLS: /metrics counts no $series"
done
stop_cleanly "$container" "TLS kube play: "
podman kube down "$work/kube-tls.yaml" >/dev/null

# --- compose ------------------------------------------------------------------------------
# docker/compose.yaml as written (host network, read-only planner, healthcheck, SIGTERM), run
# by podman-compose (PyPI, in the project venv) with the planner image built above. The fleet
# client's image is built from docker/fleet-client.Dockerfile, on a base made here because no
# image can be pulled: a minimal Debian with python3 and pip (debootstrap from Debian's
# packages, imported into podman once), the client and its dependencies installed from a
# wheelhouse downloaded on the host (which reaches PyPI) for that base's Python 3.11.
python_base=localhost/clamp-python-base:bookworm
# Like the official python images, pip may install into the system Python (no PEP 668 lock).
unlock_pip() { rm -f "$1"/usr/lib/python3*/EXTERNALLY-MANAGED; }
debian_image "$python_base" python3,python3-pip,python-is-python3 unlock_pip 'CMD ["python3"]'
wheels="$work/wheels"
rm -rf "$wheels"
say "wheelhouse for the fleet client (cp311, manylinux)"
"$root/.venv/bin/python" -m pip wheel --quiet --no-deps --wheel-dir "$wheels" "$root/clients/python"
"$root/.venv/bin/python" -m pip download --quiet --dest "$wheels" --only-binary=:all: \
  --python-version 3.11 --implementation cp --platform manylinux_2_28_x86_64 \
  --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64 \
  "$wheels"/clamp_planner_client-*.whl "setuptools>=69" wheel
fleet_image=localhost/clamp-fleet-client:0.1.0
say "building $fleet_image on $python_base"
podman build --quiet --format docker --network host -v "$wheels:/wheels:ro" \
  --build-arg PYTHON_IMAGE="$python_base" --build-arg PIP_NO_INDEX=1 \
  --build-arg PIP_FIND_LINKS=/wheels \
  -f docker/fleet-client.Dockerfile -t "$fleet_image" "$root" >/dev/null

export CLAMP_PORT CLAMP_METRICS_PORT CLAMP_FLEET_STEPS=3
CLAMP_PORT="$(free_port)"
CLAMP_METRICS_PORT="$(free_port)"
by_service() { # SERVICE: its compose container
  podman ps -a --filter "label=com.docker.compose.project=clamp-planner" \
    --filter "label=com.docker.compose.service=$1" --format '{{.Names}}' | head -1
}
say "podman-compose up (planner on 127.0.0.1:$CLAMP_PORT, fleet client for $CLAMP_FLEET_STEPS steps)"
# podman 4.3 has no `wait --condition=healthy`, so podman-compose starts the fleet once the
# planner has started (it warns); the client retries UNAVAILABLE with backoff until it is up.
compose up -d --no-build >"$work/compose.log" 2>&1 || { cat "$work/compose.log"; fail "compose up"; }
planner="$(by_service planner)"
fleet="$(by_service fleet)"
[ -n "$planner" ] && [ -n "$fleet" ] || { podman ps -a; fail "compose: containers missing"; }
wait_serving "$binary" "$CLAMP_PORT" 150 || { podman logs "$planner" 2>&1 | tail -20; fail "compose: no SERVING"; }
podman healthcheck run "$planner" >/dev/null || fail "compose: the planner's healthcheck is not healthy"
say "compose: $planner SERVING; its healthcheck: healthy"
code="$(podman wait "$fleet")"
podman logs "$fleet" 2>&1 | sed 's/^/    /'
[ "$code" = 0 ] || fail "compose: the fleet client exited with $code"
podman logs "$fleet" 2>&1 | grep -q '^final leader trace' || fail "compose: the fleet client did not finish"
say "compose: the fleet client finished its loop (exit 0)"
compose stop -t 20 >/dev/null 2>&1
code="$(podman inspect --format '{{.State.ExitCode}}' "$planner")"
[ "$code" = 0 ] || { podman logs "$planner" 2>&1 | tail -20; fail "compose: planner exit code $code"; }
say "compose: planner clean exit (0) after SIGTERM"
compose down -t 0 >/dev/null 2>&1

say "passed"
