"""The modes' calibration (T, w) of a file that reads plans (contract v1.3), fitted on DUT select as
`scripts/modes_report.py --fit` fits every other file's, but on forecasts made with the plans a request gives.

`pedcast eval` sends every vehicle seen at t0 whose future covers the 12 steps as its own plan, its true future (for
the conflicts), and a v1.3 file reads those plans: its `--fit` would calibrate forecasts that see where the
vehicles went, where the typical request has none. This fits on onnxruntime forecasts without plans (`--plans
none`, the default) or with every vehicle's true future (`--plans true`), to see how far the plans move the fit: for
`si-pvi-conv-vel-latent-plan` both gave T 1.3, w −0.4 (`modes_report.py --fit`, the fit the file ships, 1.4 and
−0.45; this port gives the plan-blind default 1.35, −0.35 against its shipped 1.35, −0.4: its noise is torch's, not
the service's), so the plans do not move it beyond what the noise does, and the file keeps the standard fit.

The steps are `pedcast eval --modes 6`'s (src/modes.rs): the 20 samples reduced by endpoint NMS at 1.5 m
(`modes.reduce_nms`), the probability of a mode the softmax of ln(share) / T + w * ln(1 + d), d the distance from
its endpoint to the first mode's; the log loss that of the mode that ends closest, the mean over `--draws` draws of
the noise (seeds 0 ..) per select clip; of the grid points that raise it on none of select's clips, the one of
lowest log loss over select (ties to the nearest to T 1, w 0).

    python -m pedcast_train.plan_modes --onnx ../models/si-pvi-conv-vel-latent-plan.onnx [--plans none] [--write]

With --write the fit goes into mode_calibration.json (then `python -m pedcast_train.temperatures --models ../models`).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from . import data
from .contract import draw_noise
from .evaluate import EVAL_BATCH_PEDS, NUM_SAMPLES, onnx_predictor, plan_inputs
from .modes import reduce_nms
from .temperatures import FILE

GRID = [round(0.5 + 0.05 * i, 2) for i in range(51)]  # T, as scripts/modes_report.py
WEIGHTS = [round(-1.0 + 0.05 * i, 2) for i in range(25)]  # w
K = 6


def mode_rows(predictor: tuple, windows: list[data.Window], plans: str, seed: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pedestrian: its modes' log shares and ln(1 + d) [P, K] (padded: log share −inf) and which ends closest."""
    predict, k, scene_k = predictor
    g = torch.Generator().manual_seed(seed)
    logs, dists, best = [], [], []
    for group in data.batches(windows, EVAL_BATCH_PEDS, shuffle=False):
        b = data.collate(group)
        noise = draw_noise(b.ped_obs.shape[0], NUM_SAMPLES, b.ped_obs.shape[1], k, scene_k, g)
        pred = predict(b, noise, plan_inputs(b, plans)).numpy()
        for s in range(pred.shape[0]):
            for i in np.flatnonzero(b.ped_mask[s].numpy() > 0):
                traj, shares = reduce_nms(pred[s, :, i], K)
                ends = traj[:, -1]
                row_log, row_d = np.full(K, -np.inf), np.zeros(K)
                row_log[: len(shares)] = np.log(shares)
                row_d[: len(shares)] = np.log1p(np.sqrt(((ends - ends[0]) ** 2).sum(-1)))
                truth = b.ped_fut[s, i, -1].numpy().astype(np.float64)
                logs.append(row_log)
                dists.append(row_d)
                best.append(int(np.argmin(((ends - truth) ** 2).sum(-1))))
    return np.array(logs), np.array(dists), np.array(best)


def log_losses(logs: np.ndarray, dists: np.ndarray, best: np.ndarray) -> dict[tuple[float, float], float]:
    """The mean −ln p of the closest mode at every grid point (p floored at 1e-12, as src/modes.rs)."""
    out = {}
    rows = np.arange(len(best))
    for t in GRID:
        for w in WEIGHTS:
            z = logs / t + w * dists
            z = z - z.max(1, keepdims=True)
            logp = z[rows, best] - np.log(np.exp(z).sum(1))
            out[(t, w)] = float(-np.maximum(logp, np.log(1e-12)).mean())
    return out


def robust_fit(sizes: dict[str, int], losses: dict[str, dict[tuple[float, float], float]]) -> tuple[float, float]:
    """scripts/modes_report.py's `robust_fit`: the lowest pooled log loss among the grid points that raise it on
    none of the clips (the raw shares always qualify); ties to the one nearest the raw shares."""
    raw = (1.0, 0.0)
    grid = list(next(iter(losses.values())))
    harmless = [g for g in grid if all(clip[g] <= clip[raw] for clip in losses.values())]
    total = sum(sizes.values())
    pooled = lambda g: sum(sizes[c] * losses[c][g] for c in losses) / total  # noqa: E731
    return min(harmless, key=lambda g: (round(pooled(g), 6), abs(g[0] - 1.0) + abs(g[1])))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--onnx", type=Path, required=True)
    p.add_argument("--plans", default="none", choices=["none", "true", "one"])
    p.add_argument("--draws", type=int, default=8)
    p.add_argument("--write", action="store_true", help="write the fit into mode_calibration.json")
    args = p.parse_args(argv)
    windows, predictor = data.load("dut", "select"), onnx_predictor(args.onnx)
    sizes, losses = {}, {}
    for clip in data.DUT_SELECT_CLIPS:
        mine = [w for w in windows if w.source == clip]
        draws = [log_losses(*mode_rows(predictor, mine, args.plans, seed)) for seed in range(args.draws)]
        sizes[clip] = sum(len(w.ped) for w in mine)
        losses[clip] = {g: sum(d[g] for d in draws) / args.draws for g in draws[0]}
    t, w = robust_fit(sizes, losses)
    per_clip = ", ".join(f"{c} {losses[c][(t, w)]:.4f} (raw {losses[c][(1.0, 0.0)]:.4f}, {sizes[c]})" for c in losses)
    print(f"{args.onnx.stem} (plans {args.plans}): T = {t:g}, w = {w:g}; log loss by select clip {per_clip}")
    if args.write:
        fitted = json.loads(FILE.read_text())
        fitted[args.onnx.stem] = {"temperature": t, "distance_weight": w}
        FILE.write_text(json.dumps(fitted, indent=2, sort_keys=True) + "\n")
        print(f"wrote {FILE.name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
