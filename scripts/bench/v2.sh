#!/usr/bin/env bash
# pedcast's Open Inference Protocol (KServe V2) infer beside Seldon MLServer (../shared/bench/mlserver: a minimal
# onnxruntime runtime, one process) on the same ONNX file and the same V2 JSON body: the typical scene's tensors
# (../shared/bench/scenes/typical.json: 12 pedestrians, 6 vehicles, 20 samples, seed 42, as pedcast's validation
# makes them; examples/v2_body.rs). Both answer the body once and their `pred` are compared; then wrk, one server
# after the other, in one run; pedcast's native /v1/predict on the same scene is measured too, for context.
# Writes bench/results-v2.md and the wrk outputs beside it.
#
#   scripts/bench/v2.sh                   # make bench-v2 builds first
#   DURATION=10s CONNS=16 THREADS=1 scripts/bench/v2.sh
#
# Needs: target/release/pedcast (make build), wrk, ../shared/bench, and MLServer in .venv-mls (created when
# missing, as ../shared/bench/mlserver/README.md says).
set -euo pipefail
cd "$(dirname "$0")/../.."
source scripts/bench/lib.sh

SHARED="${SHARED:-../shared/bench}"
MODEL=si-pvi-conv
DURATION="${DURATION:-10s}"
CONNS="${CONNS:-16}"
THREADS="${THREADS:-1}"
PORT_RS="${PORT_RS:-18180}"
PORT_MLS=8480   # ../shared/bench/mlserver/settings.json
OUT="${OUT:-bench/results-v2.md}"
MLS_PY=.venv-mls/bin/python

[[ -x target/release/pedcast ]] || { echo "build first: make build" >&2; exit 1; }
command -v wrk >/dev/null || { echo "wrk is missing: apt-get install -y wrk" >&2; exit 1; }
[[ -d "$SHARED/mlserver" ]] || { echo "no $SHARED/mlserver" >&2; exit 1; }
if [[ ! -x .venv-mls/bin/mlserver ]]; then
    python3 -m venv .venv-mls
    .venv-mls/bin/pip install -q mlserver==1.7.1 "onnxruntime==$ORT_VERSION" numpy
fi

LOGDIR="$(mktemp -d)"
BODY="$LOGDIR/typical-v2.json"
# The dev profile: a release example would first build every dev-dependency in release.
cargo build -q --example v2_body
target/debug/examples/v2_body "$SHARED/scenes/typical.json" 24 >"$BODY"

PIDS=()
cleanup() { for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done; }
trap cleanup EXIT

bench_serve target/release/pedcast "$LOGDIR/pedcast.log" "$PORT_RS" 0
PIDS+=("$BENCH_PID")
P="$PWD"
(cd "$SHARED/mlserver" && MODEL="$P/models/$MODEL.onnx" exec "$P/.venv-mls/bin/mlserver" start .) >"$LOGDIR/mlserver.log" 2>&1 &
PIDS+=($!)
for port in "$PORT_RS" "$PORT_MLS"; do
    bench_wait_ready "http://127.0.0.1:$port/v2/models/$MODEL/ready" 120 || { echo "server on $port did not start" >&2; cat "$LOGDIR"/*.log >&2; exit 1; }
done

# Both answer the body with 200, and the same pred.
for port in "$PORT_RS" "$PORT_MLS"; do
    code="$(curl -s -o "$LOGDIR/answer-$port.json" -w '%{http_code}' -H 'content-type: application/json' --data-binary @"$BODY" "http://127.0.0.1:$port/v2/models/$MODEL/infer")"
    [[ "$code" == 200 ]] || { echo "port $port answered $code" >&2; cat "$LOGDIR/answer-$port.json" >&2; exit 1; }
done
AGREE="$("$MLS_PY" - "$LOGDIR/answer-$PORT_RS.json" "$LOGDIR/answer-$PORT_MLS.json" <<'PY'
import json, sys
import numpy as np
a, b = (json.load(open(p))["outputs"][0] for p in sys.argv[1:])
x, y = (np.array(o["data"], np.float32).reshape(o["shape"]) for o in (a, b))
print(f"same shape {list(x.shape)}, max |difference| {float(np.max(np.abs(x - y)))} m, bit-equal: {bool(np.array_equal(x, y))}")
PY
)"

run_wrk() { # name port path body -> "ok_rps p50 p99 non2xx socket_errors"
    local out
    out="$(BODY="$4" V2_PATH="$3" wrk -t"$THREADS" -c"$CONNS" -d"$DURATION" --timeout 60s -s bench/v2-infer.lua --latency "http://127.0.0.1:$2" 2>&1)"
    echo "$out" >"$LOGDIR/wrk-v2-$1.txt"
    bench_wrk_summary "$out"
}

LOAD_BEFORE="$(cut -d' ' -f1-3 /proc/loadavg)"
MLS="$(run_wrk mlserver "$PORT_MLS" "/v2/models/$MODEL/infer" "$BODY")"
V2="$(run_wrk pedcast "$PORT_RS" "/v2/models/$MODEL/infer" "$BODY")"
V1="$(run_wrk pedcast-v1 "$PORT_RS" /v1/predict "$SHARED/scenes/typical.json")"
cleanup
PIDS=()

mkdir -p "$(dirname "$OUT")"
{
    echo "# V2 benchmark: pedcast's Open Inference Protocol beside Seldon MLServer"
    echo
    echo "Written by \`scripts/bench/v2.sh\` (DURATION=$DURATION CONNS=$CONNS THREADS=$THREADS) on $(date -u '+%Y-%m-%d %H:%M UTC'),"
    echo "on $(nproc) cores of $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//'), loadavg before the runs: $LOAD_BEFORE."
    echo "The machine is shared (other engineers' builds and tests run on the same cores), and both servers and wrk"
    echo "share them too: compare the figures of one run, not across runs."
    echo
    echo "Model \`$MODEL\` (the same file for both). Body: the typical scene's tensors as V2 JSON"
    echo "(\`target/debug/examples/v2_body ../shared/bench/scenes/typical.json 24\`: 12 pedestrians, 6 vehicles, 20 samples;"
    echo "$(wc -c <"$BODY") bytes). Both servers' answers to it: $AGREE."
    echo
    echo "\`wrk -t$THREADS -c$CONNS -d$DURATION --timeout 60s -s bench/v2-infer.lua --latency\`, one server after the other:"
    echo
    echo "| server | route | 200s per second | p50 ms | p99 ms | non-2xx | socket errors |"
    echo "|---|---|---|---|---|---|---|"
    read -r a b c d e <<<"$MLS"; echo "| MLServer 1.7.1 (one process, onnxruntime intra-op 1) | \`POST /v2/models/$MODEL/infer\` | $a | $b | $c | $d | $e |"
    read -r a b c d e <<<"$V2"; echo "| pedcast (\`serve\`, defaults: $(nproc) inference slots) | \`POST /v2/models/$MODEL/infer\` | $a | $b | $c | $d | $e |"
    read -r a b c d e <<<"$V1"; echo "| pedcast, native API, for context | \`POST /v1/predict\` (the scene itself, \`$SHARED/scenes/typical.json\`) | $a | $b | $c | $d | $e |"
    echo
    echo "MLServer's README measured 476 requests/s once for its own 51 KB V2 JSON of these tensors; this table is"
    echo "one run of both on the same body. The wrk outputs are beside this file (\`bench/wrk-v2-*.txt\`)."
} >"$OUT"
cp "$LOGDIR"/wrk-v2-*.txt "$(dirname "$OUT")/"
cat "$OUT"
