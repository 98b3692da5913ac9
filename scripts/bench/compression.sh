#!/usr/bin/env bash
# What compression does to REST throughput and bytes, for one scene: pedcast (release) loaded by wrk with answers
# plain, in gzip and in zstd (Accept-Encoding), and with the body sent in gzip (Content-Encoding), each ROUNDS
# times, interleaved, in one run; and the bytes of one answer and one body in each coding, as curl counts them.
# Writes bench/compression.md.
#
#   scripts/bench/compression.sh          # MODEL=si-pvi-conv SCENE=../shared/bench/scenes/typical.json
#   MODEL=linear DURATION=5s ROUNDS=1 scripts/bench/compression.sh
#
# Needs: target/release/pedcast (make build), wrk, curl, gzip, zstd (Debian packages).
set -euo pipefail
cd "$(dirname "$0")/../.."
source scripts/bench/lib.sh

MODEL="${MODEL:-$( [[ -f models/si-pvi-conv.onnx ]] && echo si-pvi-conv || echo linear )}"
SCENE="${SCENE:-../shared/bench/scenes/typical.json}"
DURATION="${DURATION:-10s}"
CONNS="${CONNS:-32}"
THREADS="${THREADS:-2}"
ROUNDS="${ROUNDS:-2}"
PORT="${PORT:-18081}"
OUT="${OUT:-bench/compression.md}"

[[ -x target/release/pedcast ]] || { echo "build first: make build" >&2; exit 1; }
for tool in wrk curl gzip zstd; do command -v "$tool" >/dev/null || { echo "$tool is missing" >&2; exit 1; }; done
[[ -f "$SCENE" ]] || { echo "no scene $SCENE" >&2; exit 1; }

WORK="$(mktemp -d)"
PID=""
cleanup() { [[ -n "$PID" ]] && kill "$PID" 2>/dev/null || true; rm -rf "$WORK"; }
trap cleanup EXIT

bench_serve target/release/pedcast "$WORK/pedcast.log" "$PORT" 0 --default-model "$MODEL"
PID=$BENCH_PID
bench_wait_ready "http://127.0.0.1:$PORT/readyz" 60 || { cat "$WORK/pedcast.log" >&2; exit 1; }

URL="http://127.0.0.1:$PORT/v1/predict"
gzip -6 -c "$SCENE" >"$WORK/scene.json.gz"
# Bytes of one answer's body in each coding (curl writes the bytes as received: it decodes only with --compressed).
answer_bytes() { curl -s -H "Accept-Encoding: $1" --data-binary "@$SCENE" -o - "$URL" | wc -c; }
PLAIN_ANSWER=$(curl -s --data-binary "@$SCENE" -o - "$URL" | wc -c)
GZIP_ANSWER=$(answer_bytes gzip)
ZSTD_ANSWER=$(answer_bytes zstd)
PLAIN_BODY=$(wc -c <"$SCENE")
GZIP_BODY=$(wc -c <"$WORK/scene.json.gz")
# The gzip body gets the same answer as the plain one.
cmp <(curl -s --data-binary "@$SCENE" "$URL") <(curl -s -H 'Content-Encoding: gzip' --data-binary "@$WORK/scene.json.gz" "$URL")
cmp <(curl -s --data-binary "@$SCENE" "$URL") <(curl -s -H 'Accept-Encoding: zstd' --data-binary "@$SCENE" "$URL" | zstd -dc)

LOAD="$(uptime | sed 's/.*load average: //')"
STARTED="$(date -u '+%Y-%m-%d %H:%M UTC')"
run() {  # name, ACCEPT, CONTENT_ENCODING, BODY
    local line
    line=$(ACCEPT="$2" CONTENT_ENCODING="$3" BODY="$4" wrk -t"$THREADS" -c"$CONNS" -d"$DURATION" -s scripts/bench/wrk-compression.lua "$URL" | tail -1)
    echo "$1 $line" | tee -a "$WORK/runs.txt"
}
for round in $(seq 1 "$ROUNDS"); do
    run "plain" "" "" "$SCENE"
    run "gzip-answer" "gzip" "" "$SCENE"
    run "zstd-answer" "zstd" "" "$SCENE"
    run "gzip-body" "" "gzip" "$WORK/scene.json.gz"
