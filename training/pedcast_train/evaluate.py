"""Evaluate a model (PyTorch checkpoint or exported ONNX file) under the standard protocol.

    python -m pedcast_train.evaluate --onnx ../models/si-pvi-conv.onnx --data dut --part val
    python -m pedcast_train.evaluate --onnx ../models/benchmarks/eth-ucy/eth/social-stgcnn.onnx \
        --data eth-ucy/eth --part test

Prints one JSON object: best-of-20 ADE/FDE (minimum per pedestrian and per scene), ADE/FDE of the sample mean,
the miss rate (best-of-20 FDE > 2 m), the Trajectron++ KDE NLL of the true future under the 20 samples, and the
vehicle proximity rates (samples within 1 m and 0.5 m of a vehicle's true position). metrics.py defines each one
exactly (the Rust `pedcast eval` is to agree with those definitions). The noise comes from a fixed seed, so a
number can be reproduced exactly. `--part` is train, val or test, and for DUT also fit or select (the selection
split, data.DUT_SELECT_CLIPS). `--plans none|true|one` (contract v1.3, issue 43) feeds a file that reads the
vehicles' plans no plan, every vehicle's true future, or only the nearest vehicle's (`plan_inputs`); a plan-blind
file is fed as without it. Without the option the output is what it always was.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from . import data
from .checkpoint import load_checkpoint
from .contract import PLAN_INPUTS, PRED_LEN, USES_PLANS_KEY, draw_noise, no_plans
from .metrics import Totals
from .neighbour_input import feeds_with_neighbours

NUM_SAMPLES = 20
PLANS = ("none", "true", "one")  # --plans (plan_inputs)
EVAL_BATCH_PEDS = 4096

Predictor = Callable[..., torch.Tensor]  # (batch, noise[, plans]) -> pred


def plan_inputs(b: data.Batch, plans: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Contract v1.3's veh_future [B,M,12,2] and veh_future_mask [B,M,12] for a batch, by PLANS:
    `none`: no vehicle planned (mask all 0);
    `true`: every vehicle's true future, where it is observed;
    `one`: only the vehicle nearest to the window's pedestrians at t0 planned (its true future), the rest not: the
    vehicle with a true future whose last observed position (at or before t0) is closest to any real pedestrian's
    position at t0 (ties: the first row)."""
    if plans == "none":
        return no_plans(b.veh_obs)
    if plans == "true":
        return b.veh_fut * b.veh_fut_mask[..., None], b.veh_fut_mask
    if plans != "one":
        raise ValueError(f"plans must be one of {', '.join(PLANS)}, not {plans!r}")
    steps = torch.arange(1, b.veh_mask.shape[2] + 1, dtype=b.veh_mask.dtype)
    latest = (b.veh_mask * steps).argmax(2)  # [B,M]: the last observed step (0 when never observed)
    last = torch.gather(b.veh_obs, 2, latest[:, :, None, None].expand(-1, -1, 1, 2))[:, :, 0]  # [B,M,2]
    d = (last[:, None] - b.ped_obs[:, :, -1][:, :, None]).norm(dim=-1)  # [B,N,M]
    d = torch.where(b.ped_mask[:, :, None] > 0.5, d, torch.full_like(d, float("inf"))).amin(1)  # [B,M]
    candidate = (b.veh_mask.sum(2) > 0) & (b.veh_fut_mask.sum(2) > 0)
    d = torch.where(candidate, d, torch.full_like(d, float("inf")))
    chosen = torch.zeros_like(d)
    chosen[torch.arange(d.shape[0]), d.argmin(1)] = 1.0
    mask = b.veh_fut_mask * (chosen * candidate.to(d.dtype))[..., None]
    return b.veh_fut * mask[..., None], mask


def run_protocol(predict: Predictor, windows: Sequence[data.Window], noise_dim: int, samples: int = NUM_SAMPLES,
                 seed: int = 0, modes: int = 0, scene_noise_dim: int = 0, conflicts: bool = False,
                 plans: str | None = None) -> dict[str, float]:
    """Metrics of `predict(batch, noise) -> pred [B,S,N,12,2]` over all windows, noise drawn from `seed` (its last
    `scene_noise_dim` components shared by a scene's pedestrians, contract v1.1); with `modes`, also the samples
    reduced to at most that many modes, scored (`modes_*`, raw shares as probabilities); with `conflicts`,
    the conflict calibration (`conflicts`, metrics.Totals.add_conflicts; the command line always adds it); with
    `plans` (none, true, one: `plan_inputs`), `predict(batch, noise, (veh_future, veh_future_mask))` (contract v1.3:
    a predictor of a plan-blind model ignores them)."""
    totals = protocol_totals(predict, windows, noise_dim, samples, seed, modes, scene_noise_dim, conflicts, plans)
    out = totals.summary()
    if plans is not None and "conflicts" in out:  # issue 43's tables: the ranking of the conflict probabilities too
        rate = out["conflicts"]["brier_of_the_rate"]
        out["conflicts"] |= {"auc": totals.conflict_auc(),
                             "brier_skill": 1 - out["conflicts"]["brier"] / rate if rate > 0 else None}
    return out


def protocol_totals(predict: Predictor, windows: Sequence[data.Window], noise_dim: int, samples: int = NUM_SAMPLES,
                    seed: int = 0, modes: int = 0, scene_noise_dim: int = 0, conflicts: bool = False,
                    plans: str | None = None, ellipses: bool = False) -> Totals:
    """`run_protocol`'s running totals, before the summary: every conflict case is in them (and, with `ellipses`,
    every pedestrian's `gaussian_d2`)."""
    g = torch.Generator().manual_seed(seed)
    totals = Totals(modes=modes, ellipses=ellipses)
    for group in data.batches(windows, EVAL_BATCH_PEDS, shuffle=False):
        b = data.collate(group)
        noise = draw_noise(b.ped_obs.shape[0], samples, b.ped_obs.shape[1], noise_dim, scene_noise_dim, g)
        with torch.no_grad():
            pred = predict(b, noise) if plans is None else predict(b, noise, plan_inputs(b, plans))
        totals.add(pred, b.ped_fut, b.ped_mask, b.veh_fut, b.veh_fut_mask)
        if conflicts:
            totals.add_conflicts(pred, b)
    return totals


