#!/usr/bin/env bash
# Where the server's CPU goes under load: `perf record` on `target/release/pedcast serve` while wrk posts one scene,
# then the share of each library and of the service's own stages (inclusive, from DWARF call graphs). Prints a
# Markdown section (bench/results.md, "Where the CPU goes", is this script's output).
#
#   scripts/profile.sh                         # MODEL=si-pvi-conv SCENE=typical FLAGS="" SECONDS_=8
#   FLAGS="--batch-max-scenes 8" scripts/profile.sh
#   BODY=modes.json scripts/profile.sh         # another body than the scene's (e.g. one asking for modes only)
#
# Needs perf (Debian package linux-perf) and wrk.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench/lib.sh

SHARED="${SHARED:-../shared/bench}"
MODEL="${MODEL:-si-pvi-conv}"
SCENE="${SCENE:-typical}"
FLAGS="${FLAGS:-}"
SECONDS_="${SECONDS_:-8}"
BODY="${BODY:-$SHARED/scenes/$SCENE.json}"
command -v perf >/dev/null || { echo "perf is missing: apt-get install -y linux-perf" >&2; exit 1; }

DATA="$(mktemp -d)"
PORT="$(bench_free_port)"
# shellcheck disable=SC2086
bench_serve target/release/pedcast "$DATA/server.log" "$PORT" 0 --default-model "$MODEL" $FLAGS
PID=$BENCH_PID
trap 'kill $PID 2>/dev/null || true' EXIT
bench_wait_ready "http://127.0.0.1:$PORT/readyz" 60 || { echo "pedcast did not get ready:" >&2; cat "$DATA/server.log" >&2; exit 1; }
BODY="$BODY" wrk -t2 -c32 -d"$((SECONDS_ + 4))s" -s "$SHARED/post.lua" "http://127.0.0.1:$PORT" >/dev/null 2>&1 &
WRK=$!
sleep 2
perf record -q -F 499 --call-graph dwarf,16384 -p "$PID" -o "$DATA/perf.data" -- sleep "$SECONDS_" 2>/dev/null
wait "$WRK"
# One report of inclusive shares per symbol (unwinding the DWARF stacks is the slow part: once).
perf report -i "$DATA/perf.data" --children --sort sym -g none 2>/dev/null >"$DATA/children.txt"
share() { # inclusive share of the samples whose stack holds a symbol matching $1
    awk -v pat="$1" '$0 ~ pat { gsub(/%/, "", $1); if ($1 + 0 > best) best = $1 + 0 } END { printf "%.1f", best }' "$DATA/children.txt"
}
echo "## Where the CPU goes"
echo
echo "\`scripts/profile.sh\` (MODEL=$MODEL SCENE=$SCENE FLAGS=\"$FLAGS\"): \`perf record -F 499 --call-graph dwarf\` on the server for"
echo "${SECONDS_} s under \`wrk -t2 -c32\` with \`$BODY\`, $(date -u '+%Y-%m-%d %H:%M UTC'), commit $(git rev-parse --short HEAD)."
echo
echo "By library (self time):"
echo
echo "| library | share of the server's CPU |"
echo "|---|---|"
perf report -i "$DATA/perf.data" --no-children --sort dso -g none 2>/dev/null | awk '/%/ && $1+0 >= 0.5 { printf "| %s | %s |\n", $2, $1 }'
echo
echo "By stage (inclusive: a stage's own code and what it calls):"
echo
echo "| stage | share |"
echo "|---|---|"
echo "| ONNX Runtime run (\`Engine::run_until\`) | $(share 'as pedcast::engine::Engine>::run_until')% |"
echo "| noise (\`sampling::noise\`) | $(share 'pedcast::sampling::noise')% |"
echo "| forecast assembly (\`predict::infer::assemble\`) | $(share 'pedcast::predict::infer::assemble')% |"
echo "| of it, modes and Gaussians (\`modes::reduce\`, \`modes::gaussians\`) | $(share 'pedcast::modes::reduce') + $(share 'pedcast::modes::gaussians')% |"
echo "| JSON answer (\`json::forecast\`) | $(share 'pedcast::json::forecast')% |"
echo "| JSON request (\`json::parse\`) | $(share 'pedcast::json::parse')% |"
echo "| validation (\`validate::validate\`) | $(share 'pedcast::validate::validate')% |"
echo "| HTTP/1 connection (hyper dispatcher, reads and writes) | $(share 'hyper::proto::h1::dispatch::Dispatcher<D,Bs,I,T>::poll_catch')% |"
echo "| malloc and free (\`_int_malloc\`, \`_int_free\`) | $(share ' _int_malloc$') + $(share ' _int_free$')% |"
echo "| page faults (kernel) | $(share 'asm_exc_page_fault')% |"