done

python3 - "$WORK/runs.txt" "$OUT" <<PY
import json, sys, statistics
runs = {}
for line in open(sys.argv[1]):
    name, js = line.split(" ", 1)
    runs.setdefault(name, []).append(json.loads(js))
base = statistics.mean(r["rps"] for r in runs["plain"])
rows = []
for name, label in [("plain", "plain"), ("gzip-answer", "answer in gzip"), ("zstd-answer", "answer in zstd"), ("gzip-body", "body in gzip")]:
    rs = runs[name]
    rps = [r["rps"] for r in rs]
    rows.append("| %s | %s | %.1f | %.2fx | %.0f | %s | %s | %d |" % (
        label, " / ".join("%.1f" % x for x in rps), statistics.mean(rps), statistics.mean(rps) / base,
        statistics.mean(r["bytes_per_answer"] for r in rs), " / ".join("%.2f" % r["p99_ms"] for r in rs),
        " / ".join(str(r["non_2xx"]) for r in rs), sum(sum(r["errors"].values()) for r in rs)))
out = open(sys.argv[2], "w")
out.write("""# Compression: REST throughput and bytes

Written by \`scripts/bench/compression.sh\` (MODEL=$MODEL DURATION=$DURATION CONNS=$CONNS THREADS=$THREADS ROUNDS=$ROUNDS) on $STARTED,
on $(nproc) cores of $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), loadavg before the run: $LOAD.
The machine is shared (server and wrk on the same cores, other work beside them): read the ratios of this run, not
the absolute numbers.

Scene \`$SCENE\`, model \`$MODEL\`, one \`target/release/pedcast serve --default-model $MODEL\` (pool = cores);
every run \`wrk -t$THREADS -c$CONNS -d$DURATION -s scripts/bench/wrk-compression.lua http://127.0.0.1:$PORT/v1/predict\` with
\`ACCEPT\` (the \`Accept-Encoding\` header) and \`CONTENT_ENCODING\` + \`BODY\` (a body compressed by \`gzip -6\`)
as the row says; the four kinds run in turn, $ROUNDS rounds, each line of the script's output is one run.

## Bytes of one exchange

Counted by \`curl -s [-H 'Accept-Encoding: gzip|zstd'] --data-binary @SCENE -o - URL | wc -c\` (body bytes as sent)
and \`wc -c\` of the scene and of its \`gzip -6\`:

| | plain | gzip | zstd |
|---|---|---|---|
| answer body, bytes | $PLAIN_ANSWER | $GZIP_ANSWER ($(python3 -c "print('%.1f%%' % (100*$GZIP_ANSWER/$PLAIN_ANSWER))")) | $ZSTD_ANSWER ($(python3 -c "print('%.1f%%' % (100*$ZSTD_ANSWER/$PLAIN_ANSWER))")) |
| request body, bytes | $PLAIN_BODY | $GZIP_BODY ($(python3 -c "print('%.1f%%' % (100*$GZIP_BODY/$PLAIN_BODY))")) | |

## Throughput

\`bytes read per answer\` is wrk's \`summary.bytes / requests\` (status line and headers included).

| run | answers/s per round | mean answers/s | vs plain | bytes read per answer | p99 ms per round | non-2xx per round | socket errors |
|---|---|---|---|---|---|---|---|
""" + "\n".join(rows) + "\n\nThe script's raw lines (one per wrk run):\n\n\`\`\`\n" + open(sys.argv[1]).read() + "\`\`\`\n")
PY
echo "wrote $OUT"
