"""How a scene's cost grows with its size, per model family (issue 31): server CPU per answer and peak RSS.

    python3 scripts/bench/crowds.py            # writes bench/crowds.md and bench/crowds.svg

For each model and each size N (pedestrians; vehicles 20% of N), a fresh `target/release/pedcast serve` with that
model alone and the default flags answers `pedcast synth` scenes of that size (8 frames at 2.5 Hz, 20 samples),
one request at a time over REST: two first (the first large scene is timed on both sessions), then as many as take
about ROUND_S seconds, at least MIN_REQUESTS. Server CPU per answer is its utime + stime over those requests
(/proc/PID/stat) divided by them; latency is the median wall time of a request as the client saw it (the answer
is JSON of every sample: 9 MB at N = 2,000); peak RSS is the server's VmHWM after them. A full-pair model goes as
far as the default limits admit: a refused size is listed with its error code. The cost exponent is the slope of
log CPU against log N fitted over the sizes from 500 on. Nothing else should run on the machine meanwhile (the
file records the load average before the run).
"""
from __future__ import annotations

import json
import math
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target/release/pedcast"
ORT_VERSION = (ROOT / "scripts/ort-version").read_text().strip()
SIZES = (12, 50, 150, 500, 1000, 2000)
DEFAULT, SIBLING = "si-pvi-conv-vel-latent", "si-pvi-conv-vel-latent-k8"
SERVED = "default"  # a request that names no model, to a server of the default and its neighbourhood variant
MODELS = (
    (SERVED, "as served: the default, and its neighbourhood variant above 64 pedestrians (`routed_from`)"),
    ("linear", "no interactions"),
    ("si-pvi-conv-vel-latent", "full pairs (the default)"),
    ("si-pvi-conv-vel-latent-k8", "8 nearest (the default's neighbourhood variant)"),
    ("si-pvi-lstm-vel", "full pairs"),
    ("si-pvi-lstm-vel-k8", "8 nearest"),
)
FIT_FROM = 500
ROUND_S = 3.0
MIN_REQUESTS = 4
TICK = os.sysconf("SC_CLK_TCK")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmHWM")


