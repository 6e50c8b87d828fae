# A chs cluster: three nodes sharing one PostgreSQL, HAProxy in front (docs/deploy.md,
# "A cluster"). From the repository root:
#   CHS_TOKENS=change-me CHS_DB_PASSWORD=change-me-too \
#     docker compose -f docker/docker-compose.cluster.yml up --build
# then http://localhost:8080 (the proxy). Each node is also published (8081..8083) and
# advertises that address (CHS_PUBLIC_HOST, default localhost): a request that reaches a
# node not holding its session is redirected (307) there. Where no image registry is
# reachable, build the local base and use the host's binary (docker/README.md):
#   bash scripts/docker-base.sh && cargo build --release --locked --bin chs
#   CHS_BUILD_TARGET=prebuilt CHS_RUNTIME_IMAGE=chs-base:bookworm CHS_TOKENS=... \
#     CHS_DB_PASSWORD=... docker compose -f docker/docker-compose.cluster.yml up --build
# Every service has a healthcheck; a node starts once PostgreSQL is healthy, the proxy
# once the nodes are.
x-chs: &chs
  build:
    context: ..
    dockerfile: docker/Dockerfile
    target: ${CHS_BUILD_TARGET:-runtime}
    args:
      RUNTIME_IMAGE: ${CHS_RUNTIME_IMAGE:-debian:bookworm-slim}
      BUILD_IMAGE: ${CHS_BUILD_IMAGE:-rust:1-bookworm}
      CHS_BINARY: ${CHS_BINARY:-target/release/chs}
  image: ${CHS_IMAGE:-chs:latest}
  restart: unless-stopped
  stop_grace_period: 30s
  depends_on:
    postgres:
      condition: service_healthy
  healthcheck:
    test: ["CMD", "chs", "healthcheck"]
    interval: 5s
    timeout: 3s
    start_period: 10s
    retries: 3

x-chs-env: &chs-env
  CHS_PORT: "8080"
  CHS_STORE: "postgres://chs:${CHS_DB_PASSWORD:?set CHS_DB_PASSWORD to the database password}@postgres:5432/chs"
  CHS_TOKENS: "${CHS_TOKENS:?set CHS_TOKENS to the bearer token(s) clients must send, comma separated}"
  CHS_LOG: "${CHS_LOG:-info}"
  CHS_LEASE_TTL_MS: "${CHS_LEASE_TTL_MS:-3000}"
  CHS_RENEW_MS: "${CHS_RENEW_MS:-1000}"
  CHS_MAX_SESSIONS: "256"
  CHS_MAX_AGENTS: "2048"

services:
  postgres:
    build:
      context: ..
      dockerfile: docker/Dockerfile.cluster
      target: postgres
      args:
        RUNTIME_IMAGE: ${CHS_RUNTIME_IMAGE:-debian:bookworm-slim}
    image: ${CHS_POSTGRES_IMAGE:-chs-postgres:latest}
    environment:
      CHS_DB_PASSWORD: "${CHS_DB_PASSWORD:?set CHS_DB_PASSWORD to the database password}"
    volumes:
      - chs-postgres:/var/lib/chs-postgres
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "pg_isready", "-h", "127.0.0.1", "-U", "chs", "-d", "chs"]
      interval: 2s
      timeout: 3s
      start_period: 20s
      retries: 5

  chs1:
    <<: *chs
    environment:
      <<: *chs-env
      CHS_NODE_ID: chs1
      CHS_ADVERTISE: "http://${CHS_PUBLIC_HOST:-localhost}:8081"
    ports:
      - "8081:8080"
  chs2:
    <<: *chs
    environment:
      <<: *chs-env
      CHS_NODE_ID: chs2
      CHS_ADVERTISE: "http://${CHS_PUBLIC_HOST:-localhost}:8082"
    ports:
      - "8082:8080"
  chs3:
    <<: *chs
    environment:
      <<: *chs-env
      CHS_NODE_ID: chs3
      CHS_ADVERTISE: "http://${CHS_PUBLIC_HOST:-localhost}:8083"
    ports:
      - "8083:8080"

  proxy:
    build:
      context: ..
      dockerfile: docker/Dockerfile.cluster
      target: haproxy
      args:
        RUNTIME_IMAGE: ${CHS_RUNTIME_IMAGE:-debian:bookworm-slim}
    image: ${CHS_PROXY_IMAGE:-chs-haproxy:latest}
    environment:
      CHS_PROXY_BIND: ":8080"
      CHS_NODE1: "chs1:8080"
      CHS_NODE2: "chs2:8080"
      CHS_NODE3: "chs3:8080"
    ports:
      - "${CHS_PUBLISH:-8080}:8080"
    depends_on:
      chs1:
        condition: service_healthy
      chs2:
        condition: service_healthy
      chs3:
        condition: service_healthy
    restart: unless-stopped
    healthcheck:
      test: ["CMD", "bash", "-c", "exec 3<>/dev/tcp/127.0.0.1/8080 && printf 'GET /readyz HTTP/1.0\\r\\n\\r\\n' >&3 && head -1 <&3 | grep -q ' 200 '"]
      interval: 5s
      timeout: 3s
      start_period: 10s
      retries: 3

volumes:
  chs-postgres:
