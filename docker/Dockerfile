# hrmap-server image: built with the workspace, run on a slim base as an unprivileged user.
#   docker build -f docker/Dockerfile -t hrmap-server .
#   docker run -v hrmap-data:/data hrmap-server token create --db sqlite:///data/hrmap.db --role admin
#   docker run -p 50051:50051 -p 8080:8080 -v hrmap-data:/data hrmap-server
# The listeners are public inside the container, so the default command serves with
# --auth tokens (protected mode refuses a public listener without --auth). docker/compose.yaml
# runs three cluster nodes on PostgreSQL from this image.
FROM rust:1.95-bookworm AS build
WORKDIR /src
# Dependencies first, in a layer of their own: the manifests, the lock file and the API's
# .proto (proto's build script compiles it) with empty stand-ins for the sources. It is rebuilt
# only when a manifest, Cargo.lock or the API changes.
COPY Cargo.toml Cargo.lock ./
COPY core/Cargo.toml core/
COPY proto/Cargo.toml proto/build.rs proto/
COPY proto/proto proto/proto
COPY server/Cargo.toml server/
COPY client/Cargo.toml client/
COPY cli/Cargo.toml cli/
COPY render/Cargo.toml render/
COPY gis/Cargo.toml gis/
COPY capi/Cargo.toml capi/
COPY ros2/Cargo.toml ros2/
COPY test-support/Cargo.toml test-support/
COPY docker/stub-crates.sh docker/
RUN sh docker/stub-crates.sh \
 && cargo build --release --locked -p hrmap-server -p hrmap-cli --bins
# Then the sources (newer than the stand-ins' build, so every workspace crate rebuilds).
COPY . .
RUN find core proto server client cli render gis capi ros2 test-support build.rs -name '*.rs' -exec touch {} + \
 && cargo build --release --locked -p hrmap-server -p hrmap-cli --bins

FROM debian:bookworm-slim
COPY --from=build /src/target/release/hrmap-server /src/target/release/hrmap /usr/local/bin/
RUN useradd --system --uid 10001 --home-dir /data hrmap && mkdir -p /data && chown hrmap /data
USER hrmap
WORKDIR /data
VOLUME /data
EXPOSE 50051 8080
# Healthy while the server takes uploads (/readyz: not draining, the store committing, the
# disk above its reserve); /healthz needs no credentials either.
HEALTHCHECK --interval=10s --timeout=5s --start-period=30s --retries=3 \
  CMD ["hrmap-server", "healthcheck", "--url", "http://127.0.0.1:8080/readyz"]
ENTRYPOINT ["hrmap-server"]
CMD ["serve", "--db", "sqlite:///data/hrmap.db", "--grpc", "0.0.0.0:50051", "--http", "0.0.0.0:8080", "--auth", "tokens"]
