# hrmap-server image: build with the workspace, run on a slim base as an unprivileged user.
#   docker build -f docker/Dockerfile -t hrmap-server .
#   docker run -v hrmap-data:/data hrmap-server token create --db sqlite:///data/hrmap.db --role admin
#   docker run -p 50051:50051 -p 8080:8080 -v hrmap-data:/data hrmap-server
# The listeners are public inside the container, so the default command serves with
# --auth tokens (protected mode refuses a public listener without --auth).
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p hrmap-server -p hrmap-cli --bins

FROM debian:bookworm-slim
COPY --from=build /src/target/release/hrmap-server /src/target/release/hrmap /usr/local/bin/
RUN useradd --system --uid 10001 --home-dir /data hrmap && mkdir -p /data && chown hrmap /data
USER hrmap
VOLUME /data
EXPOSE 50051 8080
ENTRYPOINT ["hrmap-server"]
CMD ["serve", "--db", "sqlite:///data/hrmap.db", "--grpc", "0.0.0.0:50051", "--http", "0.0.0.0:8080", "--auth", "tokens"]
