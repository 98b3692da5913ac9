#!/usr/bin/env bash
# Memory under long mixed load (issue 32), as a benchmark: one `pedcast serve` (defaults, every shipped model)
# under REST typical and crowded scenes (wrk), gRPC unary `Predict` and a `PredictStream` (examples/grpc_load) and
# the V2 infer route (wrk) at once, for SOAK_SECONDS, first with nothing scraping /metrics, then on a fresh server
# with /metrics scraped every SCRAPE_S. RSS is read every SAMPLE_S; the curve and the fitted slope (least squares
# after the first minute, in bytes per second and per request) go to bench/soak.md.
#
#   scripts/soak.sh                         # make soak builds first; 2 x 10 minutes
#   SOAK_SECONDS=120 OUT=/tmp/soak.md scripts/soak.sh
#   BEFORE_BIN=/path/to/old/pedcast scripts/soak.sh   # a third phase first: that build, nothing scraping
#
# Needs: target/release/pedcast (make build), wrk, jq, ../shared/bench/scenes (typical, crowded).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/bench/lib.sh

SHARED="${SHARED:-../shared/bench}"
SOAK_SECONDS="${SOAK_SECONDS:-600}"
SAMPLE_S="${SAMPLE_S:-10}"
SCRAPE_S="${SCRAPE_S:-5}"
OUT="${OUT:-bench/soak.md}"
BIN="${BIN:-target/release/pedcast}"
BEFORE_BIN="${BEFORE_BIN:-}"

command -v wrk >/dev/null || { echo "wrk is missing: apt-get install -y wrk" >&2; exit 1; }
command -v jq >/dev/null || { echo "jq is missing: apt-get install -y jq" >&2; exit 1; }
[[ -f "$SHARED/scenes/typical.json" ]] || { echo "no $SHARED/scenes" >&2; exit 1; }
cargo build -q --release --example grpc_load
cargo build -q --example v2_body

WORK="$(mktemp -d)"
PIDS=()
cleanup() { for p in "${PIDS[@]}"; do kill "$p" 2>/dev/null || true; done; }
trap cleanup EXIT

# phase NAME SCRAPE(0|1) BINARY: one server, the mixed load, RSS samples in $WORK/NAME.csv, totals in
# $WORK/NAME.totals.
phase() {
    local name=$1 scrape=$2 binary=$3 http grpc model k t0 now pid
    http="$(bench_free_port)" grpc="$(bench_free_port)"
    "$binary" serve --http-addr "127.0.0.1:$http" --grpc-addr "127.0.0.1:$grpc" >"$WORK/$name.log" 2>&1 &
    pid=$!
    PIDS+=("$pid")
    bench_wait_ready "http://127.0.0.1:$http/readyz" 120 || { cat "$WORK/$name.log" >&2; exit 1; }
    model="$(curl -sf "http://127.0.0.1:$http/v1/models" | jq -r '.default')"
    k="$(curl -sf "http://127.0.0.1:$http/v2/models/$model" | jq -r '.inputs[] | select(.name == "noise") | .shape[-1]')"
    target/debug/examples/v2_body "$SHARED/scenes/typical.json" "$k" >"$WORK/v2.json"
    local url="http://127.0.0.1:$http" d="${SOAK_SECONDS}s"
    BODY="$SHARED/scenes/typical.json" wrk -t1 -c4 -d"$d" --timeout 60s -s "$SHARED/post.lua" "$url" >"$WORK/$name.rest-typical.txt" 2>&1 &
    PIDS+=($!)
    BODY="$SHARED/scenes/crowded.json" wrk -t1 -c1 -d"$d" --timeout 60s -s "$SHARED/post.lua" "$url" >"$WORK/$name.rest-crowded.txt" 2>&1 &
    PIDS+=($!)
    BODY="$WORK/v2.json" V2_PATH="/v2/models/$model/infer" wrk -t1 -c2 -d"$d" --timeout 60s -s bench/v2-infer.lua "$url" >"$WORK/$name.v2.txt" 2>&1 &
    PIDS+=($!)
    for mode in unary stream; do
        target/release/examples/grpc_load --addr "http://127.0.0.1:$grpc" --scene "$SHARED/scenes/typical.json" --mode "$mode" \
            --concurrency 2 --duration "$SOAK_SECONDS" --warmup 0 --json >"$WORK/$name.grpc-$mode.json" 2>"$WORK/$name.grpc-$mode.err" &
        PIDS+=($!)
    done
    echo "t_s,rss_kb" >"$WORK/$name.csv"
    t0=$(date +%s.%N)
    while :; do
        now="$(python3 -c "import time; print(round(time.time() - $t0, 1))")"
        echo "$now,$(bench_mem_kb "$pid" VmRSS)" >>"$WORK/$name.csv"
        if ((scrape)); then
            # Scrapes in between the samples, as Prometheus would.
            local s
            for ((s = 0; s < SAMPLE_S; s += SCRAPE_S)); do curl -sf "$url/metrics" >/dev/null || true; sleep "$SCRAPE_S"; done
        else
            sleep "$SAMPLE_S"
        fi
        python3 -c "import sys, time; sys.exit(time.time() - $t0 < $SOAK_SECONDS + 2)" && break
    done
    wait "${PIDS[@]:1}" 2>/dev/null || true
    echo "$(bench_mem_kb "$pid" VmHWM)" >"$WORK/$name.hwm"
    kill "$pid"
    wait "$pid" 2>/dev/null || true
    PIDS=()
    {
        for f in rest-typical rest-crowded v2; do
            echo "$f $(bench_wrk_total "$(cat "$WORK/$name.$f.txt")") $(bench_wrk_bad "$(cat "$WORK/$name.$f.txt")")"
        done
        for mode in unary stream; do
            echo "grpc-$mode $(jq -r '"\(.requests) \(.errors)"' "$WORK/$name.grpc-$mode.json")"
        done
    } >"$WORK/$name.totals"
}

