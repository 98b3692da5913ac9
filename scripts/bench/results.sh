#!/usr/bin/env bash
# The service against its limits, side by side in one run (make bench; issue "Performance to the limit"):
#   - load (wrk) on pedcast with the default flags (batching on for the models whose batched answers are exact,
#     models/batching.json) and with batching off (--batch-max-scenes 1), on the Python reference server of
#     ../shared/bench (FastAPI + onnxruntime, 2 workers), and on a build of an older commit (BASELINE_REV), same
#     model, same scenes, same wrk settings; on the crowded scene also pedcast with its own default model and with
#     its neighbourhood variant (CROWD_MODEL, issue 31); for pedcast the server's CPU time per answer (utime + stime
#     of the process from /proc/PID/stat over the wrk run, divided by the 200 answers);
#   - the raw ONNX Runtime cost of the same scenes on one thread, at B = 1 and batched (criterion), and the
#     in-process path (JSON in → JSON out, minus the socket);
#   - memory: RSS with every model loaded, idle and at its peak under the crowded load;
#   - the latency of a lone crowded request with large scenes on all cores (the default) and on one thread.
# Writes bench/results.md.
#
#   scripts/bench/results.sh                      # MODEL defaults to si-pvi-conv when shipped, else linear
#   MODEL=linear DURATION=10s CONNS=32 BASELINE_REV=none scripts/bench/results.sh
#
# Needs: target/release/pedcast (make build), wrk (Debian package wrk), ../shared/bench, and a Python with the
# reference server's requirements (REF_PY, default /tmp/refenv/bin/python; created when missing).
set -euo pipefail
cd "$(dirname "$0")/../.."
source scripts/bench/lib.sh

SHARED="${SHARED:-../shared/bench}"
MODEL="${MODEL:-$( [[ -f models/si-pvi-conv.onnx ]] && echo si-pvi-conv || echo linear )}"
DURATION="${DURATION:-10s}"
CONNS="${CONNS:-32}"
THREADS="${THREADS:-2}"
CROWD_MODEL="${CROWD_MODEL:-si-pvi-conv-vel-latent-k8}"
REF_PY="${REF_PY:-/tmp/refenv/bin/python}"
BASELINE_REV="${BASELINE_REV:-6c6cd8b}"
OUT="${OUT:-bench/results.md}"

[[ -x target/release/pedcast ]] || { echo "build first: make build" >&2; exit 1; }
command -v wrk >/dev/null || { echo "wrk is missing: apt-get install -y wrk" >&2; exit 1; }
[[ -d "$SHARED" ]] || { echo "no $SHARED (the reference server and scenes)" >&2; exit 1; }
if [[ ! -x "$REF_PY" ]]; then
    python3 -m venv "$(dirname "$(dirname "$REF_PY")")"
    "$REF_PY" -m pip install -q -r "$SHARED/requirements.txt"
fi

# The older build, from `git archive` into target/baseline/<rev> (built once, kept).
BASELINE_BIN=""
if [[ "$BASELINE_REV" != none ]] && git rev-parse -q --verify "$BASELINE_REV^{commit}" >/dev/null; then
    BASE_DIR="target/baseline/$(git rev-parse --short "$BASELINE_REV")"
    if [[ ! -x "$BASE_DIR/target/release/pedcast" ]]; then
        mkdir -p "$BASE_DIR/src"
        git archive "$BASELINE_REV" | tar -x -C "$BASE_DIR/src"
        cargo build --release --quiet --manifest-path "$BASE_DIR/src/Cargo.toml" --target-dir "$BASE_DIR/target"
    fi
    BASELINE_BIN="$BASE_DIR/target/release/pedcast"
fi

