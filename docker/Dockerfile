# The chs planning service: the binary, the model and the ONNX Runtime library on a slim
# Debian base, non-root, with a healthcheck. Build from the repository root. Two targets
# (docker/README.md):
#   runtime (the default, last stage): builds the binary from source in BUILD_IMAGE;
#     docker build -f docker/Dockerfile -t chs .
#   prebuilt: copies a binary built on the host (where no Rust image can be had);
#     docker build -f docker/Dockerfile --target prebuilt \
#       --build-arg RUNTIME_IMAGE=chs-base:bookworm -t chs .
# The base images are arguments: the usual ones from a registry by default, or the local
# base from scripts/docker-base.sh (debootstrap + docker import) where none is reachable.
# No `# syntax=` line: it would make BuildKit pull a frontend image.
ARG RUNTIME_IMAGE=debian:bookworm-slim
ARG BUILD_IMAGE=rust:1-bookworm

# What both targets share: the user, the paths and the settings.
FROM ${RUNTIME_IMAGE} AS base
RUN useradd --system --uid 10001 --user-group --home-dir /var/lib/chs --no-create-home chs \
 && mkdir -p /var/lib/chs /usr/local/lib/chs /usr/local/share/chs \
 && chown chs:chs /var/lib/chs
ENV ORT_DYLIB_PATH=/usr/local/lib/chs/libonnxruntime.so.1.32.0 \
    CHS_MODEL=/usr/local/share/chs/epom-int8.onnx \
    CHS_BIND=0.0.0.0 \
    CHS_PORT=8080 \
    CHS_DATA_DIR=/var/lib/chs \
    CHS_LOG=info \
    CHS_LOG_JSON=true
USER chs
WORKDIR /var/lib/chs
VOLUME ["/var/lib/chs"]
EXPOSE 8080
HEALTHCHECK --interval=5s --timeout=3s --start-period=10s --retries=3 \
  CMD ["chs", "healthcheck"]
ENTRYPOINT ["chs", "serve"]

# Target `prebuilt`: the host's release binary (`cargo build --release --locked --bin chs`;
# CHS_BINARY may name a stripped copy) and the files scripts/setup.sh fetched. It comes
# before the build stage so that the classic builder, which builds every stage up to its
# target, never needs BUILD_IMAGE.
FROM base AS prebuilt
ARG CHS_BINARY=target/release/chs
COPY ${CHS_BINARY} /usr/local/bin/chs
COPY .ort/lib/libonnxruntime.so.1.32.0 /usr/local/lib/chs/libonnxruntime.so.1.32.0
COPY models/epom-int8.onnx /usr/local/share/chs/epom-int8.onnx

# The source build runs the same commands as the README (scripts/setup.sh fetches the ONNX
# Runtime library from the PyPI wheel; cargo builds the release binary), then drops the
# debug line tables the release profile keeps (64 MB -> 11 MB).
FROM ${BUILD_IMAGE} AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends python3 python3-pip \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN bash scripts/setup.sh \
 && cargo build --release --locked --bin chs \
 && objcopy --strip-debug target/release/chs

# Target `runtime` (the default): the source build's files on the base.
FROM base AS runtime
COPY --from=build /src/target/release/chs /usr/local/bin/chs
COPY --from=build /src/.ort/lib/libonnxruntime.so.1.32.0 /usr/local/lib/chs/libonnxruntime.so.1.32.0
COPY --from=build /src/models/epom-int8.onnx /usr/local/share/chs/epom-int8.onnx
