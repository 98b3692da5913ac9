# The pedcast image: the release binary, ONNX Runtime's shared library and the shipped models on a slim Debian,
# run as a non-root user; it runs with a read-only root filesystem and no capabilities.
#
# It packages what `make build` made (target/release/pedcast, .ort/libonnxruntime.so.*) rather than compiling in
# a builder stage: the crates need Rust ≥ 1.92 and Debian bookworm's newest is rustc-web 1.85, and no rust image
# can be pulled where no registry answers. Build it on a glibc no newer than the base image's (bookworm: 2.36).
#
#   make image                                   # build + this file → pedcast:latest (docker or podman)
#   make build && docker build -f docker/Dockerfile -t pedcast:latest .
#   podman build --format docker …               # podman's default OCI format drops HEALTHCHECK
#
# Base images are arguments, so that they can be pinned by digest (BASE_IMAGE=debian:bookworm-slim@sha256:…);
# docker/base-images.sh makes debian:bookworm-slim locally with debootstrap where no registry answers.
ARG BASE_IMAGE=debian:bookworm-slim

# Stripping here keeps the host's binary its symbols (profiling) and needs no binutils on the host.
FROM ${BASE_IMAGE} AS strip
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends binutils >/dev/null && rm -rf /var/lib/apt/lists/*
ARG ORT_VERSION=1.31.1
COPY target/release/pedcast /out/pedcast
COPY .ort/libonnxruntime.so.${ORT_VERSION} /out/libonnxruntime.so.${ORT_VERSION}
RUN strip --strip-unneeded /out/pedcast && /out/pedcast --version

FROM ${BASE_IMAGE}
ARG ORT_VERSION=1.31.1
ARG VERSION=0.0.0-dev
ARG REVISION=unknown
ARG SOURCE=https://github.com/pedcast/pedcast
LABEL org.opencontainers.image.title="pedcast" \
      org.opencontainers.image.description="Pedestrian trajectory forecasts among vehicles (PVI models), REST :8080 and gRPC :50051" \
      org.opencontainers.image.version="${VERSION}" \
      org.opencontainers.image.revision="${REVISION}" \
      org.opencontainers.image.source="${SOURCE}" \
      org.opencontainers.image.licenses="MIT" \
      org.opencontainers.image.base.name="${BASE_IMAGE}"

RUN useradd --system --uid 10001 --user-group --no-create-home --home-dir /nonexistent --shell /usr/sbin/nologin pedcast
COPY --from=strip /out/pedcast /usr/local/bin/pedcast
COPY --from=strip /out/libonnxruntime.so.${ORT_VERSION} /usr/local/lib/pedcast/libonnxruntime.so.${ORT_VERSION}
COPY models/ /usr/share/pedcast/models/

# Every flag of `pedcast serve` is also PEDCAST_<FLAG> (`docker run pedcast:latest serve --help`).
ENV PEDCAST_MODELS_DIR=/usr/share/pedcast/models \
    PEDCAST_ORT_LIB=/usr/local/lib/pedcast/libonnxruntime.so.${ORT_VERSION} \
    PEDCAST_HTTP_ADDR=0.0.0.0:8080 \
    PEDCAST_GRPC_ADDR=0.0.0.0:50051 \
    PEDCAST_LOG_FORMAT=json

USER 10001:10001
EXPOSE 8080 50051
STOPSIGNAL SIGTERM
# `pedcast probe` asks /readyz on PEDCAST_HTTP_ADDR's port: no curl in the image. With PEDCAST_TLS_CERT set (the
# server's TLS), it asks over TLS and trusts exactly that certificate, so the check needs no name in it to match. A container was ready
# 8.7-9.3 s after `podman run` here (2 cores, all 17 models; make deploy-test's "container ready" line).
HEALTHCHECK --interval=10s --timeout=3s --start-period=30s --retries=3 CMD ["/usr/local/bin/pedcast", "probe"]
ENTRYPOINT ["/usr/local/bin/pedcast"]
CMD ["serve"]
