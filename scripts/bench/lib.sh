# shellcheck shell=bash
# Shared by the scripts under scripts/ (source it): a free port, a pedcast server started (and waited for), the
# process's memory and CPU time, and wrk's output parsed. Every function prints its result; none exits the caller's
# shell.
# Sourcing it sets ORT_VERSION (from scripts/ort-version) and exports ORT_DYLIB_PATH (the caller's, else .ort/'s).

ORT_VERSION="$(cat "$(dirname "${BASH_SOURCE[0]}")/../ort-version")"
export ORT_DYLIB_PATH="${ORT_DYLIB_PATH:-$PWD/.ort/libonnxruntime.so.$ORT_VERSION}"

# A loopback port nothing listens on now.
bench_free_port() {
    python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'
}

# bench_wait_ready URL [SECONDS]: waits until URL answers 2xx (default 60 s); returns 1 if it never does.
bench_wait_ready() {
    local url=$1 limit=${2:-60} i
    for ((i = 0; i < limit * 10; i++)); do
        curl -sf "$url" >/dev/null && return 0
        sleep 0.1
    done
    return 1
}

# bench_serve BINARY LOG HTTP_PORT GRPC_PORT [FLAGS...]: nothing; `BINARY serve` in the background, not waited for
# (its output in LOG, GRPC_PORT 0 for any), its pid in BENCH_PID.
bench_serve() {
    local bin=$1 log=$2 http=$3 grpc=$4
    shift 4
    "$bin" serve --http-addr "127.0.0.1:$http" --grpc-addr "127.0.0.1:$grpc" "$@" >"$log" 2>&1 &
    # shellcheck disable=SC2034 # read by the scripts that source this
    BENCH_PID=$!
}

# bench_mem_kb PID FIELD: a /proc/PID/status field in kB (VmRSS, VmHWM).
bench_mem_kb() {
    awk -v k="$2:" '$1 == k { print $2 }' "/proc/$1/status"
}

# bench_mem_mb PID FIELD: the same field in MB, rounded to a whole number.
bench_mem_mb() {
    awk -v k="$2:" '$1 == k { printf "%.0f", $2 / 1024 }' "/proc/$1/status"
}

# bench_cpu_ticks PID: the process's CPU time so far (utime + stime of /proc/PID/stat), in clock ticks.
bench_cpu_ticks() {
    awk '{ print $14 + $15 }' "/proc/$1/stat"
}

# bench_wrk_total WRK_OUTPUT: the requests wrk completed ("N requests in ...").
bench_wrk_total() {
    awk '/requests in/ { print $1 }' <<<"$1"
}

# bench_wrk_secs WRK_OUTPUT: how long wrk ran, in seconds ("N requests in 10.03s, ...": 10.03).
bench_wrk_secs() {
    awk '/requests in/ { v = $4; sub(/s,$/, "", v); print v }' <<<"$1"
}

# bench_wrk_rate WRK_OUTPUT [FORMAT]: wrk's "Requests/sec", as wrk printed it or in the printf FORMAT (%.1f).
bench_wrk_rate() {
    awk -v f="${2:-}" '/Requests\/sec/ { if (f == "") print $2; else printf f, $2 }' <<<"$1"
}

# bench_wrk_latency_ms WRK_OUTPUT PERCENT [FORMAT]: that --latency percentile in ms, printf FORMAT (default %.2f).
bench_wrk_latency_ms() {
    awk -v p="$2%" -v f="${3:-%.2f}" '$1 == p {
        v = $2
        if (v ~ /us$/) { sub(/us$/, "", v); v = v / 1000 }
        else if (v ~ /ms$/) { sub(/ms$/, "", v) }
        else if (v ~ /s$/) { sub(/s$/, "", v); v = v * 1000 }
        printf f, v
    }' <<<"$1"
}

# bench_wrk_non2xx WRK_OUTPUT: the non-2xx (or 3xx) answers wrk counted, 0 when it printed none.
bench_wrk_non2xx() {
    local n
    n="$(awk '/Non-2xx/ { print $NF }' <<<"$1")"
    echo "${n:-0}"
}

# bench_wrk_errors WRK_OUTPUT: wrk's socket errors (connect + read + write + timeout), 0 when it printed none.
bench_wrk_errors() {
    local n
    n="$(awk '/Socket errors/ { gsub(/,/, ""); print $4 + $6 + $8 + $10 }' <<<"$1")"
    echo "${n:-0}"
}

# bench_wrk_bad WRK_OUTPUT: non-2xx answers plus socket errors.
bench_wrk_bad() {
    echo $(($(bench_wrk_non2xx "$1") + $(bench_wrk_errors "$1")))
}

# bench_wrk_summary WRK_OUTPUT: "ok_rps p50_ms p99_ms non2xx socket_errors", the 2xx answers per second to one
# decimal (the row every load-test table of scripts/ starts with).
bench_wrk_summary() {
    local total secs bad
    total="$(bench_wrk_total "$1")" secs="$(bench_wrk_secs "$1")" bad="$(bench_wrk_non2xx "$1")"
    echo "$(python3 -c "print('%.1f' % (($total - $bad) / $secs))") $(bench_wrk_latency_ms "$1" 50) $(bench_wrk_latency_ms "$1" 99) $bad $(bench_wrk_errors "$1")"
}
