#!/usr/bin/env python3
"""The "Modes" tables of models/MODELS.md, from `pedcast eval --modes 6` (the service's own path, `src/modes.rs`).

1. The choice of reduction: every candidate on DUT select with the default model, scored by brier-minFDE_6.
2. Every shipped model on DUT val with the served reduction: minADE_6, minFDE_6, miss rate and brier-minFDE_6,
   beside best-of-20 ADE and FDE (what the reduction to 6 modes costs); and the calibration of its probabilities
   (the expected calibration error over 10 bins of the event "this mode ends closest"), raw shares against the
   model's calibration (its temperature T and distance weight w: src/modes.rs, `calibrated`), over several draws
   of the samples (--draws, seeds 0 ..), whose reliability diagrams add up.

    python3 scripts/modes_report.py [--bin target/release/pedcast] [--data ../shared/data/dut] [--write models/MODELS.md]
    python3 scripts/modes_report.py --fit [--only MODEL ...]

--fit fits each model's T and w on DUT select instead into training/pedcast_train/mode_calibration.json: of the
grid points that raise the log loss of the mode that ends closest on none of select's three clips (each clip's
log loss the mean over --draws draws), the one of lowest log loss over select; `python -m pedcast_train.temperatures --models
../models` (from training/) then writes them into the files. With --write, the tables replace the block between
`<!-- BEGIN GENERATED: modes -->` and `<!-- END GENERATED: modes -->`, under the exact command that made them.
Progress goes to stderr.
"""

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
VAL = "intersection_07,intersection_10,roundabout_02"
SELECT = "intersection_06,intersection_11,roundabout_11"
CANDIDATES = ["kmeans", "nms:0.5", "nms:1", "nms:1.25", "nms:1.5", "nms:1.75", "nms:2", "nms:2.5", "nms:3"]
SERVED = "nms:1.5"
GRID = [round(0.5 + 0.05 * i, 2) for i in range(51)]  # T: 0.5 .. 3.0
WEIGHTS = [round(-1.0 + 0.05 * i, 2) for i in range(25)]  # w: -1.0 .. 0.2


def evaluate(binary: str, data: str, files: str, model: str | None, reduction: str, temperatures: list[float] | None = None,
             weights: list[float] | None = None, seed: int = 0) -> dict:
    cmd = [binary, "eval", "--format", "dut", "--data", data, "--files", files, "--modes", "6", "--reduction", reduction, "--seed", str(seed)]
    cmd += ["--models-dir", str(ROOT / "models")]
    if model:
        cmd += ["--model", model]
    if temperatures:
        cmd += ["--temperatures", ",".join(str(t) for t in temperatures)]
    if weights:
        cmd += ["--distance-weights", ",".join(str(w) for w in weights)]
    started = time.monotonic()
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    report = json.loads(out.strip().splitlines()[-1])
    took = time.monotonic() - started
    print(f"  {report['model']} {reduction} on {files.split(',')[0]}…: brier-minFDE_6 {report['modes']['brier_min_fde']:.3f} ({took:.0f} s)", file=sys.stderr)
    return report


def shipped(binary: str) -> list[dict]:
    """The shipped models as `pedcast models` lists them (GET /v1/models' ModelInfo)."""
    out = subprocess.run([binary, "models", "--models-dir", str(ROOT / "models")], capture_output=True, text=True, check=True).stdout
    return json.loads(out)["models"]


def models(binary: str) -> list[str]:
    return [m["name"] for m in shipped(binary)]


def eval_val(binary: str, data: str, model: str, *extra: str) -> dict:
    """`pedcast eval`'s report of `model` on DUT val (the joint and conflicts reports read theirs this way)."""
    cmd = [binary, "eval", "--format", "dut", "--data", data, "--files", VAL, "--models-dir", str(ROOT / "models"), "--model", model, *extra]
    return json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1])


def select_log_losses(binary: str, data: str, model: str, draws: int) -> tuple[dict[str, int], dict[str, dict[tuple[float, float], float]]]:
    """Per clip of DUT select: its pedestrian-windows, and the log loss at every grid point (T, w), the mean over
    `draws` draws of the samples (seeds 0 .. draws − 1)."""
    sizes, losses = {}, {}
    for clip in SELECT.split(","):
        runs = [evaluate(binary, data, clip, model, SERVED, GRID, WEIGHTS, seed) for seed in range(draws)]
        sizes[clip] = runs[0]["pedestrians"]
        rows = zip(*(r["modes"]["calibration"][1:] for r in runs))
        losses[clip] = {(c[0]["temperature"], c[0]["distance_weight"]): sum(x["nll"] for x in c) / draws for c in rows}
    return sizes, losses