LOGDIR="$(mktemp -d)"
PIDS=()
cleanup() { for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT

declare -A PORT PID
start_pedcast() { # name binary models_dir [flags...] (--default-model MODEL unless the flags name one, or "own")
    local name=$1 bin=$2 models=$3; shift 3
    PORT[$name]="$(bench_free_port)"
    local model=(--default-model "$MODEL")
    if [[ " $* " == *" --default-model "* ]]; then model=(); fi
    if [[ "${1:-}" == own ]]; then model=(); shift; fi
    bench_serve "$bin" "$LOGDIR/$name.log" "${PORT[$name]}" 0 --models-dir "$models" "${model[@]}" "$@"
    PID[$name]=$BENCH_PID
    PIDS+=("$BENCH_PID")
}
wait_ready() { # name
    bench_wait_ready "http://127.0.0.1:${PORT[$1]}/readyz" 60 || { echo "$1 did not start" >&2; cat "$LOGDIR/$1.log" >&2; exit 1; }
}

SERVERS=(pedcast pedcast-off)
start_pedcast pedcast target/release/pedcast models
start_pedcast pedcast-off target/release/pedcast models --batch-max-scenes 1
# the crowded scene only: the server's own default model (no --default-model) and the neighbourhood variant
CROWD_SERVERS=(pedcast-default pedcast-crowd)
start_pedcast pedcast-default target/release/pedcast models own
start_pedcast pedcast-crowd target/release/pedcast models --default-model "$CROWD_MODEL"
DEFAULT_MODEL="$(target/release/pedcast models --models-dir models | python3 -c 'import json,sys; print(json.load(sys.stdin)["default"])')"
if [[ -n "$BASELINE_BIN" ]]; then
    start_pedcast baseline "$BASELINE_BIN" "$BASE_DIR/src/models"
    SERVERS+=(baseline)
fi
PORT[python]="$(bench_free_port)"
MODEL="models/$MODEL.onnx" "$(dirname "$REF_PY")/uvicorn" reference_server:app --app-dir "$SHARED" \
    --host 127.0.0.1 --port "${PORT[python]}" --workers 2 >"$LOGDIR/python.log" 2>&1 &
PIDS+=($!)
for s in "${SERVERS[@]}" "${CROWD_SERVERS[@]}" python; do wait_ready "$s"; done

TICK="$(getconf CLK_TCK)"

# Both must answer the scene with 200 before they are timed.
for scene in typical crowded; do
    for s in "${SERVERS[@]}" "${CROWD_SERVERS[@]}" python; do
        code="$(curl -s -o /dev/null -w '%{http_code}' -H 'content-type: application/json' --data-binary @"$SHARED/scenes/$scene.json" "http://127.0.0.1:${PORT[$s]}/v1/predict")"
        [[ "$code" == 200 ]] || { echo "$s answered $code for $scene" >&2; exit 1; }
    done
done
RSS_IDLE="$(bench_mem_mb "${PID[pedcast]}" VmRSS)"
# which model answers the crowded scene for a request that names none (a crowd goes to the crowd model)
ROUTED_MODEL="$(curl -s -H 'content-type: application/json' --data-binary @"$SHARED/scenes/crowded.json" "http://127.0.0.1:${PORT[pedcast-default]}/v1/predict" | python3 -c 'import json,sys; print(json.load(sys.stdin)["model"])')"

run_wrk() { # server scene -> "ok_rps p50 p99 non2xx socket_errors cpu_us_per_answer"
    local s=$1 scene=$2 out before after
    local pid="${PID[$s]:-}"
    [[ -n "$pid" ]] && before="$(bench_cpu_ticks "$pid")"
    # A long timeout, so that slow answers are measured rather than dropped as socket errors.
    out="$(BODY="$SHARED/scenes/$scene.json" wrk -t"$THREADS" -c"$CONNS" -d"$DURATION" --timeout 60s -s "$SHARED/post.lua" --latency "http://127.0.0.1:${PORT[$s]}" 2>&1)"
    [[ -n "$pid" ]] && after="$(bench_cpu_ticks "$pid")"
    echo "$out" > "$LOGDIR/wrk-$s-$scene.txt"
    local answered cpu=n/a
    answered=$(($(bench_wrk_total "$out") - $(bench_wrk_non2xx "$out")))
    [[ -n "$pid" ]] && cpu="$(python3 -c "print('%.0f' % (($after - $before) / $TICK * 1e6 / max(1, $answered)))")"
    echo "$(bench_wrk_summary "$out") $cpu"
}

# A server still working off requests that wrk left queued when it stopped (the reference takes seconds per
# crowded scene) would take the cores from the next run: wait (at most a minute) until the machine's cores are
# at least 80% idle over half a second (time of niced processes, which yield to the servers, counts as idle).
busy_jiffies() { awk '/^cpu / { print $2 + $4 + $7 + $8, $2 + $3 + $4 + $5 + $6 + $7 + $8 }' /proc/stat; }
settle() {
    local b0 t0 b1 t1
    for _ in $(seq 1 120); do
        read -r b0 t0 <<<"$(busy_jiffies)"; sleep 0.5; read -r b1 t1 <<<"$(busy_jiffies)"
        (( (b1 - b0) * 5 <= (t1 - t0) )) && return 0
    done
    echo "the cores did not settle within a minute; running anyway" >&2
}

declare -A R
for scene in typical crowded; do
    servers=(python "${SERVERS[@]}")
    if [[ $scene == crowded ]]; then servers+=("${CROWD_SERVERS[@]}"); fi
    for s in "${servers[@]}"; do
        settle
        R[$scene,$s]="$(run_wrk "$s" "$scene")"
    done
done
RSS_PEAK="$(bench_mem_mb "${PID[pedcast]}" VmHWM)"
RSS_AFTER="$(bench_mem_mb "${PID[pedcast]}" VmRSS)"
cleanup
PIDS=()

# A lone crowded request: large scenes on all cores when idle (the default) against one thread, and against the
# older build (its own models, its defaults), alternating.
start_pedcast parallel target/release/pedcast models
start_pedcast one-thread target/release/pedcast models --parallel-min-cost 0
wait_ready parallel
wait_ready one-thread
if [[ -n "$BASELINE_BIN" ]]; then
    start_pedcast baseline "$BASELINE_BIN" "$BASE_DIR/src/models"
    wait_ready baseline
fi
lone_ms() { curl -s -o /dev/null -w '%{time_total}' -H 'content-type: application/json' --data-binary @"$SHARED/scenes/crowded.json" "http://127.0.0.1:${PORT[$1]}/v1/predict"; }
LONE_PAR=(); LONE_ONE=(); LONE_BASE=()
for _ in $(seq 1 15); do
    LONE_PAR+=("$(lone_ms parallel)")
    LONE_ONE+=("$(lone_ms one-thread)")
    if [[ -n "$BASELINE_BIN" ]]; then LONE_BASE+=("$(lone_ms baseline)"); fi
done
median_ms() { printf '%s\n' "$@" | sort -g | awk '{ v[NR] = $1 } END { printf "%.1f", v[int((NR + 1) / 2)] * 1000 }'; }
LONE_PAR_MS="$(median_ms "${LONE_PAR[@]}")"
LONE_ONE_MS="$(median_ms "${LONE_ONE[@]}")"
LONE_BASE_MS=""
if [[ -n "$BASELINE_BIN" ]]; then LONE_BASE_MS="$(median_ms "${LONE_BASE[@]}")"; fi
to_base() { if [[ -n "$LONE_BASE_MS" ]]; then ratio "$1" "$LONE_BASE_MS"; fi; }
cleanup
PIDS=()

# Raw ONNX Runtime and the in-process path (criterion), same model, examples/ scenes of the same sizes.
# With the heap the server runs with: the GLIBC_TUNABLES its start-up log names (huge pages, src/engine/heap.rs), which
# the bench binary (criterion's main, not pedcast's) would not set for itself.
SERVER_TUNABLES="$(sed -n 's/.*glibc_tunables=\([^ ]*\).*/\1/p' "$LOGDIR/pedcast.log" | head -n 1 | sed 's/\x1b\[[0-9;]*m//g')"
GLIBC_TUNABLES="$SERVER_TUNABLES" PEDCAST_BENCH_MODELS="$MODEL" cargo bench --bench predict -- --noplot >"$LOGDIR/criterion.txt" 2>&1
est() { python3 -c "import json,sys; print('%.1f' % (json.load(open(sys.argv[1]))['mean']['point_estimate']/1000))" "target/criterion/$1/$2/$MODEL/new/estimates.json"; }
declare -A RAW RAWBEST
for scene in typical crowded; do
    RAW[$scene]="$(est "$scene" raw_ort)"
    if [[ $scene == typical ]]; then sizes=(4 16); else sizes=(2 4); fi
    best="${RAW[$scene]} 1"
    for b in "${sizes[@]}"; do
        best="$(python3 -c "a, ab = '$best'.split(); v = $(est "$scene" "raw_ort_b$b") / $b; print(f'{v:.1f} $b' if v < float(a) else '$best')")"
    done
    RAWBEST[$scene]="$best"
done

ratio() { python3 -c "print('%.2fx' % ($1 / $2) if '$1' != 'n/a' and $2 > 0 else 'n/a')"; }
label() { case $1 in python) echo "python reference";; pedcast) echo "pedcast, default flags";; pedcast-off) echo "pedcast, --batch-max-scenes 1 (batching off)";; pedcast-default) echo "pedcast, naming no model: its default \`$DEFAULT_MODEL\`, whose crowd model \`$ROUTED_MODEL\` answers this scene (\`routed_from\`)";; pedcast-crowd) echo "pedcast, \`$CROWD_MODEL\`";; baseline) echo "pedcast at $BASELINE_REV";; esac; }

