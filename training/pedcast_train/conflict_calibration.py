"""Calibrated conflict probabilities (issue 43, item 3). The service answers a conflict's `probability` and
`per_step` as a monotone map of the raw sample shares (`sample_share`: the share of the samples inside the vehicle's
footprint at some step; `sample_share_per_step`: at each step), the map read from the file's metadata key
`pedcast.conflict_calibration` (src/conflicts.rs, `Calibration`). Two maps per model: one for the share at some
step against whether the pedestrian's true future came inside the footprint at some step, one for the share at a
step against whether it was inside at that step (the 12 steps pooled).

The cases are `pedcast eval`'s (metrics.Totals.add_conflicts): on DUT select, every vehicle observed at t0 whose
true future covers the 12 steps, sent as its own plan, against every pedestrian, at the default footprint and margin.
Each map is isotonic (pool-adjacent-violators over the share's levels, each level's rate shrunk towards the overall
rate by SHRINK cases, so that no level of few cases says 0 or 1) or logistic (Platt scaling of the logit of the
share); the method of the lower Brier over select's cases, each of BLOCKS runs of them predicted by the map fitted
on the others, is fitted on all of select and stored, at the shares 0, 1/20, ..., 1 (the service interpolates
linearly between them).
Nothing here reads DUT val: the val figures are `scripts/conflicts_report.py`'s.

    python -m pedcast_train.conflict_calibration --fit --models ../models    # fit on select: conflict_calibration.json
    python -m pedcast_train.conflict_calibration --write --models ../models  # into the shipped files, in place
    python -m pedcast_train.conflict_calibration --clips --models ../models --only MODEL  # select's clips, case counts

A fit is of one file's weights: export.py writes none into a new export, which answers raw shares until fitted.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from . import data, temperatures
from .evaluate import NUM_SAMPLES, onnx_predictor, protocol_totals

FILE = Path(__file__).with_name("conflict_calibration.json")
KEY = "pedcast.conflict_calibration"
KNOTS = np.linspace(0.0, 1.0, NUM_SAMPLES + 1)  # the shares 20 samples can give
METHODS = ("isotonic", "logistic")
SHRINK = 2.0  # pseudo-cases of the overall rate added to each isotonic level
BLOCKS = 5  # held-out runs of select's cases that choose the method


def load() -> dict[str, dict]:
    """The fitted calibrations by model name; none before a fit."""
    return json.loads(FILE.read_text()) if FILE.exists() else {}


def levels(shares: np.ndarray, outcomes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cases, positives) at each knot, each share counted at its nearest knot."""
    at = np.clip(np.rint(shares * NUM_SAMPLES).astype(int), 0, NUM_SAMPLES)
    return np.bincount(at, minlength=len(KNOTS)).astype(float), np.bincount(at, outcomes, len(KNOTS))


