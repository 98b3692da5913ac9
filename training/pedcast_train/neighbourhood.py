"""How many neighbours do the interactions need? The measurement behind the neighbourhood models (issue 31).

    python -m pedcast_train.neighbourhood seed-records/si-pvi-conv-vel-latent-seed0.pt \
        seed-records/si-pvi-lstm-vel-seed0.pt

Two tables, printed as markdown:
1. How many agents a pedestrian has around it in DUT (at the last observed step, per DUT part): the count of other
   pedestrians and of observed vehicles within 2, 5, 10 and 20 m, and the vehicles observed in its window, median /
   99th percentile / maximum.
2. What limiting a trained full-pair model to its k nearest pedestrians and vehicles (or to those within a radius)
   does to its answers, with the model's own weights (no retraining): best-of-20 ADE on DUT fit (mean 48
   pedestrians a window, where a limit bites) and select, and the mean displacement between the limited and the
   full model's samples for the same noise. A k at which the answers barely move needs no retraining to be
   faithful; training at that k (models/__init__.py NEIGHBOURHOOD_VARIANTS) then removes what is left.

    python -m pedcast_train.neighbourhood --profile ../models/si-pvi-conv-vel-latent-k8.onnx

prints instead what the selection costs a neighbourhood file in crowds: for scenes of 500, 1,000 and 2,000
pedestrians (vehicles N/5, spread at a constant density), the median raw onnxruntime run on one thread as the
service builds its sessions (rawcost.session), and the part of it spent in nodes whose output has N × N entries or
more (the distances and the TopK that choose the neighbours), from onnxruntime's own profile.

    python -m pedcast_train.neighbourhood --crowds ../models/si-pvi-conv-vel-latent.onnx \
        ../models/si-pvi-conv-vel-latent-k8.onnx

prints what routing crowds from the one file to the other gives up (issue 45: the service's `--crowd-above`): per
DUT part, how many pedestrians its windows hold, and for the windows of more than 16, 32 and 64 pedestrians the
best-of-20 ADE and FDE of each file (onnxruntime, evaluate.onnx_predictor, noise seed 0).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from . import data, interactions, rawcost
from .checkpoint import load_checkpoint
from .contract import ContractModel, draw_noise
from .evaluate import EVAL_BATCH_PEDS, NUM_SAMPLES, onnx_predictor, run_protocol
from .geometry import safe_norm

KS = (4, 8, 16)
RADII_M = (5.0, 10.0)  # the radius limits compared
COUNT_RADII_M = (2.0, 5.0, 10.0, 20.0)  # the radii agents are counted within
PARTS = ("fit", "select")


def crowding(windows: list[data.Window]) -> dict[str, list[float]]:
    """Per real pedestrian, other pedestrians and observed vehicles within each radius at the last observed step."""
    out: dict[str, list[float]] = {f"{kind} {r:g} m": [] for kind in ("pedestrians", "vehicles") for r in COUNT_RADII_M}
    out["vehicles observed in the window"] = []
    for group in data.batches(windows, EVAL_BATCH_PEDS, shuffle=False):
        b = data.collate(group)
        last = b.ped_obs[:, :, -1]
        d_ped = safe_norm(last[:, :, None] - last[:, None, :], eps=0.0)  # [B,N,N]
        n = last.shape[1]
        others = b.ped_mask[:, :, None] * b.ped_mask[:, None, :] * (1 - torch.eye(n))
        d_veh = safe_norm(last[:, :, None] - b.veh_obs[:, None, :, -1], eps=0.0)  # [B,N,M]
        seen = b.veh_mask[:, None, :, -1]
        real = b.ped_mask > 0.5
        out["vehicles observed in the window"] += b.veh_mask.amax(-1).sum(-1)[:, None].expand(real.shape)[real].tolist()
        for r in COUNT_RADII_M:
            out[f"pedestrians {r:g} m"] += ((d_ped <= r) * others).sum(-1)[real].tolist()
            out[f"vehicles {r:g} m"] += ((d_veh <= r) * seen).sum(-1)[real].tolist()
    return out


@contextmanager
def within_radius(radius_m: float | None) -> Iterator[None]:
    """While active, `nearest` treats agents beyond the radius as no candidates (a radius limit on top of k)."""
    original = interactions.nearest
    if radius_m is None:
        yield
        return

    def limited(key: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        return original(torch.where(key > radius_m ** 2, torch.full_like(key, interactions.FAR), key), k)

    interactions.nearest = limited
    try:
        yield
    finally:
        interactions.nearest = original


def limited(model: ContractModel, k: int) -> ContractModel:
    """The model with the same weights, its interactions limited to k pedestrians and k vehicles (0: all)."""
    config = model.config()
    config.update(neighbours=k if model.uses_social else 0, vehicle_neighbours=k if model.uses_vehicles else 0)
    out = type(model)(**config).eval()
    out.load_state_dict(model.state_dict())
    return out


def compare(full: ContractModel, model: ContractModel, windows: list[data.Window]) -> tuple[float, float]:
    """(best-of-20 ADE of `model`, mean |model - full| over samples and steps), the same noise for both."""
    g = torch.Generator().manual_seed(0)
    ade_sum = moved = real = 0.0
    for group in data.batches(windows, EVAL_BATCH_PEDS, shuffle=False):
        b = data.collate(group)
        noise = draw_noise(b.ped_obs.shape[0], NUM_SAMPLES, b.ped_obs.shape[1], full.noise_dim,
                           full.scene_noise_dim, g)
        with torch.no_grad():
            pred = model(b.ped_obs, b.ped_mask, b.veh_obs, b.veh_mask, noise)
            ref = pred if model is full else full(b.ped_obs, b.ped_mask, b.veh_obs, b.veh_mask, noise)
        mask = b.ped_mask[:, None, :, None]
        ade = safe_norm(pred - b.ped_fut[:, None], eps=0.0).mean(-1)  # [B,S,N]
        ade_sum += (ade.min(1).values * b.ped_mask).sum().item()
        moved += (safe_norm(pred - ref, eps=0.0) * mask).sum().item() / (NUM_SAMPLES * pred.shape[3])
        real += b.ped_mask.sum().item()
    return ade_sum / real, moved / real


PROFILE_SIZES = (500, 1000, 2000)


def crowd_feeds(n: int, k: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Contract feeds of a crowd of n pedestrians and n/5 vehicles at the density of 2,000 in a 120 m square."""
    rng = np.random.default_rng(seed)
    m, side = n // 5, 60 * (n / 2000) ** 0.5
    steps = np.arange(8, dtype=np.float32)[:, None]
    ped = rng.uniform(-side, side, (1, n, 1, 2)) + rng.normal(size=(1, n, 1, 2)) * 0.5 * steps
    veh = rng.uniform(-side, side, (1, m, 1, 2)) + rng.normal(size=(1, m, 1, 2)) * 3 * steps
    return {"ped_obs": ped.astype(np.float32), "ped_mask": np.ones((1, n), np.float32),
            "veh_obs": veh.astype(np.float32), "veh_mask": np.ones((1, m, 8), np.float32),
            "noise": rng.normal(size=(1, 20, n, k)).astype(np.float32)}


