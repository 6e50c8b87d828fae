# The chs planning service with its data volume.
#   docker compose -f docker/docker-compose.yml up --build
# then open http://localhost:8080/ (the viewer) or http://localhost:8080/openapi.json.
services:
  chs:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: chs:latest
    ports:
      - "8080:8080"
    environment:
      CHS_PORT: "8080"
      CHS_LOG: "info"
      CHS_DEMO: "true"
      CHS_MAX_SESSIONS: "256"
      CHS_MAX_AGENTS: "2048"
      # Set to enable bearer authentication (comma separated):
      # CHS_TOKENS: "change-me"
    volumes:
      - chs-data:/var/lib/chs
    restart: unless-stopped
    stop_grace_period: 30s
    healthcheck:
      test: ["CMD", "chs", "healthcheck"]
      interval: 10s
      timeout: 3s
      start_period: 5s
      retries: 3
volumes:
  chs-data:
