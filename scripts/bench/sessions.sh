#!/usr/bin/env bash
# A fleet simulation's forecasts three ways (issue 28), side by side in one run: one `pedcast serve` (release build,
# the default model, batching off), SCENES scenes of 12 pedestrians and 6 vehicles with frames at 10 Hz, a forecast
# for every scene every 4th tick, TICKS ticks, through examples/fleet_session as fast as the answers allow (at most
# 128 forecasts unanswered):
#   a Session sent one compact frame per scene per tick;
#   PredictStream sent the whole window at 10 Hz (29 frames) per forecast;
#   PredictStream sent the 8 frames at the model's 2.5 Hz steps per forecast;
# ROUNDS times in turn, with the same seeds (the session's derivation), so that every mode answers the same
# forecasts. Request bytes per tick: protobuf plus gRPC's 5-byte framing, over every tick of the run. Server CPU
# per forecast: its utime + stime over a run (/proc/PID/stat) / the forecasts answered. Writes OUT.
#
#   scripts/bench/sessions.sh            # (SCENES=64 TICKS=400 ROUNDS=2 OUT=bench/sessions.md)
set -euo pipefail
cd "$(dirname "$0")/../.."
source scripts/bench/lib.sh

SCENES="${SCENES:-64}"
TICKS="${TICKS:-400}"
ROUNDS="${ROUNDS:-2}"
OUT="${OUT:-bench/sessions.md}"
[[ -x target/release/pedcast && -x target/release/examples/fleet_session ]] || { echo "build first: cargo build --release --example fleet_session" >&2; exit 1; }
TICK="$(getconf CLK_TCK)"
WORK="$(mktemp -d)"
trap 'kill "${PID:-}" 2>/dev/null || true; rm -rf "$WORK"' EXIT

HTTP="$(bench_free_port)"; GRPC="$(bench_free_port)"
target/release/pedcast serve --http-addr "127.0.0.1:$HTTP" --grpc-addr "127.0.0.1:$GRPC" --models-dir models \
    --ort-lib ".ort/libonnxruntime.so.$(cat scripts/ort-version)" >"$WORK/server.log" 2>&1 &
PID=$!
bench_wait_ready "http://127.0.0.1:$HTTP/readyz" 60 || { echo "pedcast did not get ready" >&2; exit 1; }
MODEL="$(curl -s "http://127.0.0.1:$HTTP/v1/models" | python3 -c 'import json,sys; print(json.load(sys.stdin)["default"])')"

MODES="session stream-full stream-sparse"
declare -A CPU RATE P99 BYTES FORECASTS
for r in $(seq 1 "$ROUNDS"); do
    for mode in $MODES; do
        before="$(bench_cpu_ticks "$PID")"
        out="$(target/release/examples/fleet_session --addr "http://127.0.0.1:$GRPC" --mode "$mode" --scenes "$SCENES" --ticks "$TICKS" --digests "$WORK/$mode.$r")"
        after="$(bench_cpu_ticks "$PID")"
        read -r forecasts rate p99 bytes lost errors < <(python3 -c 'import json,sys; j=json.loads(sys.argv[1]); print(j["forecasts"], j["forecasts_per_s"], j["p99_ms"], j["request_bytes_per_tick"], j["lost"], j["errors"])' "$out")
        [[ $lost == 0 && $errors == 0 ]] || { echo "$mode: $out" >&2; exit 1; }
        cpu="$(python3 -c "print(round(($after - $before) * 1e6 / $TICK / max($forecasts, 1), 1))")"
        CPU[$mode]="${CPU[$mode]:-} $cpu"; RATE[$mode]="${RATE[$mode]:-} $(printf '%.0f' "$rate")"; P99[$mode]="${P99[$mode]:-} $(printf '%.1f' "$p99")"
        BYTES[$mode]="$(printf '%.0f' "$bytes")"; FORECASTS[$mode]="$forecasts"
        echo "round $r $mode: $forecasts forecasts, $cpu µs CPU each, $(printf '%.0f' "$rate")/s, p99 $(printf '%.1f' "$p99") ms, $(printf '%.0f' "$bytes") B/tick" >&2
    done
done
kill "$PID"; wait "$PID" 2>/dev/null || true; PID=""
same="yes"
for mode in $MODES; do for r in $(seq 1 "$ROUNDS"); do cmp -s "$WORK/session.1" "$WORK/$mode.$r" || same="no"; done; done

best() { printf '%s\n' $1 | sort -g | head -n1; }
{
    echo "# A fleet simulation's forecasts: a session against PredictStream"
    echo
    echo "Written by \`scripts/bench/sessions.sh\` (SCENES=$SCENES TICKS=$TICKS ROUNDS=$ROUNDS) on $(date -u '+%Y-%m-%d %H:%M UTC'), at commit"
    echo "$(git rev-parse --short HEAD)$(git diff --quiet HEAD -- src examples || echo ' with local changes'), on $(nproc) cores; one server, the default model ($MODEL), batching"
    echo "off; $SCENES scenes of 12 pedestrians and 6 vehicles, frames at 10 Hz, a forecast per scene every 4th tick, $TICKS ticks, sent by"
    echo "\`examples/fleet_session\` as fast as the answers allow (at most 128 unanswered). Request bytes per tick: over every tick of a"
    echo "run (PredictStream sends nothing in the first 2.8 s, a session its frames). CPU per forecast: the server's utime + stime over"
    echo "a run / its ${FORECASTS[session]} forecasts, one figure per round (the modes take turns). Every mode's answers were the same bytes in every"
    echo "round (FNV-1a digests of each forecast compared): $same."
    echo
    echo "| sent as | request bytes per tick | vs. the session | server CPU µs per forecast, by round | best vs. 2.5 Hz PredictStream | forecasts/s, by round | p99 ms, by round |"
    echo "|---|---|---|---|---|---|---|"
    for mode in $MODES; do
        case $mode in session) name="Session, one compact frame per scene per tick";; stream-full) name="PredictStream, 29 frames at 10 Hz";; stream-sparse) name="PredictStream, 8 frames at 2.5 Hz";; esac
        echo "| $name | ${BYTES[$mode]} | $(python3 -c "print('%.1fx' % (${BYTES[$mode]} / ${BYTES[session]}))") | $(echo ${CPU[$mode]} | sed 's/ /, /g') | $(python3 -c "print('%.3fx' % ($(best "${CPU[$mode]}") / $(best "${CPU[stream-sparse]}")))") | $(echo ${RATE[$mode]} | sed 's/ /, /g') | $(echo ${P99[$mode]} | sed 's/ /, /g') |"
    done
} >"$OUT"
cat "$OUT"
