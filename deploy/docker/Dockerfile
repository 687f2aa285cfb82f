# syntax=docker/dockerfile:1
# diar-server image. Build from the repository root:
#   docker build -f deploy/docker/Dockerfile -t diar-server:0.1.0 .
# Stages: chef (cargo-chef) -> planner (dependency recipe) -> builder (dependencies in their own
# cached layer, then the workspace) -> runtime (Debian slim, non-root, no toolchain).
# For production, pin both base images by digest (`rust:1.95.0-slim-bookworm@sha256:...`).

ARG RUST_VERSION=1.95.0

FROM rust:${RUST_VERSION}-slim-bookworm AS chef
RUN cargo install cargo-chef --locked --version 0.1.78
WORKDIR /src

FROM chef AS planner
COPY . .
RUN cargo chef prepare --recipe-path recipe.json

FROM chef AS builder
COPY --from=planner /src/recipe.json recipe.json
# Rebuilt only when a Cargo.toml or Cargo.lock changes.
RUN cargo chef cook --release --locked -p diar-server -p diar-client --recipe-path recipe.json
COPY . .
# diar-client is only the health probe (and an operator CLI inside the container).
RUN cargo build --release --locked -p diar-server -p diar-client \
 && install -m 0755 target/release/diar-server target/release/diar-client /usr/local/bin/

FROM debian:bookworm-slim AS runtime
RUN useradd --system --uid 10001 --user-group --no-create-home --shell /usr/sbin/nologin diar
COPY --from=builder /usr/local/bin/diar-server /usr/local/bin/diar-client /usr/local/bin/
# The bundled models are baked in (maze2d-umaze is the default). To serve others, mount a model directory over it (read-only):
#   docker run -v /srv/diar-models:/models:ro ...   (one sub-directory per bundle)
COPY --chown=root:root models/ /models/
# Containers must listen beyond loopback (the server's default is 127.0.0.1).
ENV DIAR_ADDR=0.0.0.0:50051 \
    DIAR_METRICS_ADDR=0.0.0.0:9464 \
    DIAR_MODELS=/models \
    DIAR_DEFAULT_MODEL=maze2d-umaze \
    DIAR_LOG_FORMAT=json
USER 10001:10001
EXPOSE 50051 9464
# grpc.health.v1 over the gRPC port: healthy once every bundle is loaded and warmed up,
# unhealthy again from the shutdown signal on.
HEALTHCHECK --interval=10s --timeout=3s --start-period=120s --retries=3 \
  CMD ["/usr/local/bin/diar-client", "--server", "127.0.0.1:50051", "--deadline", "2", "--retries", "0", "health"]
ENTRYPOINT ["/usr/local/bin/diar-server"]