def robust_fit(sizes: dict[str, int], losses: dict[str, dict[tuple[float, float], float]]) -> tuple[float, float]:
    """The grid point of lowest log loss over select among those that raise it on none of select's clips (the raw
    shares, T 1 and w 0, always qualify); ties go to the one nearest the raw shares."""
    raw = (1.0, 0.0)
    grid = list(next(iter(losses.values())))
    harmless = [g for g in grid if all(clip[g] <= clip[raw] for clip in losses.values())]
    total = sum(sizes.values())
    pooled = lambda g: sum(sizes[c] * losses[c][g] for c in losses) / total
    return min(harmless, key=lambda g: (round(pooled(g), 6), abs(g[0] - 1.0) + abs(g[1])))


def fit(args: argparse.Namespace) -> int:
    out = ROOT / "training/pedcast_train/mode_calibration.json"
    # --only refits the models named and keeps the others' fits (the same files fit the same way again)
    fitted = json.loads(out.read_text()) if args.only else {}
    for model in args.only or models(args.bin):
        sizes, losses = select_log_losses(args.bin, args.data, model, args.draws)
        t, w = robust_fit(sizes, losses)
        fitted[model] = {"temperature": t, "distance_weight": w}
        per_clip = ", ".join(f"{c} {losses[c][(t, w)]:.4f} (raw {losses[c][(1.0, 0.0)]:.4f})" for c in losses)
        print(f"{model}: T = {t:g}, w = {w:g}; log loss by select clip {per_clip}", file=sys.stderr)
    out.write_text(json.dumps(fitted, indent=2, sort_keys=True) + "\n")
    print(f"wrote {out.relative_to(ROOT)}", file=sys.stderr)
    return 0


def pooled_ece(rows: list[dict]) -> float:
    """The ECE of several runs' reliability diagrams added up (`pedcast eval` reports each run's bins)."""
    bins = [[sum(r["bins"][i][k] for r in rows) for k in ("modes", "probability_sum", "closest")] for i in range(10)]
    total = sum(b[0] for b in bins)
    return sum(n / total * abs(p / n - hits / n) for n, p, hits in bins if n)


def calibration_over_draws(binary: str, data: str, first: dict, reduction: str, draws: int) -> dict:
    """ECE and log loss on DUT val at the raw shares and at the model's calibration, over `draws` draws of the
    samples (seeds 0 .. draws − 1, the bins added up; `first` is seed 0's report), and in how many single draws the
    calibrated ECE was the lower. One draw's ECE moves by about as much from seed to seed as raw and calibrated
    differ (MODELS.md, "Modes")."""
    runs = [first] + [evaluate(binary, data, VAL, first["model"], reduction, [1.0], None, seed) for seed in range(1, draws)]
    own, raw = [r["modes"]["calibration"][0] for r in runs], [r["modes"]["calibration"][1] for r in runs]
    return {
        "ece": (pooled_ece(raw), pooled_ece(own)),
        "nll": (sum(c["nll"] for c in raw) / draws, sum(c["nll"] for c in own) / draws),
        "lower_in": sum(o["ece"] < r["ece"] for o, r in zip(own, raw)),
    }


