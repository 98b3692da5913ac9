#!/usr/bin/env bash
# What an answer costs in bytes and server CPU, by what it carries (issue 26), side by side in one run: one
# `pedcast serve` (release build, MODEL, batching off) answering the typical scene of ../shared/bench as
#   samples as JSON; samples as protobuf over REST; `output: {modes: 6, samples: false}` as JSON; gRPC (samples);
#   samples with `output: {conflicts: {}}` against 1 and against 6 plans as JSON (issue 27; the scene's 6 observed
#   vehicles at constant velocity besides); and the 1-plan request with 3 `alternatives` of that vehicle (issue 43:
#   4 scenes a request, the request's and one per path);
# each under wrk (gRPC: examples/grpc_load, unary) with CONNS connections for DURATION, ROUNDS times in turn; and
# the raw ONNX Runtime run of the same scene at B = 1 (criterion, `raw_ort`). Server CPU per answer: its utime +
# stime over the run (/proc/PID/stat) / the answers. Writes OUT.
#
#   scripts/bench/answers.sh            # (MODEL=si-pvi-conv DURATION=10s CONNS=8 ROUNDS=2 OUT=bench/answers.md)
set -euo pipefail
cd "$(dirname "$0")/../.."
source scripts/bench/lib.sh

SHARED="${SHARED:-../shared/bench}"
MODEL="${MODEL:-si-pvi-conv}"
DURATION="${DURATION:-10s}"
CONNS="${CONNS:-8}"
ROUNDS="${ROUNDS:-2}"
OUT="${OUT:-bench/answers.md}"
[[ -x target/release/pedcast && -x target/release/examples/grpc_load ]] || { echo "build first: cargo build --release --example grpc_load" >&2; exit 1; }
[[ -x .venv-examples/bin/python ]] || { echo "make venv-examples first (grpcio-tools, for the protobuf body)" >&2; exit 1; }
[[ -d "$SHARED" ]] || { echo "no $SHARED (the benchmark scenes)" >&2; exit 1; }
TICK="$(getconf CLK_TCK)"
LOADAVG="$(cut -d' ' -f1-3 /proc/loadavg)"
WORK="$(mktemp -d)"
trap 'kill "${PID:-}" 2>/dev/null || true; rm -rf "$WORK"' EXIT

# The bodies: the scene with the model named, as JSON, as JSON asking for modes only, and as a PredictRequest.
python3 - "$SHARED/scenes/typical.json" "$MODEL" "$WORK" <<'PY'
import json, sys
scene, model, work = json.load(open(sys.argv[1])), sys.argv[2], sys.argv[3]
scene["model"] = model
json.dump(scene, open(f"{work}/samples.json", "w"))
json.dump({**scene, "output": {"modes": 6, "samples": False}}, open(f"{work}/modes.json", "w"))
# plans crossing the scene at 2.5 m per step, each from another side, under ids no agent has
def plan(i):
    return {"id": f"plan-{i}", "path": [[-15.0 + 2.5 * k, -6.0 + 2.5 * i] for k in range(1, 13)]}
for n in (1, 6):
    json.dump({**scene, "plans": [plan(i) for i in range(n)], "output": {"conflicts": {}}}, open(f"{work}/conflicts{n}.json", "w"))
# go, slow, stop: the planned vehicle's three paths
paths = [[[-15.0 + v * k, -6.0] for k in range(1, 13)] for v in (2.5, 1.25, 0.0)]
alternatives = {"vehicle": "plan-0", "paths": paths}
json.dump({**scene, "plans": [plan(0)], "alternatives": alternatives, "output": {"conflicts": {}}}, open(f"{work}/alternatives3.json", "w"))
PY
.venv-examples/bin/python - "$WORK" <<'PY'
import importlib.util, json, sys
work = sys.argv[1]
spec = importlib.util.spec_from_file_location("fleet_sim", "examples/fleet_sim.py")
fleet = importlib.util.module_from_spec(spec); spec.loader.exec_module(fleet)
pb, _ = fleet.load_stubs("proto")
from google.protobuf import json_format
scene = json.load(open(f"{work}/samples.json"))
frames = [{"t": f["t"], "agents": [{**a, "id": str(a["id"]), "type": "AGENT_TYPE_" + a["type"].upper()} for a in f["agents"]]} for f in scene["frames"]]
msg = {"model": scene["model"], "frames": frames}
for key in ("num_samples", "seed"):
    if key in scene:
        msg[key] = scene[key]
open(f"{work}/samples.pb", "wb").write(json_format.ParseDict(msg, pb.PredictRequest()).SerializeToString())
PY

HTTP="$(bench_free_port)"; GRPC="$(bench_free_port)"
target/release/pedcast serve --http-addr "127.0.0.1:$HTTP" --grpc-addr "127.0.0.1:$GRPC" --models-dir models --default-model "$MODEL" \
    --ort-lib ".ort/libonnxruntime.so.$(cat scripts/ort-version)" >"$WORK/server.log" 2>&1 &
PID=$!
bench_wait_ready "http://127.0.0.1:$HTTP/readyz" 60 || { echo "pedcast did not get ready" >&2; exit 1; }

