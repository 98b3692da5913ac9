"""A pedestrian's samples as at most k weighted modes, and their scores, as the service makes and `pedcast eval`
scores them (src/modes.rs: endpoint non-maximum suppression, Argoverse 2's definitions); `tests/it/cli.rs` holds the
two evaluators together."""

from __future__ import annotations

import numpy as np

# src/modes.rs SERVED: endpoint NMS at this radius (metres); MISS_M there and in metrics.py.
RADIUS_M = 1.5
MISS_M = 2.0


def reduce_nms(samples: np.ndarray, k: int, radius_m: float = RADIUS_M) -> tuple[np.ndarray, np.ndarray]:
    """samples [S,12,2] -> (trajectories [M,12,2], shares [M]), M ≤ k, most probable first: the sample whose endpoint
    has the most others within the radius is a mode, those within it are suppressed, and so on; each sample then
    belongs to the mode with the nearest endpoint (the first of equals), whose share it adds to."""
    ends = samples[:, -1].astype(np.float64)
    d = np.sqrt(((ends[:, None] - ends[None]) ** 2).sum(-1))
    density = (d <= radius_m).sum(1)
    chosen: list[int] = []
    for i in sorted(range(len(samples)), key=lambda i: (-density[i], i)):
        if len(chosen) == k:
            break
        if all(d[c, i] > radius_m for c in chosen):
            chosen.append(i)
    assignment = np.argmin(d[:, chosen], axis=1)
    members = [np.flatnonzero(assignment == c) for c in range(len(chosen))]
    order = sorted(range(len(chosen)), key=lambda c: (-len(members[c]), members[c][0]))
    trajectories = np.stack([samples[chosen[c]] for c in order]).astype(np.float64)
    shares = np.array([len(members[c]) / len(samples) for c in order])
    return trajectories, shares


def score(trajectories: np.ndarray, probabilities: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """min ADE, min FDE, whether the closest endpoint misses (strictly above MISS_M), and brier-minFDE: that mode's
    FDE plus (1 - its probability)^2."""
    err = np.sqrt(((trajectories - truth[None].astype(np.float64)) ** 2).sum(-1))  # [M,12]
    fde = err[:, -1]
    best = int(np.argmin(fde))
    return {
        "min_ade": float(err.mean(1).min()),
        "min_fde": float(fde[best]),
        "missed": float(fde[best] > MISS_M),
        "brier_min_fde": float(fde[best] + (1.0 - probabilities[best]) ** 2),
    }
