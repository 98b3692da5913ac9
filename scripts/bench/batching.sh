#!/usr/bin/env bash
# Batching on against off, per model, side by side in one run: the evidence for the default of
# --batch-max-scenes (docs/configuration.md, "Batching"). For each model, one server with batching off and one with it on are
# loaded in turn by wrk with the same scene; for each, answers per second and the server's CPU time per answer
# (utime + stime from /proc/PID/stat over the run, divided by its 200 answers). Writes bench/batching.md.
#
#   scripts/bench/batching.sh                                  # MODELS, SCENES, DURATION, CONNS, BATCH below
#   MODELS="linear si-pvi-conv" SCENES=typical DURATION=5s scripts/bench/batching.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
source scripts/bench/lib.sh

SHARED="${SHARED:-../shared/bench}"
MODELS="${MODELS:-linear social-stgcnn si-pvi-conv si-pvi-conv-vel-latent social-gan si-pvi-lstm-vel social-lstm}"
SCENES="${SCENES:-typical crowded}"
DURATION="${DURATION:-5s}"
CONNS="${CONNS:-32}"
BATCH="${BATCH:-8}"
OUT="${OUT:-bench/batching.md}"

[[ -x target/release/pedcast ]] || { echo "build first: make build" >&2; exit 1; }
command -v wrk >/dev/null || { echo "wrk is missing: apt-get install -y wrk" >&2; exit 1; }

LOGDIR="$(mktemp -d)"
PIDS=()
cleanup() { for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done; wait 2>/dev/null || true; }
trap cleanup EXIT

declare -A PORT PID
start() { # name flags...
    local name=$1; shift
    PORT[$name]="$(bench_free_port)"
    bench_serve target/release/pedcast "$LOGDIR/$name.log" "${PORT[$name]}" 0 "$@"
    PID[$name]=$BENCH_PID
    PIDS+=("$BENCH_PID")
}
start off
start on --batch-max-scenes "$BATCH"
for s in off on; do
    bench_wait_ready "http://127.0.0.1:${PORT[$s]}/readyz" 60 || { echo "$s did not start" >&2; cat "$LOGDIR/$s.log" >&2; exit 1; }
done
TICK="$(getconf CLK_TCK)"
batches() { curl -s "http://127.0.0.1:${PORT[$1]}/metrics" | awk '/^pedcast_batch_scenes_sum/ { s = $2 } /^pedcast_batch_scenes_count/ { c = $2 } END { print s + 0, c + 0 }'; }

run() { # server body -> "ok_rps cpu_us_per_answer p99_ms scenes_per_run"
    local s=$1 body=$2 before after out total secs bad ok p99 b0 c0 b1 c1
    read -r b0 c0 <<<"$(batches "$s")"
    before="$(bench_cpu_ticks "${PID[$s]}")"
    out="$(BODY="$body" wrk -t2 -c"$CONNS" -d"$DURATION" --timeout 60s -s "$SHARED/post.lua" --latency "http://127.0.0.1:${PORT[$s]}" 2>&1)"
    after="$(bench_cpu_ticks "${PID[$s]}")"
    read -r b1 c1 <<<"$(batches "$s")"
    total="$(bench_wrk_total "$out")"
    secs="$(bench_wrk_secs "$out")"
    bad="$(bench_wrk_non2xx "$out")"
    p99="$(bench_wrk_latency_ms "$out" 99 %.1f)"
    ok=$((total - bad))
    python3 -c "print('%.1f %.0f $p99 %.1f' % ($ok / $secs, ($after - $before) / $TICK * 1e6 / max(1, $ok), ($b1 - $b0) / max(1, $c1 - $c0)))"
}

{
    echo "# Batching on against off"
    echo
    echo "Written by \`scripts/bench/batching.sh\` (DURATION=$DURATION CONNS=$CONNS BATCH=$BATCH) on $(date -u '+%Y-%m-%d %H:%M UTC'), at commit"
    echo "$(git rev-parse --short HEAD)$(git diff --quiet HEAD -- src models || echo ' with local changes'), on $(nproc) cores of $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//'); loadavg before: $(cut -d' ' -f1-3 /proc/loadavg)."
    echo "Two \`target/release/pedcast serve\` (default flags; one with \`--batch-max-scenes $BATCH\`), loaded in turn by"
    echo "\`wrk -t2 -c$CONNS -d$DURATION -s ../shared/bench/post.lua\` with \`../shared/bench/scenes/<scene>.json\`, its \`model\` set to each"
    echo "model in turn. CPU per answer: the server's utime + stime over the run / its 200 answers. Scenes per run: from"
    echo "\`pedcast_batch_scenes\` over the run."
    echo
    echo "| scene | model | off: 200s/s | on: 200s/s | throughput on/off | off: CPU µs/answer | on: CPU µs/answer | CPU on/off | off: p99 ms | on: p99 ms | on: scenes per run |"
    echo "|---|---|---|---|---|---|---|---|---|---|---|"
    for scene in $SCENES; do
        for model in $MODELS; do
            body="$LOGDIR/$scene-$model.json"
            python3 -c "import json,sys; d=json.load(open(sys.argv[1])); d['model']=sys.argv[2]; json.dump(d, open(sys.argv[3],'w'))" "$SHARED/scenes/$scene.json" "$model" "$body"
            read -r off_rps off_cpu off_p99 _ <<<"$(run off "$body")"
            read -r on_rps on_cpu on_p99 on_batch <<<"$(run on "$body")"
            echo "| $scene | $model | $off_rps | $on_rps | $(python3 -c "print('%.2fx' % ($on_rps / $off_rps))") | $off_cpu | $on_cpu | $(python3 -c "print('%.2fx' % ($on_cpu / $off_cpu))") | $off_p99 | $on_p99 | $on_batch |"
        done
    done
} | tee "$OUT"
