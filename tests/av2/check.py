"""Holds pedcast's mode scores (`pedcast::modes::score`, what `pedcast eval --modes` sums) to Argoverse 2's own
functions on the same arrays. Reads the cases tests/it/av2.rs wrote (trajectories, probabilities, truth, and pedcast's
figures), computes av2's, prints the largest difference and exits 1 on any disagreement."""

import json
import sys

import numpy as np
from av2.datasets.motion_forecasting.eval.metrics import (
    compute_ade,
    compute_brier_fde,
    compute_fde,
    compute_is_missed_prediction,
)

TOLERANCE = 1e-12


def main(path: str) -> int:
    with open(path) as f:
        cases = json.load(f)
    worst = 0.0
    failures = []
    for i, case in enumerate(cases):
        forecast = np.array(case["trajectories"], dtype=np.float64)
        truth = np.array(case["truth"], dtype=np.float64)
        probabilities = np.array(case["probabilities"], dtype=np.float64)
        fde = compute_fde(forecast, truth)
        best = int(np.argmin(fde))
        theirs = {
            "min_ade": float(compute_ade(forecast, truth).min()),
            "min_fde": float(fde[best]),
            "best": best,
            "missed": bool(
                compute_is_missed_prediction(forecast, truth, miss_threshold_m=2.0)[
                    best
                ]
            ),
            "brier_min_fde": float(
                compute_brier_fde(forecast, truth, probabilities)[best]
            ),
        }
        ours = case["pedcast"]
        for key, want in theirs.items():
            got = ours[key]
            if isinstance(want, float):
                diff = abs(got - want) / max(1.0, abs(want))
                worst = max(worst, diff)
                if diff > TOLERANCE:
                    failures.append(f"case {i} {key}: pedcast {got!r}, av2 {want!r}")
            elif got != want:
                failures.append(f"case {i} {key}: pedcast {got!r}, av2 {want!r}")
    print(
        f"{len(cases)} cases against av2's compute_ade, compute_fde, compute_is_missed_prediction, compute_brier_fde: "
        f"largest relative difference {worst:.3g}, {len(failures)} disagreements"
    )
    for line in failures[:20]:
        print(line)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
