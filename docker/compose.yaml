# HRMap as a cluster: PostgreSQL and three hrmap-server nodes built from docker/Dockerfile.
#   docker compose -f docker/compose.yaml up -d --build
#   docker compose -f docker/compose.yaml run --rm admin-token     # prints an admin token
#   then: hrmap map create --server http://127.0.0.1:50051 --token <token> --name city
#         the viewer on http://127.0.0.1:8080/ (and :8081, :8082), a reader token to sign in
# Every node takes every request (DESIGN.md, "Cluster"); each advertises its service name.
# Commands are JSON flow lists (valid YAML): tests/deployment.rs starts these very commands as
# plain processes, since no container engine runs where the tests do.
name: hrmap

x-node: &node
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: hrmap-server
  restart: unless-stopped
  environment: &node-env
    # The database URL, password included, reaches the server through its environment
    # (HRMAP_DB), never its command line.
    HRMAP_DB: postgres://hrmap:hrmap@postgres:5432/hrmap
  depends_on:
    postgres:
      condition: service_healthy
  healthcheck:
    test: ["CMD", "hrmap-server", "healthcheck", "--url", "http://127.0.0.1:8080/readyz"]
    interval: 10s
    timeout: 5s
    start_period: 30s
    retries: 3

services:
  postgres:
    image: postgres:15
    restart: unless-stopped
    environment:
      POSTGRES_USER: hrmap
      POSTGRES_PASSWORD: hrmap
      POSTGRES_DB: hrmap
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD", "pg_isready", "-U", "hrmap", "-d", "hrmap"]
      interval: 5s
      timeout: 5s
      retries: 10

  node1:
    <<: *node
    command: ["serve", "--node-id", "node1", "--advertise", "node1:50051", "--grpc", "0.0.0.0:50051", "--http", "0.0.0.0:8080", "--auth", "tokens"]
    ports: ["50051:50051", "8080:8080"]

  node2:
    <<: *node
    command: ["serve", "--node-id", "node2", "--advertise", "node2:50051", "--grpc", "0.0.0.0:50051", "--http", "0.0.0.0:8080", "--auth", "tokens"]
    ports: ["50052:50051", "8081:8080"]

  node3:
    <<: *node
    command: ["serve", "--node-id", "node3", "--advertise", "node3:50051", "--grpc", "0.0.0.0:50051", "--http", "0.0.0.0:8080", "--auth", "tokens"]
    ports: ["50053:50051", "8082:8080"]

  admin-token:
    image: hrmap-server
    profiles: ["tools"]
    environment: *node-env
    depends_on:
      postgres:
        condition: service_healthy
    command: ["token", "create", "--role", "admin"]

volumes:
  pgdata:
