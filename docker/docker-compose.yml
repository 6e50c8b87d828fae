# The chs planning service with its data volume. From the repository root:
#   CHS_TOKENS=change-me docker compose -f docker/docker-compose.yml up --build
# then http://localhost:8080/openapi.json, with `Authorization: Bearer change-me` on every
# route but /healthz and /readyz. A token is required: compose refuses to start without
# CHS_TOKENS (one or more, comma separated). Where no image registry is reachable, build
# the local base and copy the host's binary instead of building it (docker/README.md):
#   bash scripts/docker-base.sh && cargo build --release --locked --bin chs
#   CHS_TOKENS=change-me CHS_BUILD_TARGET=prebuilt CHS_RUNTIME_IMAGE=chs-base:bookworm \
#     docker compose -f docker/docker-compose.yml up --build
services:
  chs:
    build:
      context: ..
      dockerfile: docker/Dockerfile
      target: ${CHS_BUILD_TARGET:-runtime}
      args:
        RUNTIME_IMAGE: ${CHS_RUNTIME_IMAGE:-debian:bookworm-slim}
        BUILD_IMAGE: ${CHS_BUILD_IMAGE:-rust:1-bookworm}
        CHS_BINARY: ${CHS_BINARY:-target/release/chs}
    image: ${CHS_IMAGE:-chs:latest}
    ports:
      # HOST_PORT or ADDRESS:HOST_PORT (e.g. 127.0.0.1:8080 to stay on this machine).
      - "${CHS_PUBLISH:-8080}:8080"
    environment:
      CHS_PORT: "8080"
      CHS_TOKENS: "${CHS_TOKENS:?set CHS_TOKENS to the bearer token(s) clients must send, comma separated}"
      CHS_LOG: "${CHS_LOG:-info}"
      # Origins whose pages may call the API across origins (none by default).
      CHS_CORS_ORIGINS: "${CHS_CORS_ORIGINS:-}"
      # A simulated demo session that steps forever (and is stored): off unless asked for.
      CHS_DEMO: "${CHS_DEMO:-false}"
      CHS_MAX_SESSIONS: "256"
      CHS_MAX_AGENTS: "2048"
    volumes:
      - chs-data:/var/lib/chs
    restart: unless-stopped
    stop_grace_period: 30s
    healthcheck:
      test: ["CMD", "chs", "healthcheck"]
      interval: 5s
      timeout: 3s
      start_period: 10s
      retries: 3
volumes:
  chs-data:
