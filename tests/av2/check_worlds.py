"""Holds pedcast's joint-world scores (`pedcast::joint`, what `pedcast eval` reports as per-scene minADE/minFDE and
collision rates) to Argoverse 2's own multi-agent functions on the same arrays: compute_world_ade,
compute_world_fde, compute_world_brier_fde and compute_world_collisions (its 1 m threshold). Reads the cases
tests/it/av2.rs wrote, prints the largest difference and exits 1 on any disagreement."""

import json
import sys

import numpy as np
from av2.datasets.motion_forecasting.eval.metrics import (
    compute_world_ade,
    compute_world_brier_fde,
    compute_world_collisions,
    compute_world_fde,
)

TOLERANCE = 1e-12


def main(path: str) -> int:
    with open(path) as f:
        cases = json.load(f)
    worst = 0.0
    failures = []
    for i, case in enumerate(cases):
        worlds = np.array(case["worlds"], dtype=np.float64)  # (M actors, K worlds, 12, 2)
        truth = np.array(case["truth"], dtype=np.float64)  # (M, 12, 2)
        probabilities = np.array(case["probabilities"], dtype=np.float64)  # (K,)
        theirs = {
            "ade": compute_world_ade(worlds, truth),
            "fde": compute_world_fde(worlds, truth),
            "brier_fde": compute_world_brier_fde(worlds, truth, probabilities),
        }
        ours = case["pedcast"]
        for key, want in theirs.items():
            diff = float(np.max(np.abs(np.array(ours[key]) - want) / np.maximum(1.0, np.abs(want))))
            worst = max(worst, diff)
            if diff > TOLERANCE:
                failures.append(f"case {i} {key}: pedcast {ours[key]!r}, av2 {want.tolist()!r}")
        collisions = compute_world_collisions(worlds).tolist()  # (M, K)
        if collisions != ours["collisions"]:
            failures.append(f"case {i} collisions: pedcast {ours['collisions']!r}, av2 {collisions!r}")
    print(
        f"{len(cases)} cases against av2's compute_world_ade, compute_world_fde, compute_world_brier_fde, "
        f"compute_world_collisions: largest relative difference {worst:.3g}, {len(failures)} disagreements"
    )
    for line in failures[:20]:
        print(line)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
