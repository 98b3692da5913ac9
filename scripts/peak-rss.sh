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
source scripts/bench/lib.sh
dir=$1 model=${2:-si-pvi-conv}
port="$(bench_free_port)"
log="$(mktemp)"
bench_serve target/release/pedcast "$log" "$port" 0 --models-dir "$dir" --default-model "$model"
pid=$BENCH_PID
trap 'kill $pid 2>/dev/null; rm -f "$log"' EXIT
bench_wait_ready "http://127.0.0.1:$port/readyz" 30 || { echo "pedcast did not get ready:" >&2; cat "$log" >&2; exit 1; }
out="$(BODY=../shared/bench/scenes/crowded.json wrk -t2 -c"${CONNS:-32}" -d10s --timeout 60s -s ../shared/bench/post.lua \
    "http://127.0.0.1:$port")"
echo "$dir: $(bench_wrk_rate "$out") answers/s, peak RSS $(bench_mem_mb "$pid" VmHWM) MB, RSS after $(bench_mem_mb "$pid" VmRSS) MB"