LOAD_BEFORE="$(cut -d' ' -f1-3 /proc/loadavg)"
# The tree the binary was built from, read now: the report is written 20 minutes later.
COMMIT="$(git rev-parse --short HEAD)$(git diff --quiet HEAD -- src || echo ' with uncommitted changes to src/')"
PHASES=()
if [[ -n $BEFORE_BIN ]]; then
    phase before 0 "$BEFORE_BIN"
    PHASES+=(before)
fi
phase quiet 0 "$BIN"
phase scraped 1 "$BIN"
PHASES+=(quiet scraped)

python3 - "$WORK" "$OUT" "$SOAK_SECONDS" "$SAMPLE_S" "$SCRAPE_S" "$LOAD_BEFORE" "$BIN" "$BEFORE_BIN" "$COMMIT" "${PHASES[@]}" <<'PY'
import csv, datetime, os, platform, sys
work, out, seconds, sample_s, scrape_s, load, binary, before_bin, commit, *order = sys.argv[1:]
seconds = float(seconds)
names = {"rest-typical": "REST typical (wrk -c4)", "rest-crowded": "REST crowded (wrk -c1)", "v2": "V2 infer, typical tensors (wrk -c2)",
         "grpc-unary": "gRPC unary Predict, typical (grpc_load -c2)", "grpc-stream": "gRPC PredictStream, typical (grpc_load -c2)"}
phases = {}
for phase in order:
    rows = list(csv.DictReader(open(f"{work}/{phase}.csv")))
    t = [float(r["t_s"]) for r in rows]
    rss = [int(r["rss_kb"]) * 1024 for r in rows]
    totals = {}
    for line in open(f"{work}/{phase}.totals"):
        key, n, bad = line.split()
        totals[key] = (int(n), int(bad))
    n = sum(v[0] for v in totals.values())
    fit = [(a, b) for a, b in zip(t, rss) if a >= 60.0]
    mt = sum(a for a, _ in fit) / len(fit)
    mr = sum(b for _, b in fit) / len(fit)
    slope = sum((a - mt) * (b - mr) for a, b in fit) / sum((a - mt) ** 2 for a, _ in fit)
    hwm = int(open(f"{work}/{phase}.hwm").read()) * 1024
    phases[phase] = dict(t=t, rss=rss, totals=totals, n=n, slope=slope, per_request=slope / (n / seconds), hwm=hwm)

mb = lambda b: f"{b / 1e6:.1f}"
cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), platform.processor())
with open(out, "w") as f:
    w = lambda s="": f.write(s + "\n")
    w("# Soak: memory under long mixed load")
    w()
    w(f"Written by `scripts/soak.sh` (`make soak`; SOAK_SECONDS={seconds:.0f} SAMPLE_S={sample_s} SCRAPE_S={scrape_s}) on "
      f"{datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC at `{commit}`, binary `{binary}`, on {os.cpu_count()} cores of {cpu}; "
      f"loadavg before: {load}. One `pedcast serve` with its defaults (every shipped model, the default model for every load) "
      "under all five loads at once, twice: first with nothing scraping `/metrics` (quiet), then a fresh server with "
      f"`/metrics` scraped every {scrape_s} s (scraped). RSS (`VmRSS` of `/proc/PID/status`) every {sample_s} s; the slope is "
      "a least-squares fit over the samples after the first minute (warm-up: pools, arenas and connections fill), divided "
      "by the phase's mean request rate for bytes per request."
      + (f" The phase `before` ran first, on `{before_bin}` (a build from before the fix), nothing scraping." if before_bin else ""))
    w()
    w("| | " + " | ".join(phases) + " |")
    w("|" + "---|" * (len(phases) + 1))
    for key, label in names.items():
        w(f"| {label}: answers (errors) | " + " | ".join(f"{p['totals'][key][0]:,} ({p['totals'][key][1]})" for p in phases.values()) + " |")
    w("| all answers | " + " | ".join(f"{p['n']:,}" for p in phases.values()) + " |")
    w("| RSS at 60 s → end (MB) | " + " | ".join(f"{mb(next(r for a, r in zip(p['t'], p['rss']) if a >= 60))} → {mb(p['rss'][-1])}" for p in phases.values()) + " |")
    w("| peak RSS, VmHWM (MB) | " + " | ".join(mb(p["hwm"]) for p in phases.values()) + " |")
    w("| fitted slope after 60 s (bytes/s) | " + " | ".join(f"{p['slope']:.0f}" for p in phases.values()) + " |")
    w("| fitted slope (bytes per request) | " + " | ".join(f"{p['per_request']:.2f}" for p in phases.values()) + " |")
    w()
    w("The curve (RSS in MB at each sample):")
    w()
    w("| t (s) | " + " | ".join(phases) + " |")
    w("|" + "---|" * (len(phases) + 1))
    longest = max(phases.values(), key=lambda p: len(p["t"]))
    for i, t in enumerate(longest["t"]):
        w(f"| {t:.0f} | " + " | ".join(mb(p["rss"][i]) if i < len(p["rss"]) else "" for p in phases.values()) + " |")
print(open(out).read())
PY