def profile(path: Path, repeats: int = 5) -> None:
    print(f"`{path.stem}`, onnxruntime {ort.__version__}, one thread, median of {repeats} runs after one:\n")
    print("| pedestrians | vehicles | run ms | in N × N nodes ms | share |\n|---|---|---|---|---|")
    for n in PROFILE_SIZES:
        with tempfile.TemporaryDirectory() as tmp:
            sess = rawcost.session(path, profile_prefix=str(Path(tmp) / "profile"))
            feeds = rawcost.feeds_for(sess, crowd_feeds(n, rawcost.noise_dim(sess)))
            sess.run(None, feeds)
            times = []
            for _ in range(repeats):
                started = time.perf_counter()
                sess.run(None, feeds)
                times.append(time.perf_counter() - started)
            events = json.loads(Path(sess.end_profiling()).read_text())
        square = 0.0
        for e in events:
            if e.get("cat") != "Node" or not e["name"].endswith("_kernel_time"):
                continue
            shapes = [next(iter(d.values())) for d in e["args"].get("output_type_shape", [])]
            if any(n in shape and max(shape[shape.index(n) + 1:], default=0) >= n for shape in shapes):
                square += e["dur"] / 1000 / (repeats + 1)
        run = float(np.median(times)) * 1000
        print(f"| {n} | {n // 5} | {run:.1f} | {square:.1f} | {square / run:.0%} |")