mkdir -p "$(dirname "$OUT")"
{
    echo "# Benchmark results"
    echo
    echo "Written by \`scripts/bench/results.sh\` (MODEL=$MODEL DURATION=$DURATION CONNS=$CONNS THREADS=$THREADS CROWD_MODEL=$CROWD_MODEL BASELINE_REV=$BASELINE_REV) on $(date -u '+%Y-%m-%d %H:%M UTC'),"
    echo "at commit $(git rev-parse --short HEAD)$(git diff --quiet HEAD -- src models || echo ' with local changes'), on $(nproc) cores of $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//'), loadavg before the run: $(cut -d' ' -f1-3 /proc/loadavg)."
    echo "Servers and wrk share these cores (and whatever else runs on the machine): compare the ratios of one run,"
    echo "not absolute numbers across runs. CPU per answer (the server's utime + stime over the wrk run, divided by its"
    echo "200 answers) is steadier than answers per second on a shared machine."
    echo
    echo "## Load: pedcast against the Python reference and the raw ONNX Runtime cost, model \`$MODEL\`"
    echo
    echo "\`wrk -t$THREADS -c$CONNS -d$DURATION -s ../shared/bench/post.lua --latency\` with \`BODY=../shared/bench/scenes/<scene>.json\`"
    echo "(typical: 12 pedestrians, 6 vehicles; crowded: 150, 40; 20 samples, seed 42). pedcast: \`target/release/pedcast serve"
    echo "--default-model $MODEL\` (pool = cores; default flags: batching on, up to 8 scenes, for the models whose batched answers are exact). Reference: \`uvicorn reference_server:app --workers 2\`"
    echo "(one onnxruntime session per worker, intra-op threads 1). Raw ONNX Runtime: the criterion bench below, one thread."
    echo
    echo "| scene | server | 200s per second | p50 ms | p99 ms | non-2xx | socket errors | CPU µs per answer | CPU per answer / raw run at B=1 | throughput vs reference | throughput vs $BASELINE_REV |"
    echo "|---|---|---|---|---|---|---|---|---|---|---|"
    for scene in typical crowded; do
        read -r prps _ <<<"${R[$scene,python]}"
        brps=""
        if [[ -n "$BASELINE_BIN" ]]; then read -r brps _ <<<"${R[$scene,baseline]}"; fi
        servers=(python "${SERVERS[@]}")
        if [[ $scene == crowded ]]; then servers+=("${CROWD_SERVERS[@]}"); fi
        for s in "${servers[@]}"; do
            read -r rps p50 p99 bad err cpu <<<"${R[$scene,$s]}"
            raw="$(ratio "$cpu" "${RAW[$scene]}")"
            if [[ $s == pedcast-default || $s == pedcast-crowd ]]; then raw="(another model)"; fi
            vs_base=""
            if [[ -n "$brps" && $s != python ]]; then vs_base="$(ratio "$rps" "$brps")"; fi
            echo "| $scene | $(label "$s") | $rps | $p50 | $p99 | $bad | $err | $cpu | $raw | $(ratio "$rps" "$prps") | $vs_base |"
        done
        read -r best b <<<"${RAWBEST[$scene]}"
        echo "| $scene | raw ONNX Runtime, one thread | | | | | | B=1: ${RAW[$scene]}; best B=$b: $best per scene | 1x | | |"
    done
    echo
    echo "Latencies are of all answers, 503s included (pedcast answers 503 overloaded when a request would wait more than"
    echo "\`--queue-timeout-ms\` for an inference slot); the throughput ratio compares 200 answers per second."
    echo
    echo "## A lone crowded request"
    echo
    echo "Median of 15 sequential \`curl\` posts of the crowded scene to an idle server each, alternating: large scenes on all"
    echo "cores when they are idle (the default, \`--parallel-min-cost $(target/release/pedcast serve --help | awk '/--parallel-min-cost/ {f=1} f && /default:/ {gsub(/.*default: |\]/, ""); print; exit}')\`) against one thread (\`--parallel-min-cost 0\`)"
    echo "and against the build of $BASELINE_REV with its own models."
    echo
    echo "| runs on | median ms | ratio to one thread | ratio to $BASELINE_REV |"
    echo "|---|---|---|---|"
    echo "| one thread | $LONE_ONE_MS | 1x | $(to_base "$LONE_ONE_MS") |"
    echo "| all cores ($(nproc)) | $LONE_PAR_MS | $(ratio "$LONE_PAR_MS" "$LONE_ONE_MS") | $(to_base "$LONE_PAR_MS") |"
    if [[ -n "$LONE_BASE_MS" ]]; then echo "| pedcast at $BASELINE_REV | $LONE_BASE_MS | | 1x |"; fi
    echo
    echo "## Memory"
    echo
    echo "\`pedcast serve\` with every model of models/ loaded ($(ls models/*.onnx | wc -l) files; pool = cores, plus one parallel session per model):"
    echo "RSS idle after one answer of each scene: $RSS_IDLE MB; peak (VmHWM) over the load runs above: $RSS_PEAK MB; RSS after them: $RSS_AFTER MB."
    echo
    echo "## In-process path vs raw ONNX Runtime (criterion, one thread)"
    echo
    echo "\`GLIBC_TUNABLES=${SERVER_TUNABLES:-} PEDCAST_BENCH_MODELS=$MODEL cargo bench --bench predict\` (the server's GLIBC_TUNABLES, from its log): \`raw_ort\` is \`Engine::run\` on prepared tensors;"
    echo "\`in_process\` is JSON bytes → parse → validate → noise → run → forecast → the server's JSON writer. Scenes:"
    echo "\`examples/typical.json\` (12, 6) and \`examples/crowded.json\` (150, 40), 20 samples. Mean time per scene."
    echo
    echo "| scene | raw ORT µs, B=1 | raw ORT µs per scene, best batch | in-process µs | in-process overhead over raw B=1 |"
    echo "|---|---|---|---|---|"
    for scene in typical crowded; do
        full="$(est "$scene" in_process)"
        read -r best b <<<"${RAWBEST[$scene]}"
        echo "| $scene | ${RAW[$scene]} | $best (B=$b) | $full | $(python3 -c "print('%+.0f%%' % (100 * ($full / ${RAW[$scene]} - 1)))") |"
    done
    # What an answer costs by what it carries (modes, protobuf, conflicts against plans) is another script's run,
    # side by side in its own: its table, as it wrote it.
    if [[ -f bench/answers.md ]]; then
        echo
        echo "## What an answer costs, by what it carries (\`scripts/bench/answers.sh\`, bench/answers.md)"
        echo
        sed -n '3,$p' bench/answers.md
    fi
} >"$OUT"
cp "$LOGDIR"/wrk-*.txt "$LOGDIR/criterion.txt" "$(dirname "$OUT")/" 2>/dev/null || true
cat "$OUT"
