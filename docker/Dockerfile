# syntax=docker/dockerfile:1
# The chs planning service. Build from the repository root:
#   docker build -f docker/Dockerfile -t chs .
# or with compose: docker compose -f docker/docker-compose.yml up
#
# Stage 1 builds with the same commands as the README (scripts/setup.sh fetches the ONNX
# Runtime library from the PyPI wheel; cargo builds the release binary).
FROM rust:1-bookworm AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 python3-pip \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN bash scripts/setup.sh \
 && cargo build --release --locked --bin chs

# Stage 2: the binary, the model and the ONNX Runtime library on a slim base, non-root.
FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/chs --create-home chs
COPY --from=build /src/target/release/chs /usr/local/bin/chs
COPY --from=build /src/.ort/lib/libonnxruntime.so.1.32.0 /usr/local/lib/chs/libonnxruntime.so.1.32.0
COPY --from=build /src/models/epom.onnx /usr/local/share/chs/epom.onnx
ENV ORT_DYLIB_PATH=/usr/local/lib/chs/libonnxruntime.so.1.32.0 \
    CHS_MODEL=/usr/local/share/chs/epom.onnx \
    CHS_BIND=0.0.0.0 \
    CHS_PORT=8080 \
    CHS_DATA_DIR=/var/lib/chs \
    CHS_LOG=info \
    CHS_LOG_JSON=true
USER chs
WORKDIR /var/lib/chs
VOLUME ["/var/lib/chs"]
EXPOSE 8080
HEALTHCHECK --interval=10s --timeout=3s --start-period=5s --retries=3 \
  CMD ["chs", "healthcheck"]
ENTRYPOINT ["chs", "serve"]
