#!/usr/bin/env bash
# How tensors get their memory, the default against another setting, side by side: `pedcast serve` (release
# build, every model of models/, default flags) as started and with OTHER (an environment variable), alternating
# ROUNDS times; each server gets a wrk run of the crowded and then of the typical scene of ../shared/bench. Per
# run: answers per second, server CPU per answer (utime + stime from /proc/PID/stat over the run), peak RSS (VmHWM)
# and RSS 3 s after the run.
#
#   scripts/bench-heap.sh                                          # huge pages (src/engine/heap.rs): bench/heap.md
#   OTHER=PEDCAST_ARENA=1 OUT=bench/arena.md scripts/bench-heap.sh  # ONNX Runtime's arena (src/engine/onnx.rs)
#   (MODEL=si-pvi-conv DURATION=10s CONNS=16 ROUNDS=2)
set -euo pipefail
cd "$(dirname "$0")/.."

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
ORT_LIB="$PWD/.ort/libonnxruntime.so.$(cat scripts/ort-version)"
TICK="$(getconf CLK_TCK)"
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }
kb_to_mb() { awk -v k="$2:" '$1 == k { printf "%.0f", $2 / 1024 }' "/proc/$1/status"; }
cpu_ticks() { awk '{ print $14 + $15 }' "/proc/$1/stat"; }

one_server() { # label [env...] -> table rows
    local label=$1; shift
    local port pid
    port="$(free_port)"
    env ORT_DYLIB_PATH="$ORT_LIB" "$@" target/release/pedcast serve --http-addr "127.0.0.1:$port" --grpc-addr 127.0.0.1:0 \
        --default-model "$MODEL" >/dev/null 2>&1 &
    pid=$!
    for _ in $(seq 1 600); do curl -sf "http://127.0.0.1:$port/readyz" >/dev/null && break; sleep 0.1; done
    local tunables
    tunables="$(tr '\0' '\n' <"/proc/$pid/environ" | sed -n 's/^GLIBC_TUNABLES=//p')"
    for scene in crowded typical; do
        curl -sf -H 'content-type: application/json' --data-binary @"$SHARED/scenes/$scene.json" "http://127.0.0.1:$port/v1/predict" >/dev/null
    done
    sleep 2
    local idle before after out total secs
    idle="$(kb_to_mb "$pid" VmRSS)"
    for scene in crowded typical; do
        before="$(cpu_ticks "$pid")"
        out="$(BODY="$SHARED/scenes/$scene.json" wrk -t2 -c"$CONNS" -d"$DURATION" --timeout 60s -s "$SHARED/post.lua" "http://127.0.0.1:$port" 2>&1)"
        after="$(cpu_ticks "$pid")"
        total="$(echo "$out" | awk '/requests in/ {print $1}')"
        secs="$(echo "$out" | awk '/requests in/ {v=$4; sub(/s,$/,"",v); print v}')"
        local bad
        bad="$(echo "$out" | awk '/Non-2xx/ {print $NF}')"
        local hwm
        hwm="$(kb_to_mb "$pid" VmHWM)"
        sleep 3
        python3 -c "
ok = $total - ${bad:-0}
print('| $label | ${tunables:-(none)} | $scene | %.1f | %.0f | $idle | $hwm | $(kb_to_mb "$pid" VmRSS) |' % (ok / $secs, ($after - $before) / $TICK * 1e6 / max(1, ok)))"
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
    echo "Written by \`scripts/bench-heap.sh\` (OTHER=$OTHER MODEL=$MODEL DURATION=$DURATION CONNS=$CONNS ROUNDS=$ROUNDS) on $(date -u '+%Y-%m-%d %H:%M UTC'),"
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
