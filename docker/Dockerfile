# clamp-planner server image: one statically linked binary on `scratch`, run as non-root.
#
# The build context is a directory holding only the static binary `clamp-planner`, built on the
# host (no base image needs to be pulled):
#   RUSTFLAGS='-C target-feature=+crt-static' \
#     cargo build --release --locked --target x86_64-unknown-linux-gnu --no-default-features
#   mkdir -p target/image && cp target/x86_64-unknown-linux-gnu/release/clamp-planner target/image/
#   podman build --format docker -f docker/Dockerfile -t clamp-planner target/image
# (docker/smoke-test.sh does this with the test build, which has the simulator too.) To build
# from source with a plain `docker build` elsewhere, use docker/Dockerfile.build; see
# docs/deployment.md.
FROM scratch

# VERSION: Cargo.toml's; REVISION: the commit built (`git rev-parse HEAD`). The repository's
# address is the publisher's: add it at build time with
# `--label org.opencontainers.image.source=URL`.
ARG VERSION=0.1.0
ARG REVISION=unknown
LABEL org.opencontainers.image.title="clamp-planner" \
      org.opencontainers.image.description="Stateless gRPC planning service: connectivity prediction and CLAMP-LF follower planning" \
      org.opencontainers.image.version="${VERSION}" \
      org.opencontainers.image.revision="${REVISION}" \
      org.opencontainers.image.licenses="MIT OR Apache-2.0"

COPY clamp-planner /clamp-planner

# Listen on every interface inside the container; the health check talks to the same port.
# Override both together (e.g. CLAMP_LISTEN=127.0.0.1:PORT with host networking). With TLS
# (CLAMP_TLS_CERT) the check speaks plaintext: set CLAMP_HEALTH_LISTEN=0.0.0.0:50052 and
# CLAMP_HEALTH_ADDR=127.0.0.1:50052 (docker/k8s/tls/deployment.yaml does).
ENV CLAMP_LISTEN=0.0.0.0:50051 \
    CLAMP_HEALTH_ADDR=127.0.0.1:50051 \
    CLAMP_LOG_FORMAT=json

EXPOSE 50051
# distroless's "nonroot" user: no passwd file is needed in scratch.
USER 65532:65532
# The server drains in-flight requests on SIGTERM (CLAMP_DRAIN_GRACE, 10 s by default).
STOPSIGNAL SIGTERM
HEALTHCHECK --interval=10s --timeout=4s --start-period=5s --retries=3 \
    CMD ["/clamp-planner", "health"]

ENTRYPOINT ["/clamp-planner"]
CMD ["serve"]
