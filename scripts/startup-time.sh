#!/usr/bin/env bash
# Seconds from launching `pedcast serve` on the shipped models until it logs that it listens on HTTP (so, once
# every model is loaded), then stops it; extra arguments go to `pedcast serve` (e.g. --pool-size 1).
#   scripts/startup-time.sh [--bin target/release/pedcast] [serve flags...]
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release/pedcast
if [[ "${1:-}" == "--bin" ]]; then bin=$2; shift 2; fi
start=$(date +%s%N)
"$bin" serve --http-addr 127.0.0.1:0 --grpc-addr 127.0.0.1:0 "$@" 2>&1 | while read -r line; do
    if [[ "$line" == *"listening on http"* ]]; then
        ms=$((($(date +%s%N) - start) / 1000000))
        printf '%d.%03d\n' $((ms / 1000)) $((ms % 1000))
        pkill -TERM -f "^$bin serve --http-addr 127.0.0.1:0 --grpc-addr 127.0.0.1:0" || true
    fi
done