def report(args: argparse.Namespace) -> int:
    print("reductions on DUT select, default model:", file=sys.stderr)
    choice = [evaluate(args.bin, args.data, SELECT, None, r) for r in CANDIDATES]
    best = min(choice, key=lambda r: r["modes"]["brier_min_fde"])
    first = choice[0]
    lines = [
        f"Reductions of the default model's 20 samples to at most 6 modes, on DUT select ({first['pedestrians']:,} pedestrian-windows;"
        + f" best-of-20 ADE / FDE {first['ade']:.3f} / {first['fde']:.3f}; probabilities at the model's temperature):",
        "",
        "| reduction | modes per pedestrian | minADE_6 | minFDE_6 | miss rate (> 2 m) | brier-minFDE_6 |",
        "|---|---|---|---|---|---|",
    ]
    for name, r in zip(CANDIDATES, choice):
        m = r["modes"]
        mark = " (served)" if r is best else ""
        lines.append(f"| `{name}`{mark} | {m['modes_per_pedestrian']:.2f} | {m['min_ade']:.3f} | {m['min_fde']:.3f} | {m['miss_rate']:.3f} | {m['brier_min_fde']:.3f} |")
    lines += [
        "",
        "Every shipped model on DUT val with the served reduction, its probabilities by its calibration (T and w, fitted on"
        + " DUT select). The scores are one draw of the samples (seed 0). ECE, the expected calibration error over 10"
        + ' equal-width bins of the event "this mode ends closest", and log loss, the mean negative log probability of that'
        + f" mode, are over {args.draws} draws (seeds 0 to {args.draws - 1}: the draws' reliability diagrams added up), with"
        + " the number of single draws in which the calibrated ECE was the lower:",
        "",
        "| model | best-of-20 ADE / FDE | minADE_6 | minFDE_6 | minFDE_6 / best-of-20 FDE | miss rate (> 2 m) | brier-minFDE_6 | modes per pedestrian | T | w"
        + f" | ECE, raw shares | ECE, calibrated | calibrated lower, of {args.draws} draws | log loss, raw | log loss, calibrated |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    served = CANDIDATES[choice.index(best)]
    print(f"every model on DUT val with {served}:", file=sys.stderr)
    for model in models(args.bin):
        r = evaluate(args.bin, args.data, VAL, model, served, [1.0])
        m = r["modes"]
        c = calibration_over_draws(args.bin, args.data, r, served, args.draws)
        lines.append(
            f"| `{model}` | {r['ade']:.3f} / {r['fde']:.3f} | {m['min_ade']:.3f} | {m['min_fde']:.3f} | {m['min_fde'] / r['fde']:.2f}× | {m['miss_rate']:.3f}"
            + f" | {m['brier_min_fde']:.3f} | {m['modes_per_pedestrian']:.2f} | {m['temperature']:g} | {m['distance_weight']:g}"
            + f" | {c['ece'][0]:.6f} | {c['ece'][1]:.6f} | {c['lower_in']} | {c['nll'][0]:.4f} | {c['nll'][1]:.4f} |"
        )
    table = "\n".join(lines)
    print(table)
    if args.write:
        write_generated(args.write, "modes", "python3 scripts/modes_report.py --write models/MODELS.md", table)
    return 0


def record_checks(kind: str, figures: dict[str, tuple[str, dict]]) -> None:
    """`figures[model] = (file version, {...})` as `kind` of each model's entry in models/checks.json, which the
    service shows as `checked_on_val` in GET /v1/models for that version only (src/engine/checks.rs): an entry of
    another version is replaced, with whatever else it held."""
    path = ROOT / "models" / "checks.json"
    doc = json.loads(path.read_text()) if path.exists() else {"models": {}}
    for model, (version, values) in sorted(figures.items()):
        entry = doc["models"].get(model, {})
        if entry.get("version") != version:
            entry = {"version": version, "checked_on": "dut val"}
        doc["models"][model] = entry | {kind: values}
    path.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")


def write_generated(path: Path, block: str, command: str, table: str) -> None:
    """`table` in place of the block between `<!-- BEGIN GENERATED: block -->` and `<!-- END GENERATED: block -->`
    of `path`, under the exact command that made it (scripts/joint_report.py writes its block with this too)."""
    begin, end = f"<!-- BEGIN GENERATED: {block} -->", f"<!-- END GENERATED: {block} -->"
    text = path.read_text()
    start, stop = text.index(begin), text.index(end)
    path.write_text(text[: start + len(begin)] + f"\n`{command}` printed:\n\n" + table + "\n" + text[stop:])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=str(ROOT / "target/release/pedcast"))
    ap.add_argument("--data", default=str(ROOT.parent / "shared/data/dut"))
    ap.add_argument("--write", type=Path)
    ap.add_argument("--draws", type=int, default=8, help="draws of the samples (seeds) the val calibration figures add up, and the fit averages")
    ap.add_argument("--fit", action="store_true", help="fit the temperatures on DUT select instead")
    ap.add_argument("--only", nargs="+", metavar="MODEL", help="with --fit: refit these models only, keeping the others'")
    args = ap.parse_args()
    return fit(args) if args.fit else report(args)


if __name__ == "__main__":
    sys.exit(main())
