"""The domain-shift table of models/MODELS.md ("Domain shift: SUMO walkers"): every model the server lists, scored
online (SessionStats) on SUMO's walkers and, by the same scorer, on DUT's real ones.

For each model: `bridge.py --json --model M` (the SUMO crossing, `--seconds` simulated after the bridge's warm-up),
and a replay of the DUT validation clips (`--dut-root`, 10 Hz CSV: frame_id, agent_id, x, y, type_id) into one
session of the same options: each clip one scene, one frame per tick at 10 Hz, a forecast every 4th frame, as the
bridge asks them. Both are scored the same way (each pedestrian's forecast against the positions that followed it),
so the difference is the walkers, not the metric. The DUT clips are short (9 to 14 s), so they score fewer forecasts
than the offline evaluation's windows, and their numbers are not those of the tables above it in MODELS.md.

    .venv-sumo/bin/python clients/sumo/report.py --target 127.0.0.1:50051 --dut-root ../shared/data/dut

It prints the markdown table (and `--json FILE` writes every run's figures).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

from bridge import scores_of  # beside this file

HERE = Path(__file__).resolve().parent
DUT_VAL = ("intersection_07", "intersection_10", "roundabout_02")
FORECAST_EVERY = 4
DUT_TYPES = {"0": "pedestrian", "1": "vehicle"}


def dut_frames(path: Path) -> list[dict]:
    """A DUT clip as REST frames at 10 Hz (t = frame_id × 0.1 s), in frame order."""
    by_frame: dict[int, list[dict]] = defaultdict(list)
    with path.open(newline="") as f:
        for row in csv.DictReader(f):
            by_frame[int(row["frame_id"])].append({
                "id": row["agent_id"],
                "type": DUT_TYPES.get(row["type_id"], "other"),
                "x": float(row["x"]),
                "y": float(row["y"]),
            })
    return [{"t": round(k * 0.1, 6), "agents": by_frame[k]} for k in sorted(by_frame)]


def replay_dut(target: str, model: str, seed: int, root: Path) -> dict:
    """The DUT validation clips through one session: the online scores of `model`."""
    from pedcast_client import Client

    clips = {f"dut/{name}": dut_frames(root / f"{name}.txt") for name in DUT_VAL}
    longest = max(len(fs) for fs in clips.values())
    errors = 0
    with Client(target) as client, client.session(model=model, seed=seed) as session:
        for i in range(longest):
            frames = {scene: fs[i] for scene, fs in clips.items() if i < len(fs)}
            ask = {scene for scene in frames if (i + 1) % FORECAST_EVERY == 0}
            answers = session.tick(frames, forecast=ask or False)
            errors += sum(1 for a in answers.values() if a.kind == "error")
        stats = session.stats()
    scores = scores_of(stats)
    if errors or len(scores) != 1:
        raise SystemExit(f"DUT replay on {model}: {errors} errors, scores {scores}")
    return scores[0]


def run_bridge(target: str, model: str, seed: int, seconds: float) -> dict:
    cmd = [sys.executable, str(HERE / "bridge.py"), "--target", target, "--model", model, "--seed", str(seed),
           "--seconds", str(seconds), "--json"]
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout}{proc.stderr}")
    return json.loads(proc.stdout)


def cells(m: dict) -> str:
    return (f"{m['scored']} | {m['min_ade']:.3f} / {m['min_fde']:.3f} | {m['mean_ade']:.3f} | "
            f"{100 * m['miss_rate']:.1f}% | {100 * m['coverage_90']:.1f}%")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--target", default="127.0.0.1:50051", help="pedcast's gRPC address, host:port")
    p.add_argument("--dut-root", type=Path, default=HERE.parents[1].parent / "shared" / "data" / "dut",
                   help="the DUT clips (default ../shared/data/dut beside the repository)")
    p.add_argument("--seconds", type=float, default=120.0, help="simulated seconds per SUMO run (default 120)")
    p.add_argument("--seed", type=int, default=1, help="SUMO's seed and the sessions' base seed (default 1)")
    p.add_argument("--models", default=None, help="comma-separated models (default: every model listed)")
    p.add_argument("--json", type=Path, default=None, help="also write every run's figures to this file")
    args = p.parse_args(argv)
    from pedcast_client import Client

    with Client(args.target) as client:
        names = [m.name for m in client.models()]
    if args.models:
        names = [n for n in args.models.split(",") if n]
    runs = []
    for name in names:
        sumo = run_bridge(args.target, name, args.seed, args.seconds)
        dut = replay_dut(args.target, name, args.seed, args.dut_root)
        runs.append({"model": name, "sumo": sumo, "dut": dut})
        print(f"{name}: SUMO min_ade {sumo['scores'][0]['min_ade']:.3f}, DUT val {dut['min_ade']:.3f}", file=sys.stderr)
    first = runs[0]["sumo"] if runs else {}
    print(f"SUMO: {args.seconds:g} simulated s after {first.get('warmup_s', 0):g} s of warm-up, seed {args.seed}, "
          f"{first.get('pedestrians_mean')} pedestrians present on average (max {first.get('pedestrians_max')}); "
          f"DUT val: {', '.join(DUT_VAL)} replayed at 10 Hz. Forecasts every 0.4 s, 20 samples, scored online.")
    print()
    print("| model | SUMO scored | SUMO min ADE / FDE | SUMO mean ADE | SUMO miss rate | SUMO coverage 90% "
          "| DUT val scored | DUT val min ADE / FDE | DUT val mean ADE | DUT val miss rate | DUT val coverage 90% "
          "| min ADE SUMO / DUT |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in runs:
        s, d = r["sumo"]["scores"][0], r["dut"]
        ratio = s["min_ade"] / d["min_ade"] if d["min_ade"] > 0 else float("nan")
        print(f"| `{r['model']}` | {cells(s)} | {cells(d)} | {ratio:.2f} |")
    if args.json:
        args.json.write_text(json.dumps(runs, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
