# Shared by the scripts under scripts/ (source it): a free port, a pedcast server started and waited for, the
# process's memory, and wrk's output parsed. Every function prints its result; none exits the caller's shell
# except `bench_start_pedcast`, which stops the script with the server's log when the server never gets ready.

ORT_VERSION="$(cat "$(dirname "${BASH_SOURCE[0]}")/ort-version")"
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

# bench_start_pedcast LOG HTTP_PORT GRPC_PORT [FLAGS...]: target/release/pedcast serve in the background, its
# stderr in LOG; sets BENCH_PID and returns once /readyz answers.
bench_start_pedcast() {
    local log=$1 http=$2 grpc=$3
    shift 3
    target/release/pedcast serve --http-addr "127.0.0.1:$http" --grpc-addr "127.0.0.1:$grpc" "$@" >"$log" 2>&1 &
    BENCH_PID=$!
    if ! bench_wait_ready "http://127.0.0.1:$http/readyz" 120; then
        echo "pedcast did not get ready on :$http" >&2
        cat "$log" >&2
        exit 1
    fi
}

# bench_mem_kb PID FIELD: a /proc/PID/status field in kB (VmRSS, VmHWM).
bench_mem_kb() {
    awk -v k="$2:" '$1 == k { print $2 }' "/proc/$1/status"
}

# bench_wrk_total WRK_OUTPUT: the requests wrk completed ("N requests in ...").
bench_wrk_total() {
    awk '/requests in/ { print $1 }' <<<"$1"
}

# bench_wrk_rate WRK_OUTPUT: wrk's "Requests/sec".
bench_wrk_rate() {
    awk '/Requests\/sec/ { print $2 }' <<<"$1"
}

# bench_wrk_bad WRK_OUTPUT: non-2xx answers plus socket errors.
bench_wrk_bad() {
    local non2xx errs
    non2xx="$(awk '/Non-2xx/ { print $NF }' <<<"$1")"
    errs="$(awk '/Socket errors/ { gsub(/,/, ""); print $4 + $6 + $8 + $10 }' <<<"$1")"
    echo $((${non2xx:-0} + ${errs:-0}))
}
