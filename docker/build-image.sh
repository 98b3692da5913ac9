#!/usr/bin/env bash
# `make image`: builds pedcast:latest (IMAGE) from docker/Dockerfile with whichever engine works here
# (docker/engine.sh), after making sure its base image exists (docker/base-images.sh). Needs `make build` first
# (the Makefile target does it). Prints the image's size.
set -euo pipefail

ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"
# shellcheck source=docker/engine.sh
source docker/engine.sh
IMAGE="${IMAGE:-pedcast:latest}"
BASE_IMAGE="${BASE_IMAGE:-debian:bookworm-slim}"
ORT_VERSION="$(cat scripts/ort-version)"
VERSION="$(sed -n 's/^version = "\(.*\)"/\1/p' Cargo.toml | head -n1)"
REVISION="$(git rev-parse HEAD 2>/dev/null || echo unknown)"

for f in target/release/pedcast ".ort/libonnxruntime.so.$ORT_VERSION"; do
    [[ -f "$f" ]] || { echo "$f is missing: run \`make build\` first (or \`make image\`, which does)" >&2; exit 1; }
done
BASE_IMAGE="$BASE_IMAGE" docker/base-images.sh

format=()
[[ "$ENGINE" == podman ]] && format=(--format docker)   # keeps HEALTHCHECK
"$ENGINE" build "${format[@]}" -f docker/Dockerfile -t "$IMAGE" \
    --build-arg "BASE_IMAGE=$BASE_IMAGE" --build-arg "ORT_VERSION=$ORT_VERSION" \
    --build-arg "VERSION=$VERSION" --build-arg "REVISION=$REVISION" .
size="$("$ENGINE" image inspect --format '{{.Size}}' "$IMAGE")"
echo "image $IMAGE built with $ENGINE: $(awk -v s="$size" 'BEGIN {printf "%.1f MB", s / 1e6}') (revision $REVISION)"
