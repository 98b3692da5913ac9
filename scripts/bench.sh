#!/usr/bin/env bash
# Load test: pedcast against the Python reference server of ../shared/bench (FastAPI + onnxruntime, 2 workers),
# same model, same scenes, same wrk settings, in one run; then the criterion bench of the in-process path
# against raw ONNX Runtime. Writes bench/results.md.
#
#   scripts/bench.sh                      # MODEL defaults to si-pvi-conv when shipped, else linear
#   MODEL=linear DURATION=10s CONNS=32 scripts/bench.sh
#
# Needs: target/release/pedcast (make build), wrk (Debian package wrk), ../shared/bench, and a Python with the
# reference server's requirements (REF_PY, default /tmp/refenv/bin/python; created when missing).
set -euo pipefail
cd "$(dirname "$0")/.."

SHARED="${SHARED:-../shared/bench}"
MODEL="${MODEL:-$( [[ -f models/si-pvi-conv.onnx ]] && echo si-pvi-conv || echo linear )}"
DURATION="${DURATION:-10s}"
CONNS="${CONNS:-32}"
THREADS="${THREADS:-2}"
PORT_RS="${PORT_RS:-18080}"
PORT_PY="${PORT_PY:-18090}"
REF_PY="${REF_PY:-/tmp/refenv/bin/python}"
OUT="${OUT:-bench/results.md}"

[[ -x target/release/pedcast ]] || { echo "build first: make build" >&2; exit 1; }
command -v wrk >/dev/null || { echo "wrk is missing: apt-get install -y wrk" >&2; exit 1; }
[[ -d "$SHARED" ]] || { echo "no $SHARED (the reference server and scenes)" >&2; exit 1; }
if [[ ! -x "$REF_PY" ]]; then
    python3 -m venv "$(dirname "$(dirname "$REF_PY")")"
    "$REF_PY" -m pip install -q -r "$SHARED/requirements.txt"
fi

LOGDIR="$(mktemp -d)"
PIDS=()
cleanup() { for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done; }
trap cleanup EXIT

target/release/pedcast serve --http-addr "127.0.0.1:$PORT_RS" --grpc-addr 127.0.0.1:0 --default-model "$MODEL" >"$LOGDIR/pedcast.log" 2>&1 &
PIDS+=($!)
MODEL="models/$MODEL.onnx" "$(dirname "$REF_PY")/uvicorn" reference_server:app --app-dir "$SHARED" \
    --host 127.0.0.1 --port "$PORT_PY" --workers 2 >"$LOGDIR/reference.log" 2>&1 &