def torch_predictor(model: torch.nn.Module) -> Predictor:
    def predict(b: data.Batch, noise: torch.Tensor, plans: tuple[torch.Tensor, torch.Tensor] | None = None
                ) -> torch.Tensor:
        model.eval()
        if plans is not None and getattr(model, "uses_plans", False):
            return model(b.ped_obs, b.ped_mask, b.veh_obs, b.veh_mask, noise, *plans)
        return model(b.ped_obs, b.ped_mask, b.veh_obs, b.veh_mask, noise)
    return predict


def onnx_predictor(path: Path) -> tuple[Predictor, int, int]:
    """An onnxruntime session as a predictor (one thread, as the service runs it), the model's K and how many of
    its components are drawn per scene (`pedcast.scene_noise_dim`, 0 before contract v1.1). A file that reads plans
    (contract v1.3) is fed the plans given, or none (mask all 0); a plan-blind file is fed as before."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    k = next(i for i in sess.get_inputs() if i.name == "noise").shape[-1]
    scene_k = int(sess.get_modelmeta().custom_metadata_map.get("pedcast.scene_noise_dim", "0"))
    reads_plans = {i.name for i in sess.get_inputs()} >= set(PLAN_INPUTS)

    def predict(b: data.Batch, noise: torch.Tensor, plans: tuple[torch.Tensor, torch.Tensor] | None = None
                ) -> torch.Tensor:
        feeds = {"ped_obs": b.ped_obs.numpy(), "ped_mask": b.ped_mask.numpy(), "veh_obs": b.veh_obs.numpy(),
                 "veh_mask": b.veh_mask.numpy(), "noise": noise.numpy()}
        if reads_plans:
            future, mask = plans if plans is not None else no_plans(b.veh_obs)
            feeds |= {"veh_future": future.numpy(), "veh_future_mask": mask.numpy()}
        return torch.from_numpy(sess.run(["pred"], feeds_with_neighbours(sess, feeds))[0])
    return predict, int(k), scene_k


def file_uses_plans(path: Path) -> bool:
    import onnx

    meta = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    return meta.get(USES_PLANS_KEY) == "true"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--onnx", type=Path, help="an exported model file")
    src.add_argument("--checkpoint", type=Path, help="a training checkpoint (.pt)")
    src.add_argument("--baseline", choices=["cv", "cvm-s"], help="constant velocity (with sampled headings)")
    p.add_argument("--data", default="dut", help="dut or eth-ucy/<split>")
    p.add_argument("--part", default="val", help="train, val or test")
    p.add_argument("--root", type=Path, default=data.DATA_ROOT)
    p.add_argument("--samples", type=int, default=NUM_SAMPLES)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--modes", type=int, default=0, help="also score the samples as at most this many modes (modes.py)")
    p.add_argument("--plans", choices=PLANS,
                   help="contract v1.3 plans: none (mask all 0), true (every vehicle's true future where observed) or "
                        "one (only the vehicle nearest to the pedestrians at t0; `plan_inputs`); a plan-blind model "
                        "is fed as without the option. Adds `plans` and `uses_plans` to the output")
    args = p.parse_args(argv)

    windows = data.load(args.data, args.part, args.root)
    started = time.perf_counter()
    if args.onnx:
        predict, k, scene_k = onnx_predictor(args.onnx)
        name = args.onnx.stem
    elif args.checkpoint:
        model = load_checkpoint(args.checkpoint)[0]
        predict, k, scene_k, name = torch_predictor(model), model.noise_dim, model.scene_noise_dim, model.name
    else:
        predict, k, scene_k, name = constant_velocity(args.baseline == "cvm-s"), 1, 0, args.baseline
    result = run_protocol(predict, windows, k, args.samples, args.seed, args.modes, scene_k, conflicts=True,
                          plans=args.plans)
    result.update(model=name, data=args.data, part=args.part, samples=args.samples, seed=args.seed,
                  seconds=round(time.perf_counter() - started, 2))
    if args.plans is not None:
        uses = (file_uses_plans(args.onnx) if args.onnx else
                bool(getattr(model, "uses_plans", False)) if args.checkpoint else False)
        result.update(plans=args.plans, uses_plans=uses)
    json.dump(result, sys.stdout)
    print()
    return 0


def constant_velocity(sampled_headings: bool) -> Predictor:
    """CVM / CVM-S (Schöller et al. 2020): the last displacement, rotated per sample by N(0, 25°) for CVM-S."""
    def predict(b: data.Batch, noise: torch.Tensor, plans=None) -> torch.Tensor:
        last = b.ped_obs[:, :, -1]
        v = last - b.ped_obs[:, :, -2]
        ang = noise[..., 0] * np.deg2rad(25.0) if sampled_headings else torch.zeros_like(noise[..., 0])
        c, s = torch.cos(ang), torch.sin(ang)
        vr = torch.stack([c * v[:, None, :, 0] - s * v[:, None, :, 1], s * v[:, None, :, 0] + c * v[:, None, :, 1]], -1)
        steps = torch.arange(1, PRED_LEN + 1, dtype=torch.float32)[:, None]
        return last[:, None, :, None] + vr[:, :, :, None] * steps
    return predict


if __name__ == "__main__":
    raise SystemExit(main())
