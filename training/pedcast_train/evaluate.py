"""Evaluate a model (PyTorch checkpoint or exported ONNX file) under the standard protocol.

    python -m pedcast_train.evaluate --onnx ../models/si-pvi-conv.onnx --data dut --part val
    python -m pedcast_train.evaluate --onnx ../models/benchmarks/eth-ucy/eth/social-stgcnn.onnx \
        --data eth-ucy/eth --part test

Prints one JSON object: best-of-20 ADE/FDE (minimum per pedestrian and per scene), ADE/FDE of the sample mean,
the miss rate (best-of-20 FDE > 2 m), the Trajectron++ KDE NLL of the true future under the 20 samples, and the
vehicle proximity rates (samples within 1 m and 0.5 m of a vehicle's true position). metrics.py defines each one
exactly (the Rust `pedcast eval` is to agree with those definitions). The noise comes from a fixed seed, so a
number can be reproduced exactly. `--part` is train, val or test, and for DUT also fit or select (the selection
split, data.DUT_SELECT_CLIPS).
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
from .contract import PRED_LEN, draw_noise
from .metrics import Totals

NUM_SAMPLES = 20
EVAL_BATCH_PEDS = 4096

Predictor = Callable[[data.Batch, torch.Tensor], torch.Tensor]


def run_protocol(predict: Predictor, windows: Sequence[data.Window], noise_dim: int, samples: int = NUM_SAMPLES,
                 seed: int = 0, modes: int = 0, scene_noise_dim: int = 0, conflicts: bool = False) -> dict[str, float]:
    """Metrics of `predict(batch, noise) -> pred [B,S,N,12,2]` over all windows, noise drawn from `seed` (its last
    `scene_noise_dim` components shared by a scene's pedestrians, contract v1.1); with `modes`, also the samples
    reduced to at most that many modes, scored (`modes_*`, raw shares as probabilities); with `conflicts`,
    the conflict calibration (`conflicts`, metrics.Totals.add_conflicts; the command line always adds it)."""
    g = torch.Generator().manual_seed(seed)
    totals = Totals(modes=modes)
    for group in data.batches(windows, EVAL_BATCH_PEDS, shuffle=False):
        b = data.collate(group)
        noise = draw_noise(b.ped_obs.shape[0], samples, b.ped_obs.shape[1], noise_dim, scene_noise_dim, g)
        with torch.no_grad():
            pred = predict(b, noise)
        totals.add(pred, b.ped_fut, b.ped_mask, b.veh_fut, b.veh_fut_mask)
        if conflicts:
            totals.add_conflicts(pred, b)
    return totals.summary()


def torch_predictor(model: torch.nn.Module) -> Predictor:
    def predict(b: data.Batch, noise: torch.Tensor) -> torch.Tensor:
        model.eval()
        return model(b.ped_obs, b.ped_mask, b.veh_obs, b.veh_mask, noise)
    return predict


def onnx_predictor(path: Path) -> tuple[Predictor, int, int]:
    """An onnxruntime session as a predictor (one thread, as the service runs it), the model's K and how many of
    its components are drawn per scene (`pedcast.scene_noise_dim`, 0 before contract v1.1)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    k = next(i for i in sess.get_inputs() if i.name == "noise").shape[-1]
    scene_k = int(sess.get_modelmeta().custom_metadata_map.get("pedcast.scene_noise_dim", "0"))

    def predict(b: data.Batch, noise: torch.Tensor) -> torch.Tensor:
        feeds = {"ped_obs": b.ped_obs.numpy(), "ped_mask": b.ped_mask.numpy(), "veh_obs": b.veh_obs.numpy(),
                 "veh_mask": b.veh_mask.numpy(), "noise": noise.numpy()}
        return torch.from_numpy(sess.run(["pred"], feeds)[0])
    return predict, int(k), scene_k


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
    result = run_protocol(predict, windows, k, args.samples, args.seed, args.modes, scene_k, conflicts=True)
    result.update(model=name, data=args.data, part=args.part, samples=args.samples, seed=args.seed,
                  seconds=round(time.perf_counter() - started, 2))
    json.dump(result, sys.stdout)
    print()
    return 0


def constant_velocity(sampled_headings: bool) -> Predictor:
    """CVM / CVM-S (Schöller et al. 2020): the last displacement, rotated per sample by N(0, 25°) for CVM-S."""
    def predict(b: data.Batch, noise: torch.Tensor) -> torch.Tensor:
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