bytes() { # body content-type accept -> answer bytes
    curl -s -o /dev/null -w '%{size_download}' -H "content-type: $2" ${3:+-H "accept: $3"} --data-binary @"$1" "http://127.0.0.1:$HTTP/v1/predict"
}
declare -A BODY CT ACC SIZE
BODY[json]="$WORK/samples.json"; CT[json]=application/json; ACC[json]=""
BODY[protobuf]="$WORK/samples.pb"; CT[protobuf]=application/x-protobuf; ACC[protobuf]=application/x-protobuf
BODY[modes]="$WORK/modes.json"; CT[modes]=application/json; ACC[modes]=""
for n in 1 6; do BODY[conflicts$n]="$WORK/conflicts$n.json"; CT[conflicts$n]=application/json; ACC[conflicts$n]=""; done
BODY[alternatives3]="$WORK/alternatives3.json"; CT[alternatives3]=application/json; ACC[alternatives3]=""
for v in json protobuf modes conflicts1 conflicts6 alternatives3; do SIZE[$v]="$(bytes "${BODY[$v]}" "${CT[$v]}" "${ACC[$v]}")"; done
# gRPC's message is the protobuf answer's bytes (plus 5 bytes of gRPC framing and the HTTP/2 frames).
SIZE[grpc]="${SIZE[protobuf]}"

declare -A CPU
run() { # variant -> "answers cpu_us_per_answer"
    local v=$1 before after out total
    before="$(bench_cpu_ticks "$PID")"
    if [[ $v == grpc ]]; then
        out="$(target/release/examples/grpc_load --addr "http://127.0.0.1:$GRPC" --scene "$WORK/samples.json" --mode unary --concurrency "$CONNS" --duration "${DURATION%s}" --warmup 0 --json)"
        total="$(python3 -c "import json,sys; print(json.loads(sys.argv[1].strip().splitlines()[-1])['requests'])" "$out")"
    else
        out="$(BODY="${BODY[$v]}" CONTENT_TYPE="${CT[$v]}" ACCEPT="${ACC[$v]}" wrk -t2 -c"$CONNS" -d"$DURATION" -s bench/answers.lua "http://127.0.0.1:$HTTP" 2>&1)"
        total="$(( $(bench_wrk_total "$out") - $(bench_wrk_non2xx "$out") ))"
    fi
    after="$(bench_cpu_ticks "$PID")"
    python3 -c "print($total, round(($after - $before) * 1e6 / $TICK / max($total, 1), 1))"
}
for r in $(seq 1 "$ROUNDS"); do
    for v in json protobuf modes grpc conflicts1 conflicts6 alternatives3; do
        CPU[$v]="${CPU[$v]:-} $(run "$v" | cut -d' ' -f2)"
        echo "round $r $v: CPU µs per answer ${CPU[$v]}" >&2
    done
done
kill "$PID"; wait "$PID" 2>/dev/null || true; PID=""

SERVER_TUNABLES="$(sed -n 's/.*glibc_tunables=\([^ ]*\).*/\1/p' "$WORK/server.log" | head -n 1 | sed 's/\x1b\[[0-9;]*m//g')"
GLIBC_TUNABLES="$SERVER_TUNABLES" PEDCAST_BENCH_MODELS="$MODEL" cargo bench --bench predict -- --noplot 'typical/raw_ort/' >"$WORK/criterion.txt" 2>&1
RAW="$(python3 -c "import json; print('%.1f' % (json.load(open('target/criterion/typical/raw_ort/$MODEL/new/estimates.json'))['mean']['point_estimate'] / 1000))")"

{
    echo "# What an answer costs, by what it carries"
    echo
    echo "Written by \`scripts/bench/answers.sh\` (MODEL=$MODEL DURATION=$DURATION CONNS=$CONNS ROUNDS=$ROUNDS) on $(date -u '+%Y-%m-%d %H:%M UTC'), at commit"
    echo "$(git rev-parse --short HEAD)$(git diff --quiet HEAD -- src models || echo ' with local changes'), on $(nproc) cores (loadavg before the run: $LOADAVG); one server, batching off, the typical scene of"
    echo "../shared/bench (12 pedestrians, 6 vehicles, 20 samples). CPU per answer: the server's utime + stime over a run / its"
    echo "answers, one figure per round (the variants take turns). The raw ONNX Runtime run at B = 1 is criterion's \`typical/raw_ort\`"
    echo "(\`Engine::run\` on prepared tensors, one thread) with the server's GLIBC_TUNABLES."
    echo
    echo "| answer | bytes | server CPU µs per answer, by round | best / raw run at B = 1 |"
    echo "|---|---|---|---|"
    for v in json protobuf modes grpc conflicts1 conflicts6 alternatives3; do
        case $v in json) name="samples, JSON";; protobuf) name="samples, protobuf over REST";; modes) name="\`modes: 6\`, samples off, JSON";; grpc) name="samples, gRPC (unary)";;
            conflicts1) name="samples + \`conflicts\`, 1 plan and the 6 vehicles, JSON";; conflicts6) name="samples + \`conflicts\`, 6 plans and the 6 vehicles, JSON";;
            alternatives3) name="samples + \`conflicts\`, 1 plan and 3 \`alternatives\` of it (4 scenes), JSON";; esac
        best="$(printf '%s\n' ${CPU[$v]} | sort -g | head -n1)"
        echo "| $name | ${SIZE[$v]} | $(echo ${CPU[$v]} | sed 's/ /, /g') | $(python3 -c "print('%.2fx' % ($best / $RAW))") |"
    done
    echo "| raw ONNX Runtime run, B = 1 | | $RAW | 1x |"
} >"$OUT"
cat "$OUT"