PIDS+=($!)
for port in "$PORT_RS" "$PORT_PY"; do
    for _ in $(seq 1 200); do
        curl -sf "http://127.0.0.1:$port/readyz" >/dev/null && break
        sleep 0.1
    done
    curl -sf "http://127.0.0.1:$port/readyz" >/dev/null || { echo "server on $port did not start" >&2; cat "$LOGDIR"/*.log >&2; exit 1; }
done

# wrk's latency figures in ms, whatever unit it printed.
to_ms() { awk '{ v=$1; if (v ~ /us$/) { sub(/us$/,"",v); v=v/1000 } else if (v ~ /ms$/) { sub(/ms$/,"",v) } else if (v ~ /s$/) { sub(/s$/,"",v); v=v*1000 } printf "%.2f", v }'; }

run_wrk() { # name url scene -> "ok_rps p50 p99 non2xx socket_errors"
    local out
    # A long timeout, so that slow answers are measured rather than dropped as socket errors.
    out="$(BODY="$3" wrk -t"$THREADS" -c"$CONNS" -d"$DURATION" --timeout 60s -s "$SHARED/post.lua" --latency "$2" 2>&1)"
    echo "$out" > "$LOGDIR/wrk-$1.txt"
    local total secs p50 p99 bad errs ok
    total="$(echo "$out" | awk '/requests in/ {print $1}')"
    secs="$(echo "$out" | awk '/requests in/ {v=$4; sub(/s,$/,"",v); print v}')"
    p50="$(echo "$out" | awk '$1=="50%" {print $2}' | to_ms)"
    p99="$(echo "$out" | awk '$1=="99%" {print $2}' | to_ms)"
    bad="$(echo "$out" | awk '/Non-2xx/ {print $NF}')"
    errs="$(echo "$out" | awk '/Socket errors/ {gsub(/,/,""); print $4+$6+$8+$10}')"
    ok="$(python3 -c "print('%.1f' % (($total - ${bad:-0}) / $secs))")"
    echo "$ok $p50 $p99 ${bad:-0} ${errs:-0}"
}

# Both must answer the scene with 200 before they are timed.
for scene in typical crowded; do
    for port in "$PORT_RS" "$PORT_PY"; do
        code="$(curl -s -o /dev/null -w '%{http_code}' -H 'content-type: application/json' --data-binary @"$SHARED/scenes/$scene.json" "http://127.0.0.1:$port/v1/predict")"
        [[ "$code" == 200 ]] || { echo "port $port answered $code for $scene" >&2; exit 1; }
    done
done

declare -A R
for scene in typical crowded; do
    R[$scene,python]="$(run_wrk "python-$scene" "http://127.0.0.1:$PORT_PY" "$SHARED/scenes/$scene.json")"
    R[$scene,pedcast]="$(run_wrk "pedcast-$scene" "http://127.0.0.1:$PORT_RS" "$SHARED/scenes/$scene.json")"
done
cleanup
PIDS=()

# In-process path vs raw ONNX Runtime (criterion), same model, examples/ scenes of the same sizes.
PEDCAST_BENCH_MODELS="$MODEL" cargo bench --bench predict -- --noplot >"$LOGDIR/criterion.txt" 2>&1
est() { python3 -c "import json,sys; print('%.1f' % (json.load(open(sys.argv[1]))['mean']['point_estimate']/1000))" "target/criterion/$1/$2/$MODEL/new/estimates.json"; }

mkdir -p "$(dirname "$OUT")"
{
    echo "# Benchmark results"
    echo
    echo "Written by \`scripts/bench.sh\` (MODEL=$MODEL DURATION=$DURATION CONNS=$CONNS THREADS=$THREADS) on $(date -u '+%Y-%m-%d %H:%M UTC'),"
    echo "on $(nproc) cores of $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//'), loadavg before the run: $(cut -d' ' -f1-3 /proc/loadavg)."
    echo "Server, reference server and wrk share these cores (and whatever else runs on the machine): compare the"
    echo "ratios of one run, not absolute numbers across runs."
    echo
    echo "## Load test: pedcast vs the Python reference server, model \`$MODEL\`"
    echo
    echo "\`wrk -t$THREADS -c$CONNS -d$DURATION -s ../shared/bench/post.lua --latency\` with \`BODY=../shared/bench/scenes/<scene>.json\`"
    echo "(typical: 12 pedestrians, 6 vehicles; crowded: 150, 40; 20 samples, seed 42). pedcast: \`target/release/pedcast serve"
    echo "--default-model $MODEL\` (pool = cores). Reference: \`uvicorn reference_server:app --workers 2\` (one onnxruntime"
    echo "session per worker, intra-op threads 1)."
    echo
    echo "| scene | server | 200s per second | p50 ms | p99 ms | non-2xx | socket errors | throughput ratio |"
    echo "|---|---|---|---|---|---|---|---|"
    for scene in typical crowded; do
        read -r prps pp50 pp99 pbad perr <<<"${R[$scene,python]}"
        read -r rrps rp50 rp99 rbad rerr <<<"${R[$scene,pedcast]}"
        ratio="$(python3 -c "print('%.1fx' % ($rrps / $prps) if $prps > 0 else 'n/a')")"
        echo "| $scene | python reference | $prps | $pp50 | $pp99 | $pbad | $perr | 1x |"
        echo "| $scene | pedcast | $rrps | $rp50 | $rp99 | $rbad | $rerr | $ratio |"
    done
    echo
    echo "Latencies are of all answers, 503s included (pedcast answers 503 overloaded when a request would wait more than"
    echo "\`--queue-timeout-ms\` for an inference slot); the ratio compares 200 answers per second."
    echo
    echo "## In-process path vs raw ONNX Runtime (criterion, one thread)"
    echo
    echo "\`PEDCAST_BENCH_MODELS=$MODEL cargo bench --bench predict\`: \`raw_ort\` is \`Engine::run\` on prepared tensors;"
    echo "\`in_process\` is JSON bytes → parse → validate → noise → run → forecast → JSON bytes. Scenes: \`examples/typical.json\`"
    echo "(12, 6) and \`examples/crowded.json\` (150, 40), 20 samples. Mean time per scene."
    echo
    echo "| scene | raw ORT µs | in-process µs | overhead |"
    echo "|---|---|---|---|"
    for scene in typical crowded; do
        raw="$(est "$scene" raw_ort)"
        full="$(est "$scene" in_process)"
        echo "| $scene | $raw | $full | $(python3 -c "print('%+.0f%%' % (100 * ($full / $raw - 1)))") |"
    done
} >"$OUT"
cp "$LOGDIR"/wrk-*.txt "$LOGDIR/criterion.txt" "$(dirname "$OUT")/" 2>/dev/null || true
cat "$OUT"
