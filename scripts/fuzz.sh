#!/usr/bin/env bash
# `make fuzz`: every fuzz target of fuzz/ at once, each for FUZZ_SECONDS (one libFuzzer process a target, one
# core each: side by side, the step takes one target's time, not the sum). Each reads the committed corpus
# fuzz/corpus/<target> and writes new inputs to fuzz/target/corpus/<target>; a failing input goes to
# fuzz/artifacts/<target>/ and fails the step. Each target's output is kept in fuzz/target/<target>.log and its
# last lines printed when all are done.
set -uo pipefail
cd "$(dirname "$0")/.."
seconds=${FUZZ_SECONDS:-45}
cargo=${CARGO:-cargo}

# One build for every target first, so that the runs below start at once rather than queue on cargo's lock.
# `scripts/fuzz.sh --build-only` stops there (make fuzz-build, which .ci/run runs beside its other builds).
"$cargo" fuzz build --sanitizer none || exit 1
[ "${1:-}" = --build-only ] && exit 0
targets=("$@")
[ ${#targets[@]} -gt 0 ] || { echo "usage: scripts/fuzz.sh TARGET... | --build-only" >&2; exit 2; }
declare -A pid
for t in "${targets[@]}"; do
    mkdir -p "fuzz/target/corpus/$t"
    "$cargo" fuzz run --sanitizer none "$t" "fuzz/target/corpus/$t" "fuzz/corpus/$t" -- \
        -max_total_time="$seconds" -max_len=8192 -print_final_stats=1 > "fuzz/target/$t.log" 2>&1 &
    pid[$t]=$!
done
failed=()
for t in "${targets[@]}"; do
    if wait "${pid[$t]}"; then
        echo "== $t: no failure in ${seconds} s"
        tail -n 12 "fuzz/target/$t.log"
    else
        failed+=("$t")
        echo "== $t FAILED (fuzz/target/$t.log; the input is in fuzz/artifacts/$t/):"
        tail -n 60 "fuzz/target/$t.log"
    fi
done
[ ${#failed[@]} -eq 0 ] || { echo "fuzz targets failed: ${failed[*]}"; exit 1; }
