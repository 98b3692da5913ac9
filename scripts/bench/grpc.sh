#!/usr/bin/env bash
# Load test of the gRPC API beside REST, on one pedcast process, same model, same scenes, in one run:
#   REST  wrk -t$THREADS -c$CONNS on POST /v1/predict (the settings of scripts/bench/results.sh)
#   gRPC  examples/grpc_load.rs with $CONNS clients, each on its own connection: unary Predict, and one
#         PredictStream per client (depth 1: send, wait for the answer, send the next)
# for ../shared/bench/scenes/{typical,crowded}.json. Writes bench/results-grpc.md (and the raw outputs beside it).
#
#   scripts/bench/grpc.sh                      # MODEL defaults to si-pvi-conv when shipped, else linear
#   MODEL=linear DURATION=10 CONNS=32 scripts/bench/grpc.sh
#
# Needs: target/release/pedcast and target/release/examples/grpc_load
# (cargo build --release --bin pedcast --example grpc_load), wrk (Debian package wrk), ../shared/bench.
set -euo pipefail
cd "$(dirname "$0")/../.."
source scripts/bench/lib.sh

SHARED="${SHARED:-../shared/bench}"
MODEL="${MODEL:-$( [[ -f models/si-pvi-conv.onnx ]] && echo si-pvi-conv || echo linear )}"
DURATION="${DURATION:-10}"
CONNS="${CONNS:-32}"
THREADS="${THREADS:-2}"
PORT_HTTP="${PORT_HTTP:-18180}"
PORT_GRPC="${PORT_GRPC:-18151}"
OUT="${OUT:-bench/results-grpc.md}"
LOAD=target/release/examples/grpc_load
LOADAVG="$(cut -d" " -f1-3 /proc/loadavg)"

[[ -x target/release/pedcast && -x $LOAD ]] || { echo "build first: cargo build --release --bin pedcast --example grpc_load" >&2; exit 1; }
command -v wrk >/dev/null || { echo "wrk is missing: apt-get install -y wrk" >&2; exit 1; }
[[ -d "$SHARED/scenes" ]] || { echo "no $SHARED/scenes" >&2; exit 1; }

LOGDIR="$(mktemp -d)"
bench_serve target/release/pedcast "$LOGDIR/pedcast.log" "$PORT_HTTP" "$PORT_GRPC" --default-model "$MODEL"
PID=$BENCH_PID
trap 'kill $PID 2>/dev/null || true' EXIT
bench_wait_ready "http://127.0.0.1:$PORT_HTTP/readyz" 30 || { echo "pedcast did not start" >&2; cat "$LOGDIR/pedcast.log" >&2; exit 1; }

field() { python3 -c "import json,sys; print(json.loads(sys.argv[1])[sys.argv[2]])" "$1" "$2"; }

rows=()
for scene in typical crowded; do
    body="$SHARED/scenes/$scene.json"
    out="$(BODY="$body" wrk -t"$THREADS" -c"$CONNS" -d"${DURATION}s" -s "$SHARED/post.lua" --latency "http://127.0.0.1:$PORT_HTTP" 2>&1)"
    echo "$out" >"$LOGDIR/wrk-grpc-run-$scene.txt"
    rps="$(bench_wrk_rate "$out" %.1f)"
    p50="$(bench_wrk_latency_ms "$out" 50)"
    p90="$(bench_wrk_latency_ms "$out" 90)"
    p99="$(bench_wrk_latency_ms "$out" 99)"
    bad="$(bench_wrk_non2xx "$out")"
    rows+=("| $scene | REST (wrk) | $rps | $p50 | $p90 | $p99 | $bad |")
    for mode in unary stream; do
        j="$($LOAD --addr "http://127.0.0.1:$PORT_GRPC" --scene "$body" --mode "$mode" --concurrency "$CONNS" --duration "$DURATION" --json)"
        echo "$j" >"$LOGDIR/grpc_load-$mode-$scene.json"
        rows+=("| $scene | gRPC $mode | $(field "$j" requests_per_s) | $(field "$j" p50_ms) | $(field "$j" p90_ms) | $(field "$j" p99_ms) | $(field "$j" errors) |")
    done
done
# The fleet simulation example: one PredictStream, N typical-size scenes per tick (when .venv-examples exists).
FLEET=""
if [[ -x .venv-examples/bin/python ]]; then
    FLEET_ARGS=(--scenes 16 --ticks 100 --pedestrians 12 --vehicles 6)
    FLEET="$(.venv-examples/bin/python examples/fleet_sim.py --target "127.0.0.1:$PORT_GRPC" "${FLEET_ARGS[@]}" --json)"
    echo "$FLEET" >"$LOGDIR/fleet_sim.json"
fi
kill $PID; wait $PID 2>/dev/null || true

mkdir -p "$(dirname "$OUT")"
{
    echo "# gRPC beside REST: load test results"
    echo
    echo "Written by \`scripts/bench/grpc.sh\` (MODEL=$MODEL DURATION=$DURATION CONNS=$CONNS THREADS=$THREADS) on $(date -u '+%Y-%m-%d %H:%M UTC'),"
    echo "on $(nproc) cores of $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//'), loadavg before the run: $LOADAVG."
    echo "One \`target/release/pedcast serve --default-model $MODEL\` (pool = cores) serves both transports; the load"
    echo "generators share its cores (and whatever else runs on the machine): compare rows of one run, not runs."
    echo
    echo "- REST: \`BODY=../shared/bench/scenes/<scene>.json wrk -t$THREADS -c$CONNS -d${DURATION}s -s ../shared/bench/post.lua --latency\`"
    echo "- gRPC: \`target/release/examples/grpc_load --scene ../shared/bench/scenes/<scene>.json --mode unary|stream"
    echo "  --concurrency $CONNS --duration $DURATION\` ($CONNS clients, one HTTP/2 connection each; stream: one \`PredictStream\`"
    echo "  per client, one request outstanding; 1 s warm-up not counted)"
    echo
    echo "Scenes: typical = 12 pedestrians, 6 vehicles; crowded = 150, 40; 20 samples, seed 42."
    echo
    echo "| scene | transport | requests/s | p50 ms | p90 ms | p99 ms | errors |"
    echo "|---|---|---|---|---|---|---|"
    printf '%s\n' "${rows[@]}"
    if [[ -n "$FLEET" ]]; then
        echo
        echo "## Fleet simulation"
        echo
        echo "\`.venv-examples/bin/python examples/fleet_sim.py ${FLEET_ARGS[*]}\` on the same server: one \`PredictStream\`,"
        echo "16 scenes of 12 pedestrians and 6 vehicles advanced per tick, a tick ends when all 16 forecasts are back."
        echo
        echo "| ticks/s | scenes/s | scene p50 ms | scene p99 ms | tick p50 ms | tick p99 ms | errors |"
        echo "|---|---|---|---|---|---|---|"
        echo "| $(field "$FLEET" ticks_per_s) | $(field "$FLEET" scenes_per_s) | $(field "$FLEET" scene_ms_p50) | $(field "$FLEET" scene_ms_p99) | $(field "$FLEET" tick_ms_p50) | $(field "$FLEET" tick_ms_p99) | $(field "$FLEET" errors) |"
    fi
} >"$OUT"
cp "$LOGDIR"/wrk-grpc-run-*.txt "$LOGDIR"/grpc_load-*.json "$LOGDIR"/fleet_sim.json "$(dirname "$OUT")/" 2>/dev/null || true
cat "$OUT"
