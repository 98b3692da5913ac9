#!/usr/bin/env bash
# Peak RSS of a server under crowded load, for a models folder (models/MODELS.md, "E: the pairwise MLPs in blocks").
#
#   [CONNS=32] scripts/peak-rss.sh MODELS_DIR [MODEL]      (default model si-pvi-conv)
#
# Starts target/release/pedcast on free loopback ports with MODELS_DIR, runs `wrk -t2 -c$CONNS -d10s` (CONNS at
# least 2) with ../shared/bench/scenes/crowded.json against it, and prints answers per second, the server's VmHWM
# (peak RSS) and its RSS right after. Run it a few times, alternating what is compared: one run varies by ±20%.
set -euo pipefail
cd "$(dirname "$0")/.."
dir=$1 model=${2:-si-pvi-conv}
port="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')"
log="$(mktemp)"
ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$PWD/.ort/libonnxruntime.so.1.31.1}" target/release/pedcast serve \
    --http-addr "127.0.0.1:$port" --grpc-addr 127.0.0.1:0 --models-dir "$dir" --default-model "$model" >"$log" 2>&1 &
pid=$!
trap 'kill $pid 2>/dev/null; rm -f "$log"' EXIT
for _ in $(seq 1 300); do curl -sf "http://127.0.0.1:$port/readyz" >/dev/null && break; sleep 0.1; done
rate="$(BODY=../shared/bench/scenes/crowded.json wrk -t2 -c"${CONNS:-32}" -d10s --timeout 60s -s ../shared/bench/post.lua \
    "http://127.0.0.1:$port" | awk '/Requests\/sec/ {print $2}')"
mb() { awk -v k="$1:" '$1 == k { printf "%.0f", $2 / 1024 }' "/proc/$pid/status"; }
echo "$dir: $rate answers/s, peak RSS $(mb VmHWM) MB, RSS after $(mb VmRSS) MB"
