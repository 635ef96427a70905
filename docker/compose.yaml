# One planner next to a fleet manager, here the Python client's simulated CLAMP-LF loop.
#   docker compose -f docker/compose.yaml up --build
# CLAMP_PORT (50051), CLAMP_METRICS_PORT (9464), CLAMP_FLEET_STEPS (50), and for the planner's
# build CLAMP_RUST_IMAGE (rust:1.88-bookworm), CLAMP_BUILD_PROFILE (release) and
# CLAMP_REVISION (the commit, for the image's label) may be set in the environment;
# docker/smoke-test.sh runs this file with podman-compose on free ports, and
# docker/source-build-test.sh builds its planner.
# Both use the host's network (the planner listens on 127.0.0.1 only), so no bridge network
# is created; on a machine where bridges are fine, drop `network_mode` and point the client
# at `planner:50051` instead.
name: clamp-planner

services:
  planner:
    build:
      context: ..
      dockerfile: docker/Dockerfile.build
      args:
        RUST_IMAGE: ${CLAMP_RUST_IMAGE:-rust:1.88-bookworm}
        PROFILE: ${CLAMP_BUILD_PROFILE:-release}
        REVISION: ${CLAMP_REVISION:-unknown}
    image: localhost/clamp-planner:0.1.0
    network_mode: host
    environment:
      CLAMP_LISTEN: 127.0.0.1:${CLAMP_PORT:-50051}
      CLAMP_HEALTH_ADDR: 127.0.0.1:${CLAMP_PORT:-50051}
      # Not 9090: on the host's network that is a Prometheus server's own port.
      CLAMP_METRICS_ADDR: 127.0.0.1:${CLAMP_METRICS_PORT:-9464}
    read_only: true
    cap_drop: [ALL]
    security_opt: ["no-new-privileges:true"]
    stop_signal: SIGTERM
    # Longer than the server's drain grace (CLAMP_DRAIN_GRACE, 10 s).
    stop_grace_period: 20s
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "/clamp-planner", "health"]
      interval: 5s
      timeout: 3s
      start_period: 5s
      retries: 3

  fleet:
    build:
      context: ..
      dockerfile: docker/fleet-client.Dockerfile
    image: localhost/clamp-fleet-client:0.1.0
    network_mode: host
    command: ["--target", "127.0.0.1:${CLAMP_PORT:-50051}", "--steps", "${CLAMP_FLEET_STEPS:-50}"]
    depends_on:
      planner:
        condition: service_healthy
