# hrmap-server image: build with the workspace, run on a slim base.
#   docker build -f docker/Dockerfile -t hrmap-server .
#   docker run -p 50051:50051 -p 8080:8080 -v hrmap-data:/data hrmap-server
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked -p hrmap-server -p hrmap-cli --bins

FROM debian:bookworm-slim
COPY --from=build /src/target/release/hrmap-server /src/target/release/hrmap /usr/local/bin/
VOLUME /data
EXPOSE 50051 8080
ENTRYPOINT ["hrmap-server", "serve", "--db", "sqlite:///data/hrmap.db", "--grpc", "0.0.0.0:50051", "--http", "0.0.0.0:8080"]
