"""Ellipses that mean 90% (issue 44, item 3). The service's `gaussian` answer is each step's Gaussian of the samples
(their mean and covariance) and its 90% ellipse; from 20 samples of a model that is too sure, that ellipse holds
the truth well under 90% of the time. Each stochastic model's file carries a per-step variance scale c_k
(`pedcast.gaussian_scale`, a JSON array of 12 numbers) that the service multiplies the covariance by
(src/modes.rs, `StepGaussian::scaled`): c_k is the 90% quantile, over DUT select's pedestrians, of the squared
Mahalanobis distance of the true position at step k under the unscaled Gaussian, divided by χ²₂(0.9), so that
on select the scaled ellipse holds 90% of the true positions at every step. Nothing here reads DUT val: its
coverage, scaled and not, is `scripts/ellipses_report.py`'s, by `pedcast eval` (the service's own path).

    python -m pedcast_train.ellipse_scales --fit --write --models ../models

A fit is of one file's weights: export.py writes none into a new export, which answers unscaled ellipses until
fitted.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import onnx

from . import data, temperatures
from .contract import PRED_LEN
from .evaluate import NUM_SAMPLES, onnx_predictor, protocol_totals

FILE = Path(__file__).with_name("ellipse_scales.json")
KEY = "pedcast.gaussian_scale"
CHI2_2_90 = -2.0 * math.log(0.1)  # the 90% quantile of χ² with 2 degrees of freedom (src/modes.rs, chi2_2_90)
COVERAGE = 0.9


def load() -> dict[str, list[float]]:
    """The fitted scales by model name; none before a fit."""
    return json.loads(FILE.read_text()) if FILE.exists() else {}


def scales(d2: np.ndarray) -> list[float]:
    """c_k per step of the squared distances `d2` [P,12]: the COVERAGE quantile over P, over χ²₂(0.9)."""
    return [float(np.quantile(d2[:, k], COVERAGE) / CHI2_2_90) for k in range(PRED_LEN)]


def squared_distances(path: Path, windows: list[data.Window]) -> np.ndarray:
    """[P,12]: every pedestrian's `metrics.gaussian_d2` under the file's 20 samples, as the evaluator draws them."""
    predict, k, scene_k = onnx_predictor(path)
    totals = protocol_totals(predict, windows, k, NUM_SAMPLES, 0, 0, scene_k, ellipses=True)
    return np.stack(totals.gaussian_d2)


def stochastic(path: Path) -> bool:
    meta = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    return meta.get("pedcast.stochastic") == "true"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", type=Path, required=True, help="the folder of shipped contract files")
    p.add_argument("--fit", action="store_true", help="fit each stochastic file on DUT select into ellipse_scales.json")
    p.add_argument("--write", action="store_true", help="write the fitted scales into the files in place")
    p.add_argument("--root", type=Path, default=data.DATA_ROOT)
    args = p.parse_args(argv)
    fitted = load()
    if args.fit:
        windows = data.load("dut", "select", args.root)
        for path in sorted(args.models.glob("*.onnx")):
            if not stochastic(path):
                continue
            d2 = squared_distances(path, windows)
            fitted[path.stem] = [round(c, 4) for c in scales(d2)]
            inside = float((d2 <= CHI2_2_90).mean())
            print(f"{path.stem}: unscaled coverage on select {inside:.3f}; scales {fitted[path.stem]}", file=sys.stderr,
                  flush=True)
            FILE.write_text(json.dumps(fitted, indent=1, sort_keys=True) + "\n")
    if args.write:
        values = {name: {KEY: json.dumps(c)} for name, c in fitted.items()}
        for name, moved in temperatures.write_metadata(args.models, values).items():
            print(f"{name}.onnx: {KEY} ({moved} batching entries carried over)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