def isotonic(shares: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
    """The non-decreasing probabilities at the knots that fit the shrunk level rates best in squared error,
    weighted by the cases (pool-adjacent-violators); a knot no case is at is read between its neighbours."""
    n, pos = levels(shares, outcomes)
    rate = outcomes.mean() if len(outcomes) else 0.0
    seen = np.nonzero(n)[0]
    if len(seen) == 0:
        return np.zeros(len(KNOTS))
    blocks: list[list[float]] = []  # [weight, mean, knots in the block]
    for w, y in zip(n[seen] + SHRINK, (pos[seen] + SHRINK * rate) / (n[seen] + SHRINK), strict=True):
        blocks.append([w, y, 1])
        while len(blocks) > 1 and blocks[-2][1] > blocks[-1][1]:
            w2, y2, k2 = blocks.pop()
            w1, y1, k1 = blocks.pop()
            blocks.append([w1 + w2, (w1 * y1 + w2 * y2) / (w1 + w2), k1 + k2])
    fitted = np.concatenate([np.full(int(k), y) for _, y, k in blocks])
    return np.interp(KNOTS, KNOTS[seen], fitted)


def share_logit(shares: np.ndarray) -> np.ndarray:
    """The logit of the share, counted as in (s·S + ½) / (S + 1) so that 0 and 1 are finite."""
    q = (shares * NUM_SAMPLES + 0.5) / (NUM_SAMPLES + 1)
    return np.log(q / (1 - q))


def logistic(shares: np.ndarray, outcomes: np.ndarray) -> np.ndarray:
    """σ(a·logit(share) + b) at the knots, a and b of the least log loss (Newton's method on the level counts)."""
    n, pos = levels(shares, outcomes)
    z = share_logit(KNOTS)
    a, b = 1.0, 0.0
    for _ in range(100):
        p = 1 / (1 + np.exp(-np.clip(a * z + b, -50, 50)))
        g = np.array([((n * p - pos) * z).sum(), (n * p - pos).sum()])
        h = n * p * (1 - p)
        hess = np.array([[(h * z * z).sum(), (h * z).sum()], [(h * z).sum(), h.sum()]]) + 1e-9 * np.eye(2)
        step = np.linalg.solve(hess, g)
        a, b = a - step[0], b - step[1]
        if np.abs(step).max() < 1e-10:
            break
    if a < 0:  # a map that falls as the share rises is no calibration: the constant rate instead
        return np.full(len(KNOTS), pos.sum() / max(n.sum(), 1.0))
    return 1 / (1 + np.exp(-np.clip(a * z + b, -50, 50)))


FITS = {"isotonic": isotonic, "logistic": logistic}


def apply(knots: np.ndarray, shares: np.ndarray) -> np.ndarray:
    return np.interp(shares, KNOTS, knots)


def held_out_brier(method: str, shares: np.ndarray, outcomes: np.ndarray, blocks: int = BLOCKS) -> float:
    """The Brier over all cases, each of `blocks` contiguous runs of them (in clip and time order) predicted by the
    map fitted on the others. Not by clip: of select's three clips only one has conflicts."""
    edges = np.linspace(0, len(shares), blocks + 1).astype(int)
    errors = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        rest = np.r_[0:lo, hi:len(shares)]
        knots = FITS[method](shares[rest], outcomes[rest])
        errors.append((apply(knots, shares[lo:hi]) - outcomes[lo:hi]) ** 2)
    return float(np.concatenate(errors).mean())


def cases(path: Path, windows: list[data.Window]) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Per clip: {"any": (shares, outcomes), "step": (per-step shares, per-step outcomes), the steps pooled}."""
    predict, k, scene_k = onnx_predictor(path)
    out = {}
    for clip in sorted({w.source for w in windows}):
        totals = protocol_totals(predict, [w for w in windows if w.source == clip], k, NUM_SAMPLES, 0, 0, scene_k,
                                 conflicts=True, plans="true")
        if not totals.conflict_cases:
            continue
        steps, any_step = totals.conflict_steps, totals.conflict_cases
        out[clip] = {
            "any": (np.array([c[0] for c in any_step]), np.array([c[1] for c in any_step], float)),
            "step": (np.concatenate([s for s, _ in steps]), np.concatenate([t for _, t in steps]).astype(float)),
        }
    return out


def fit(by_clip: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]) -> dict:
    """The stored calibration: the method of the lower held-out Brier at some step, both maps fitted with it on
    every clip, and the held-out Brier of each method (the choice's evidence)."""
    pooled = {part: tuple(np.concatenate([v[part][i] for v in by_clip.values()]) for i in range(2))
              for part in ("any", "step")}
    held_out = {m: held_out_brier(m, *pooled["any"]) for m in METHODS}
    method = min(METHODS, key=lambda m: held_out[m])
    s, y = pooled["any"]
    at_some_step, per_step = FITS[method](*pooled["any"]), FITS[method](*pooled["step"])
    return {"method": method, "fitted_on": "dut select", "cases": int(len(y)), "observed_rate": float(y.mean()),
            "held_out_brier": {m: round(b, 6) for m, b in held_out.items()},
            "raw_brier": round(float(((s - y) ** 2).mean()), 6),
            "share": [round(float(x), 4) for x in KNOTS],
            "at_some_step": [round(float(p), 6) for p in at_some_step],
            "per_step": [round(float(p), 6) for p in per_step]}


def metadata_value(calibration: dict) -> str:
    """What the file's key holds: the maps and how they were made (src/conflicts.rs reads `share`, `at_some_step`
    and `per_step`)."""
    keep = ("method", "fitted_on", "cases", "share", "at_some_step", "per_step")
    return json.dumps({k: calibration[k] for k in keep}, separators=(",", ":"))


def write(models: Path, fitted: dict[str, dict]) -> None:
    """Each fitted calibration into its shipped file in place (temperatures.write_metadata)."""
    values = {name: {KEY: metadata_value(c)} for name, c in fitted.items()}
    for name, moved in temperatures.write_metadata(models, values).items():
        print(f"{name}.onnx: {KEY} ({fitted[name]['method']}; {moved} batching entries carried over)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", type=Path, required=True, help="the folder of shipped contract files")
    p.add_argument("--fit", action="store_true", help="fit every file on DUT select into conflict_calibration.json")
    p.add_argument("--write", action="store_true", help="write the fitted calibrations into the files in place")
    p.add_argument("--only", nargs="*", help="fit only these models")
    p.add_argument("--clips", action="store_true", help="print each select clip's cases and conflicts per model")
    p.add_argument("--root", type=Path, default=data.DATA_ROOT)
    args = p.parse_args(argv)
    fitted = load()
    if args.fit:
        windows = data.load("dut", "select", args.root)
        for path in sorted(args.models.glob("*.onnx")):
            if args.only and path.stem not in args.only:
                continue
            started = time.perf_counter()
            fitted[path.stem] = fit(cases(path, windows))
            # written after each: a stopped run keeps its fits
            FILE.write_text(json.dumps(fitted, indent=1, sort_keys=True) + "\n")
            c = fitted[path.stem]
            print(f"{path.stem}: {c['method']} (held-out Brier {c['held_out_brier']}, raw {c['raw_brier']}; "
                  f"{c['cases']} cases, {time.perf_counter() - started:.0f} s)", file=sys.stderr, flush=True)
    if args.clips:
        windows = data.load("dut", "select", args.root)
        for path in sorted(args.models.glob("*.onnx")):
            if not args.only or path.stem in args.only:
                for clip, v in cases(path, windows).items():
                    n, pos = levels(*v["any"])
                    top = f"{pos[-1] / n[-1]:.2f} of {int(n[-1])}" if n[-1] else "none"
                    print(f"{path.stem} {clip}: {int(n.sum())} cases, {int(pos.sum())} conflicted; at share 1: {top}")
    if args.write:
        write(args.models, fitted)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
