"""ONNX-vs-PyTorch parity: the exported graph must give the same `pred` as the module it came from.

    python -m pedcast_train.parity --checkpoint runs/dut/si-pvi-conv/best.pt --onnx ../models/si-pvi-conv.onnx
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from .checkpoint import load_checkpoint
from .contract import ContractModel, example_inputs, example_plans, inputs_of
from .interactions import example_neighbours

TOLERANCE_M = 1e-4


def check_parity(model: ContractModel, path: Path, tolerance: float = TOLERANCE_M) -> float:
    """Max |ONNX - PyTorch| in metres over a few input shapes (other B, N, M, S than the export trace);
    raises when above `tolerance`."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    model.eval()
    worst = 0.0
    for b, n, m, s, seed in [(1, 1, 1, 20, 1), (3, 7, 4, 5, 2), (2, 30, 9, 3, 3)]:
        inputs = example_inputs(b, n, m, s, k=model.noise_dim, seed=seed)
        if model.uses_plans:  # contract v1.3: some vehicles planned, some not
            inputs = inputs + example_plans(inputs[2], inputs[3], seed=seed)
        with torch.no_grad():
            ref = model(*inputs).numpy()  # choosing its own neighbours, where the file is given them
        if model.neighbour_input:
            inputs = inputs + example_neighbours(model, inputs)
        got = sess.run(["pred"], {k: v.numpy() for k, v in zip(inputs_of(model), inputs, strict=True)})[0]
        if got.shape != ref.shape:
            raise AssertionError(f"{path}: ONNX pred shape {got.shape} != PyTorch {ref.shape}")
        worst = max(worst, float(np.abs(got - ref).max()))
    if worst > tolerance:
        raise AssertionError(f"{path}: ONNX and PyTorch differ by {worst:.3g} m (> {tolerance} m)")
    return worst


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--onnx", type=Path, required=True)
    args = p.parse_args(argv)
    worst = check_parity(load_checkpoint(args.checkpoint)[0], args.onnx)
    print(f"{args.onnx}: max |ONNX - PyTorch| = {worst:.2e} m (tolerance {TOLERANCE_M} m)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
