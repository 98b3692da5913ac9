#!/usr/bin/env bash
# How tensors get their memory, the default against another setting, side by side: `pedcast serve` (release
# build, every model of models/, default flags) as started and with OTHER (an environment variable), alternating
# ROUNDS times; each server gets a wrk run of the crowded and then of the typical scene of ../shared/bench. Per
# run: answers per second, server CPU per answer (utime + stime from /proc/PID/stat over the run), peak RSS (VmHWM)
# and RSS 3 s after the run.
#
#   scripts/bench/heap.sh                                          # huge pages (src/engine/heap.rs): bench/heap.md
#   OTHER=PEDCAST_ARENA=1 OUT=bench/arena.md scripts/bench/heap.sh  # ONNX Runtime's arena (src/engine/onnx.rs)
#   (MODEL=si-pvi-conv DURATION=10s CONNS=16 ROUNDS=2)
set -euo pipefail
cd "$(dirname "$0")/../.."
source scripts/bench/lib.sh

SHARED="${SHARED:-../shared/bench}"
MODEL="${MODEL:-si-pvi-conv}"
DURATION="${DURATION:-10s}"
CONNS="${CONNS:-16}"
ROUNDS="${ROUNDS:-2}"
OUT="${OUT:-bench/heap.md}"
OTHER="${OTHER:-PEDCAST_NO_HUGE_PAGES=1}"
[[ -x target/release/pedcast ]] || { echo "build first: make build" >&2; exit 1; }
command -v wrk >/dev/null || { echo "wrk is missing: apt-get install -y wrk" >&2; exit 1; }
[[ -d "$SHARED" ]] || { echo "no $SHARED (the benchmark scenes)" >&2; exit 1; }
TICK="$(getconf CLK_TCK)"

serve() { # port [env...]: the server, with env (NAME=VALUE) in its environment alone; sets BENCH_PID
    local port=$1; shift
    if (($#)); then local -x "$@"; fi
    bench_serve target/release/pedcast /dev/null "$port" 0 --default-model "$MODEL"
}

one_server() { # label [env...] -> table rows
    local label=$1; shift
    local port pid
    port="$(bench_free_port)"
    serve "$port" "$@"
    pid=$BENCH_PID
    bench_wait_ready "http://127.0.0.1:$port/readyz" 60 || { echo "pedcast ($label) did not get ready on :$port" >&2; exit 1; }
    local tunables
    tunables="$(tr '\0' '\n' <"/proc/$pid/environ" | sed -n 's/^GLIBC_TUNABLES=//p')"
    for scene in crowded typical; do
        curl -sf -H 'content-type: application/json' --data-binary @"$SHARED/scenes/$scene.json" "http://127.0.0.1:$port/v1/predict" >/dev/null
    done
    sleep 2
    local idle before after out total secs
    idle="$(bench_mem_mb "$pid" VmRSS)"
    for scene in crowded typical; do
        before="$(bench_cpu_ticks "$pid")"
        out="$(BODY="$SHARED/scenes/$scene.json" wrk -t2 -c"$CONNS" -d"$DURATION" --timeout 60s -s "$SHARED/post.lua" "http://127.0.0.1:$port" 2>&1)"
        after="$(bench_cpu_ticks "$pid")"
        total="$(bench_wrk_total "$out")"
        secs="$(bench_wrk_secs "$out")"
        local bad
        bad="$(bench_wrk_non2xx "$out")"
        local hwm
        hwm="$(bench_mem_mb "$pid" VmHWM)"
        sleep 3
        python3 -c "
ok = $total - $bad
print('| $label | ${tunables:-(none)} | $scene | %.1f | %.0f | $idle | $hwm | $(bench_mem_mb "$pid" VmRSS) |' % (ok / $secs, ($after - $before) / $TICK * 1e6 / max(1, ok)))"
    done
    kill "$pid"; wait "$pid" 2>/dev/null || true
}

rows=()
for round in $(seq 1 "$ROUNDS"); do
    while IFS= read -r row; do rows+=("$row"); done < <(one_server "default")
    while IFS= read -r row; do rows+=("$row"); done < <(one_server "$OTHER" "$OTHER")
done

{
    echo "# The default against $OTHER"
    echo
    echo "Written by \`scripts/bench/heap.sh\` (OTHER=$OTHER MODEL=$MODEL DURATION=$DURATION CONNS=$CONNS ROUNDS=$ROUNDS) on $(date -u '+%Y-%m-%d %H:%M UTC'),"
    echo "at commit $(git rev-parse --short HEAD), on $(nproc) cores, loadavg before the run: $(cut -d' ' -f1-3 /proc/loadavg);"
    echo "transparent huge pages: \`$(cat /sys/kernel/mm/transparent_hugepage/enabled 2>/dev/null || echo unknown)\`."
    echo "The two servers alternate; \`wrk -t2 -c$CONNS -d$DURATION\` on \`$SHARED/scenes/<scene>.json\`, one server at a time."
    echo "CPU per answer: the server's utime + stime over the run / its 200 answers. RSS in MB: idle after one answer of each"
    echo "scene, peak (VmHWM, over the process so far) and 3 s after the run."
    echo
    echo "| server | GLIBC_TUNABLES in the server | scene | 200s per second | CPU µs per answer | RSS idle | RSS peak | RSS after |"
    echo "|---|---|---|---|---|---|---|---|"
    printf '%s\n' "${rows[@]}"
} >"$OUT"
cat "$OUT"