def post(url: str, body: bytes) -> tuple[int, bytes]:
    req = urllib.request.Request(url, data=body, headers={"content-type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=120) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def inference_totals(port: int) -> tuple[float, float]:
    """(sum, count) of the server's `pedcast_inference_seconds` (the run and the forecast's assembly), all models."""
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10).read().decode()
    total = count = 0.0
    for line in text.splitlines():
        if line.startswith("pedcast_inference_seconds_sum"):
            total += float(line.split()[-1])
        elif line.startswith("pedcast_inference_seconds_count"):
            count += float(line.split()[-1])
    return total, count


def scene(n: int) -> bytes:
    out = subprocess.run([str(BINARY), "synth", "--pedestrians", str(n), "--vehicles", str(n // 5), "--seed", "1"],
                         check=True, capture_output=True).stdout
    return out


def measure(model: str, n: int, body: bytes, work: Path) -> dict:
    models = work / model
    models.mkdir(exist_ok=True)
    for name in (DEFAULT, SIBLING) if model == SERVED else (model,):
        link = models / f"{name}.onnx"
        if not link.exists():
            link.symlink_to(ROOT / "models" / f"{name}.onnx")
    port = free_port()
    env = dict(os.environ, ORT_DYLIB_PATH=os.environ.get("ORT_DYLIB_PATH",
                                                         str(ROOT / f".ort/libonnxruntime.so.{ORT_VERSION}")))
    server = subprocess.Popen([str(BINARY), "serve", "--models-dir", str(models), "--http-addr", f"127.0.0.1:{port}",
                               "--grpc-addr", f"127.0.0.1:{free_port()}"], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        for _ in range(600):
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/readyz", timeout=1)
                break
            except OSError:
                time.sleep(0.1)
        url = f"http://127.0.0.1:{port}/v1/predict"
        status, answer = post(url, body)
        if status != 200:
            return {"refused": json.loads(answer)["error"]["code"]}
        answered_by = json.loads(answer)["model"]
        post(url, body)
        walls: list[float] = []
        sum0, count0 = inference_totals(port)
        cpu0 = cpu_seconds(server.pid)
        started = time.perf_counter()
        while len(walls) < MIN_REQUESTS or time.perf_counter() - started < ROUND_S:
            t = time.perf_counter()
            status, _ = post(url, body)
            walls.append(time.perf_counter() - t)
            assert status == 200, status
        cpu = (cpu_seconds(server.pid) - cpu0) / len(walls)
        sum1, count1 = inference_totals(port)
        return {"cpu_ms": cpu * 1000, "latency_ms": statistics.median(walls) * 1000, "peak_mb": peak_rss_mb(server.pid),
                "inference_ms": (sum1 - sum0) / max(1.0, count1 - count0) * 1000, "requests": len(walls),
                "model": answered_by}
    finally:
        server.terminate()
        server.wait()


def exponent(points: list[tuple[int, float]]) -> float | None:
    """The least-squares slope of log cost against log N over the sizes from FIT_FROM on."""
    pts = [(math.log(n), math.log(c)) for n, c in points if n >= FIT_FROM]
    if len(pts) < 2:
        return None
    mx, my = statistics.fmean(x for x, _ in pts), statistics.fmean(y for _, y in pts)
    return sum((x - mx) * (y - my) for x, y in pts) / sum((x - mx) ** 2 for x, _ in pts)


def svg(results: dict[str, dict[int, dict]], fits: dict[str, float | None]) -> str:
    """Server CPU per answer against N, log-log, one line per model."""
    w, h, left, bottom, top, right = 720, 440, 70, 50, 20, 300
    xs = [math.log10(n) for n in SIZES]
    cpus = [r["cpu_ms"] for per in results.values() for r in per.values() if "cpu_ms" in r]
    lo, hi = math.floor(math.log10(min(cpus))), math.ceil(math.log10(max(cpus)))
    px = lambda v: left + (v - xs[0]) / (xs[-1] - xs[0]) * (w - left - right)
    py = lambda v: h - bottom - (v - lo) / (hi - lo) * (h - top - bottom)
    colours = ("#000000", "#555555", "#d62728", "#1f77b4", "#ff7f0e", "#2ca02c")
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="12">',
           f'<rect width="{w}" height="{h}" fill="white"/>']
    for d in range(lo, hi + 1):
        y = py(d)
        out.append(f'<line x1="{left}" y1="{y:.1f}" x2="{w - right}" y2="{y:.1f}" stroke="#ddd"/>')
        out.append(f'<text x="{left - 6}" y="{y + 4:.1f}" text-anchor="end">{10 ** d:g} ms</text>')
    for n, x in zip(SIZES, xs, strict=True):
        out.append(f'<line x1="{px(x):.1f}" y1="{top}" x2="{px(x):.1f}" y2="{h - bottom}" stroke="#eee"/>')
        out.append(f'<text x="{px(x):.1f}" y="{h - bottom + 16}" text-anchor="middle">{n}</text>')
    out.append(f'<text x="{(left + w - right) / 2}" y="{h - 12}" text-anchor="middle">pedestrians N (vehicles N/5), '
               f'log scale</text>')
    out.append(f'<text x="16" y="{(top + h - bottom) / 2}" transform="rotate(-90 16 {(top + h - bottom) / 2})" '
               f'text-anchor="middle">server CPU per answer, log scale</text>')
    for i, (model, per) in enumerate(results.items()):
        pts = [(px(math.log10(n)), py(math.log10(r["cpu_ms"]))) for n, r in sorted(per.items()) if "cpu_ms" in r]
        colour = colours[i % len(colours)]
        out.append(f'<polyline fill="none" stroke="{colour}" stroke-width="2" points="'
                   + " ".join(f"{x:.1f},{y:.1f}" for x, y in pts) + '"/>')
        out += [f'<circle cx="{x:.1f}" cy="{y:.1f}" r="3" fill="{colour}"/>' for x, y in pts]
        fit = fits[model]
        label = model + (f" (exponent {fit:.2f})" if fit is not None else "")
        ly = top + 18 * i + 10
        out.append(f'<line x1="{w - right + 14}" y1="{ly - 4}" x2="{w - right + 34}" y2="{ly - 4}" stroke="{colour}" '
                   f'stroke-width="2"/><text x="{w - right + 40}" y="{ly}">{label}</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


def main() -> int:
    if not BINARY.exists():
        print("build first: cargo build --release", file=sys.stderr)
        return 1
    load = Path("/proc/loadavg").read_text().split()[:3]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                            check=True).stdout
    bodies = {n: scene(n) for n in SIZES}
    largest = json.loads(bodies[SIZES[-1]])
    modes_only = json.dumps(largest | {"output": {"samples": False, "modes": 6}}).encode()
    results: dict[str, dict[int, dict]] = {}
    with tempfile.TemporaryDirectory() as work:
        for model, _ in MODELS:
            results[model] = {}
            for n in SIZES:
                results[model][n] = measure(model, n, bodies[n], Path(work))
                print(model, n, results[model][n], flush=True)
        modes = measure(SERVED, SIZES[-1], modes_only, Path(work))
        print(SERVED, SIZES[-1], "modes only", modes, flush=True)
    fits = {model: exponent([(n, r["cpu_ms"]) for n, r in per.items() if "cpu_ms" in r])
            for model, per in results.items()}
    run_fits = {model: exponent([(n, r["inference_ms"]) for n, r in per.items() if "cpu_ms" in r])
                for model, per in results.items()}
    about = (f"`python3 scripts/bench/crowds.py` at {commit.strip()} (this machine: {os.cpu_count()} cores; load "
             f"average before the run {' '.join(load)}). One server per model, default flags, one request at a "
             f"time; scenes of `pedcast synth --pedestrians N --vehicles N/5`, 20 samples. CPU: server CPU per "
             f"answer (ms); run: the server's own `pedcast_inference_seconds` per answer (ms: the ONNX Runtime run, on "
             f"both cores for a large scene, and the forecast's assembly); latency: median per request as the client "
             f"saw it (ms, JSON of every sample); peak: the server's peak RSS (MB). Exponents: slopes of log CPU and "
             f"of log run against log N from N = {FIT_FROM} on.")
    lines = ["# How cost grows with the scene", "", about, "", "![cost against N](crowds.svg)", "",
             "| model | interactions | " + " | ".join(f"N = {n}" for n in SIZES) + " | exponent CPU / run |",
             "|---|---|" + "---|" * len(SIZES) + "---|"]
    for model, what in MODELS:
        cells = []
        for n in SIZES:
            r = results[model][n]
            by = f" (by `{r['model']}`)" if model == SERVED and "model" in r else ""
            cells.append(f"refused: `{r['refused']}`" if "refused" in r else
                         f"{r['cpu_ms']:.1f} CPU, {r['inference_ms']:.1f} run, {r['latency_ms']:.1f} latency, "
                         f"{r['peak_mb']:.0f} MB{by}")
        fit, run_fit = fits[model], run_fits[model]
        slopes = "—" if fit is None or run_fit is None else f"{fit:.2f} / {run_fit:.2f}"
        lines.append(f"| `{model}` | {what} | " + " | ".join(cells) + f" | {slopes} |")
    lines += ["", (f"The same largest scene ({SIZES[-1]} pedestrians, {SIZES[-1] // 5} vehicles) naming no model, "
                   f"with `output: {{samples: false, modes: 6}}`: {modes['cpu_ms']:.1f} ms CPU, "
                   f"{modes['inference_ms']:.1f} ms run, {modes['latency_ms']:.1f} ms latency, "
                   f"{modes['peak_mb']:.0f} MB peak (by `{modes.get('model')}`).")]
    (ROOT / "bench/crowds.md").write_text("\n".join(lines) + "\n")
    (ROOT / "bench/crowds.svg").write_text(svg(results, fits))
    print("wrote bench/crowds.md and bench/crowds.svg")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