CROWD_THRESHOLDS = (16, 32, 64)


def crowds(files: list[Path], root: Path) -> None:
    print("| DUT part | windows | pedestrians a window: median / p90 / max | windows of more than | file | ADE | FDE |")
    print("|---|---|---|---|---|---|---|")
    predictors = [(path.stem, *onnx_predictor(path)) for path in files]
    for part in PARTS + ("val",):
        windows = data.load("dut", part, root)
        counts = np.array([w.ped.shape[0] for w in windows])
        sizes = f"{np.median(counts):g} / {np.percentile(counts, 90):g} / {counts.max()}"
        for t in CROWD_THRESHOLDS:
            crowd = [w for w in windows if w.ped.shape[0] > t]
            for name, predict, k, scene_k in predictors:
                if not crowd:
                    print(f"| {part} | {len(windows)} | {sizes} | {t}: none | `{name}` | – | – |")
                    continue
                r = run_protocol(predict, crowd, k, scene_noise_dim=scene_k)
                print(f"| {part} | {len(windows)} | {sizes} | {t}: {len(crowd)} | `{name}` | {r['ade']:.4f} | "
                      f"{r['fde']:.4f} |", flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoints", type=Path, nargs="*")
    p.add_argument("--root", type=Path, default=data.DATA_ROOT)
    p.add_argument("--profile", type=Path, help="a neighbourhood model file: what its selection costs in crowds")
    p.add_argument("--crowds", type=Path, nargs=2, metavar="FILE",
                   help="two model files: their ADE on DUT's crowded windows")
    args = p.parse_args(argv)
    if args.profile:
        profile(args.profile)
        return 0
    if args.crowds:
        crowds(args.crowds, args.root)
        return 0
    torch.set_num_threads(1)
    parts = {part: data.load("dut", part, args.root) for part in PARTS + ("val",)}
    print("| DUT part | around each pedestrian at t0 | median | p99 | max |\n|---|---|---|---|---|")
    for part, windows in parts.items():
        for what, counts in crowding(windows).items():
            c = np.array(counts)
            print(f"| {part} | {what} | {np.median(c):g} | {np.percentile(c, 99):g} | {c.max():g} |")
    sys.stdout.flush()
    for path in args.checkpoints:
        full = load_checkpoint(path)[0].eval()
        print(f"\n`{full.name}` ({path.name}), limited at inference:\n")
        print("| limit | " + " | ".join(f"ADE {part} | moved {part}" for part in PARTS) + " |")
        print("|---|" + "---|---|" * len(PARTS))
        rows = [(f"k = {k}", limited(full, k), None) for k in KS]
        rows += [(f"within {r:g} m (k = 64)", limited(full, 64), r) for r in RADII_M]
        rows.append(("all (full pairs)", full, None))
        for label, model, radius in rows:
            with within_radius(radius):
                cells = [compare(full, model, parts[part]) for part in PARTS]
            print(f"| {label} | " + " | ".join(f"{ade:.4f} | {moved:.4f}" for ade, moved in cells) + " |")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
