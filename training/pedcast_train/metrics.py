"""Forecast metrics under the standard protocol, over pedestrian-windows (a pedestrian of a 20-step window):

- `ade`, `fde`: best-of-S ADE/FDE, minimum over the S samples per pedestrian (the usual best-of-20);
  `ade_scene_min`, `fde_scene_min`: the sample best for the scene's pedestrians together (Social-GAN's stricter
  evaluation), per pedestrian; `ade_mean`, `fde_mean`: ADE/FDE of the sample mean. All in metres.
- `miss_rate`: share of pedestrian-windows whose best-of-S FDE (minimum per pedestrian) is above MISS_M = 2 m.
- `kde_nll`: the Trajectron++ KDE negative log-likelihood (Salzmann et al., ECCV 2020, `compute_kde_nll`), in nats,
  of the true future position under the S samples: for each pedestrian-window and each of the 12 future steps a
  Gaussian kernel density is fitted to the S predicted positions of that step exactly as scipy.stats.gaussian_kde
  does by default (Scott's rule: kernel covariance H = f^2 * Sigma, f = S^(-1/6) for 2-d data, i.e. 0.6070 for
  S = 20, Sigma the unbiased (1/(S-1)) sample covariance of the S positions), its log-density at the true position
  is clipped below at KDE_LOG_PDF_FLOOR = -20, and `kde_nll` is minus the mean of these values over all
  pedestrian-steps. Where Sigma is singular (det Sigma < KDE_MIN_DET = 1e-12 m^4, e.g. every sample of a
  deterministic model alike; Trajectron++ gives NaN there) the step counts as the floor, -20; `kde_degenerate_rate`
  is the share of pedestrian-steps where that happened.
- `vehicle_proximity_rate` (1 m) and `vehicle_proximity_rate_05` (0.5 m): share of predicted points (sample,
  pedestrian, step) that lie strictly within PROXIMITY_M = 1 m (PROXIMITY_05_M = 0.5 m) of at least one vehicle's
  true position at the same step, over the predicted points of steps where at least one vehicle is observed.
- `collision_rate`: share of (pedestrian, sample) pairs in which the pedestrian comes strictly within COLLISION_M =
  1 m of another pedestrian of its window at the same step in the same sample (sample s of every pedestrian as one
  world: Argoverse 2's `compute_world_collisions` and its threshold); `collision_rate_true`: the share of
  pedestrians whose true future does so (src/joint.rs computes both for `pedcast eval`); `overlap_rate`,
  `overlap_rate_true`: the same within BODY_OVERLAP_M = 0.3 m, where bodies would overlap.
- `conflicts` (`Totals.add_conflicts`, as src/eval/conflicts.rs and src/conflicts.rs define it): every pedestrian
  with every vehicle observed at t0 whose true future covers the 12 steps. The vehicle's footprint (CONFLICT_LENGTH_M
  x CONFLICT_WIDTH_M, centred on its true position, its long side along its heading: the direction of travel
  around the step, kept through stops, else its last observed one, else +x) grown by CONFLICT_MARGIN_M; the
  predicted probability is the share of samples inside it at some step, the outcome whether the true future is.
  Reported: the cases, the observed rate, the mean prediction, the Brier score and that of always predicting the
  observed rate, and reliability bins (exactly 0, then tenths (lo, hi]) with their counts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from .modes import reduce_nms, score

PROXIMITY_M = 1.0
PROXIMITY_05_M = 0.5
COLLISION_M = 1.0
BODY_OVERLAP_M = 0.3
MISS_M = 2.0
CONFLICT_LENGTH_M, CONFLICT_WIDTH_M, CONFLICT_MARGIN_M = 4.5, 1.8, 0.5  # src/conflicts.rs's defaults
STILL_M = 1e-3  # a vehicle that moves less between steps keeps its heading
CONFLICT_BINS = 11
MODE_SCORES = ("min_ade", "min_fde", "missed", "brier_min_fde")  # modes.score's, summed with `Totals(modes=k)`
KDE_LOG_PDF_FLOOR = -20.0
KDE_MIN_DET = 1e-12


def kde_log_pdf(samples: torch.Tensor, truth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Log-density of `truth` [..., 2] under scipy's default Gaussian KDE of `samples` [..., S, 2] (see the module
    docstring), in float64 and clipped below at KDE_LOG_PDF_FLOOR; returns (log_pdf [...], degenerate [...])."""
    x = samples.double()
    y = truth.double()
    s = x.shape[-2]
    centred = x - x.mean(-2, keepdim=True)
    cov = centred.transpose(-1, -2) @ centred / (s - 1)  # [..., 2, 2]
    factor2 = s ** (-2.0 / 6.0)  # Scott's rule, d = 2: f = n^(-1/(d+4))
    det_cov = cov[..., 0, 0] * cov[..., 1, 1] - cov[..., 0, 1] * cov[..., 1, 0]
    degenerate = det_cov < KDE_MIN_DET
    safe_det = torch.where(degenerate, torch.ones_like(det_cov), det_cov)
    det_h = factor2 ** 2 * safe_det
    # inverse of H = factor2 * cov, written out for 2 x 2
    inv = torch.stack([torch.stack([cov[..., 1, 1], -cov[..., 0, 1]], -1),
                       torch.stack([-cov[..., 1, 0], cov[..., 0, 0]], -1)], -2) / (factor2 * safe_det)[..., None, None]
    d = y[..., None, :] - x  # [..., S, 2]
    q = torch.einsum("...si,...ij,...sj->...s", d, inv, d)
    log_pdf = (torch.logsumexp(-0.5 * q, -1) - math.log(s) - math.log(2 * math.pi) - 0.5 * torch.log(det_h))
    log_pdf = torch.where(degenerate, torch.full_like(log_pdf, KDE_LOG_PDF_FLOOR), log_pdf)
    return log_pdf.clamp(min=KDE_LOG_PDF_FLOOR), degenerate


@dataclass
class Totals:
    """Running sums over pedestrian-windows (and scenes, for the per-scene minimum)."""

    peds: int = 0
    scenes: int = 0
    ade_ped: float = 0.0
    fde_ped: float = 0.0
    ade_scene: float = 0.0  # sum over scenes of (min over samples of the scene's summed ADE)
    fde_scene: float = 0.0
    ade_mean: float = 0.0
    fde_mean: float = 0.0
    near_vehicle: float = 0.0  # predicted points within 1 m of a vehicle's true position at that step
    near_vehicle_05: float = 0.0  # ... within 0.5 m
    misses: int = 0  # pedestrians whose best-of-S FDE exceeds MISS_M
    kde_log_pdf: float = 0.0  # sum over pedestrian-steps of the clipped KDE log-density of the truth
    kde_degenerate: int = 0
    ped_steps: int = 0
    points_with_vehicles: float = 0.0  # predicted points of steps where at least one vehicle is observed
    collided: int = 0  # (pedestrian, sample) pairs within COLLISION_M of another pedestrian at some step
    collision_cases: int = 0
    collided_true: int = 0  # pedestrians whose true future is within COLLISION_M of another's
    overlapped: int = 0  # the same two counts within BODY_OVERLAP_M
    overlapped_true: int = 0
    modes: int = 0  # with k > 0: each pedestrian's samples also reduced to at most k modes (modes.py) and scored
    modes_sums: dict = field(default_factory=lambda: dict.fromkeys(MODE_SCORES, 0.0))
    extra: dict = field(default_factory=dict)
    # conflicts: per reliability bin [cases, summed prediction, positives]
    conflict_bins: list = field(default_factory=lambda: [[0, 0.0, 0] for _ in range(CONFLICT_BINS)])
    conflict_squared_error: float = 0.0
    conflict_cases: list = field(default_factory=list)  # (prediction, outcome) of every case, for `conflict_auc`
    # (per-step shares [12], per-step outcomes [12]) of every case, for the per-step calibration
    conflict_steps: list = field(default_factory=list)
    # with `ellipses`: each real pedestrian's squared Mahalanobis distances [12] of the truth under its samples'
    # Gaussian per step (`gaussian_d2`), for the ellipses' scale (ellipse_scales.py)
    ellipses: bool = False
    gaussian_d2: list = field(default_factory=list)

    def add(self, pred: torch.Tensor, fut: torch.Tensor, ped_mask: torch.Tensor, veh_fut: torch.Tensor,
            veh_fut_mask: torch.Tensor) -> None:
        """pred [B,S,N,12,2], fut [B,N,12,2], ped_mask [B,N], veh_fut [B,M,12,2], veh_fut_mask [B,M,12]."""
        err = (pred - fut[:, None]).norm(dim=-1)  # [B,S,N,12]
        ade = err.mean(-1)  # [B,S,N]
        fde = err[..., -1]
        m = ped_mask[:, None]  # [B,1,N]
        self.peds += int(ped_mask.sum())
        self.scenes += int((ped_mask.sum(1) > 0).sum())
        self.ade_ped += float((ade.min(1).values * ped_mask).sum())
        self.fde_ped += float((fde.min(1).values * ped_mask).sum())
        real = ped_mask > 0.5  # [B,N]
        self.misses += int(((fde.min(1).values > MISS_M) & real).sum())
        if self.ellipses:
            self.gaussian_d2.extend(gaussian_d2(pred.detach().double().numpy(), fut.double().numpy())[real.numpy()])
        if pred.shape[1] > 1:  # a density needs samples
            log_pdf, degenerate = kde_log_pdf(pred.permute(0, 2, 3, 1, 4), fut)  # [B,N,12]
            self.kde_log_pdf += float(log_pdf[real].sum())
            self.kde_degenerate += int(degenerate[real].sum())
            self.ped_steps += int(real.sum()) * fut.shape[2]
        self.ade_scene += float((ade * m).sum(2).min(1).values.sum())
        self.fde_scene += float((fde * m).sum(2).min(1).values.sum())
        mean_err = (pred.mean(1) - fut).norm(dim=-1)  # [B,N,12]
        self.ade_mean += float((mean_err.mean(-1) * ped_mask).sum())
        self.fde_mean += float((mean_err[..., -1] * ped_mask).sum())
        # distance of each predicted point to every vehicle's true position at the same step
        d = (pred[:, :, :, None] - veh_fut[:, None, None]).norm(dim=-1)  # [B,S,N,M,12]
        vm = veh_fut_mask[:, None, None] > 0.5  # [B,1,1,M,12]
        near = ((d < PROXIMITY_M) & vm).any(3)  # [B,S,N,12]
        near_05 = ((d < PROXIMITY_05_M) & vm).any(3)
        has_veh = vm.any(3).expand_as(near)
        pm = (ped_mask[:, None, :, None] > 0.5).expand_as(near)
        self.near_vehicle += float((near & pm).sum())
        self.near_vehicle_05 += float((near_05 & pm).sum())
        self.points_with_vehicles += float((has_veh & pm).sum())
        self.add_collisions(pred, fut, real)
        if self.modes:
            samples = pred.detach().double().numpy()
            truth = fut.detach().double().numpy()
            for b, n in zip(*np.nonzero(real.numpy()), strict=True):
                trajectories, shares = reduce_nms(samples[b, :, n], self.modes)
                for key, value in score(trajectories, shares, truth[b, n]).items():
                    self.modes_sums[key] += value

    def add_collisions(self, pred: torch.Tensor, fut: torch.Tensor, real: torch.Tensor) -> None:
        """Pedestrian-pedestrian collisions within each sample, and within the true futures (`collision_rate`)."""
        pair = real[:, :, None] & real[:, None, :] & ~torch.eye(real.shape[1], dtype=torch.bool)[None]  # [B,N,N]
        d = (pred[:, :, :, None] - pred[:, :, None]).norm(dim=-1).amin(-1)  # [B,S,N,N]: closest at any step
        d_true = (fut[:, :, None] - fut[:, None]).norm(dim=-1).amin(-1)  # [B,N,N]
        self.collision_cases += int(real.sum()) * pred.shape[1]
        for radius, key in ((COLLISION_M, "collided"), (BODY_OVERLAP_M, "overlapped")):
            hit = ((d < radius) & pair[:, None]).any(-1)  # [B,S,N]
            setattr(self, key, getattr(self, key) + int((hit & real[:, None]).sum()))
            hit_true = ((d_true < radius) & pair).any(-1)[real]
            setattr(self, f"{key}_true", getattr(self, f"{key}_true") + int(hit_true.sum()))

    def add_conflicts(self, pred: torch.Tensor, b) -> None:
        """Each real pedestrian of batch `b` (data.Batch) against each vehicle observed at t0 whose true future
        covers the 12 steps: its samples' conflict probability beside whether its true future conflicted."""
        samples, truth = pred.detach().double().numpy(), b.ped_fut.double().numpy()
        veh_obs, veh_mask = b.veh_obs.double().numpy(), b.veh_mask.numpy() > 0.5
        veh_fut, fut_mask = b.veh_fut.double().numpy(), b.veh_fut_mask.numpy() > 0.5
        for w in range(samples.shape[0]):
            for j in np.nonzero(veh_mask[w, :, -1] & fut_mask[w].all(-1))[0]:
                before = veh_obs[w, j, -2] if veh_mask[w, j, -2] else None
                centre, heading = veh_fut[w, j], headings(veh_obs[w, j, -1], veh_fut[w, j], before)
                for n in np.nonzero(b.ped_mask[w].numpy() > 0.5)[0]:
                    hits = inside(samples[w, :, n], centre, heading)  # [S,12]
                    p = float(hits.any(-1).mean())
                    truth_hits = inside(truth[w, n][None], centre, heading)[0]
                    happened = bool(truth_hits.any())
                    self.conflict_steps.append((hits.mean(0), truth_hits))
                    cell = self.conflict_bins[0 if p <= 0 else min(max(math.ceil(p * 10), 1), 10)]
                    cell[0], cell[1], cell[2] = cell[0] + 1, cell[1] + p, cell[2] + happened
                    self.conflict_squared_error += (p - happened) ** 2
                    self.conflict_cases.append((p, happened))

    def conflict_auc(self) -> float | None:
        """The area under the ROC curve of the conflict probabilities (ties count half: the Mann-Whitney U over the
        cases), None without both outcomes."""
        if not self.conflict_cases:
            return None
        p = np.array([c[0] for c in self.conflict_cases])
        y = np.array([c[1] for c in self.conflict_cases], bool)
        pos, neg = p[y], p[~y]
        if len(pos) == 0 or len(neg) == 0:
            return None
        neg = np.sort(neg)
        below = np.searchsorted(neg, pos, "left")
        ties = np.searchsorted(neg, pos, "right") - below
        return float((below + 0.5 * ties).sum() / (len(pos) * len(neg)))

    def conflict_summary(self) -> dict:
        cases = sum(c[0] for c in self.conflict_bins)
        n, positives = max(cases, 1), sum(c[2] for c in self.conflict_bins)
        rate = positives / n
        bins = [{"lo": 0.0 if i == 0 else (i - 1) / 10, "hi": 0.0 if i == 0 else i / 10, "cases": c[0],
                 "mean_predicted": c[1] / c[0] if c[0] else None, "observed_rate": c[2] / c[0] if c[0] else None}
                for i, c in enumerate(self.conflict_bins)]
        return {"cases": cases, "observed_rate": rate, "mean_predicted": sum(c[1] for c in self.conflict_bins) / n,
                "brier": self.conflict_squared_error / n, "brier_of_the_rate": rate * (1 - rate), "bins": bins,
                "margin_m": CONFLICT_MARGIN_M, "footprint_m": [CONFLICT_LENGTH_M, CONFLICT_WIDTH_M]}

    def summary(self) -> dict[str, float]:
        p = max(self.peds, 1)
        return {
            "pedestrians": self.peds,
            "scenes": self.scenes,
            "ade": self.ade_ped / p,
            "fde": self.fde_ped / p,
            "ade_scene_min": self.ade_scene / p,
            "fde_scene_min": self.fde_scene / p,
            "ade_mean": self.ade_mean / p,
            "fde_mean": self.fde_mean / p,
            "miss_rate": self.misses / p,
            "kde_nll": -self.kde_log_pdf / self.ped_steps if self.ped_steps else None,
            "kde_degenerate_rate": self.kde_degenerate / self.ped_steps if self.ped_steps else None,
            "vehicle_proximity_rate": self.near_vehicle / max(self.points_with_vehicles, 1.0),
            "vehicle_proximity_rate_05": self.near_vehicle_05 / max(self.points_with_vehicles, 1.0),
            "collision_rate": self.collided / max(self.collision_cases, 1),
            "collision_rate_true": self.collided_true / p,
            "overlap_rate": self.overlapped / max(self.collision_cases, 1),
            "overlap_rate_true": self.overlapped_true / p,
            **({f"modes_{key}": value / p for key, value in self.modes_sums.items()} if self.modes else {}),
            **({"conflicts": self.conflict_summary()} if any(c[0] for c in self.conflict_bins) else {}),
        }


def gaussian_d2(samples: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """[B,N,12]: the squared Mahalanobis distance of `truth` [B,N,12,2] under the Gaussian of `samples`
    [B,S,N,12,2] at each step, their mean and covariance (over S − 1) as the service makes them
    (src/modes.rs, `gaussians`); a degenerate covariance holds its mean only (0 there within 0.1 mm, else inf)."""
    mean = samples.mean(1)
    d = samples - mean[:, None]
    n = max(samples.shape[1] - 1, 1)
    xx, xy, yy = (d[..., 0] ** 2).sum(1) / n, (d[..., 0] * d[..., 1]).sum(1) / n, (d[..., 1] ** 2).sum(1) / n
    det = xx * yy - xy * xy
    t = truth - mean
    with np.errstate(divide="ignore", invalid="ignore"):
        d2 = (yy * t[..., 0] ** 2 - 2 * xy * t[..., 0] * t[..., 1] + xx * t[..., 1] ** 2) / det
    at_mean = np.hypot(t[..., 0], t[..., 1]) <= 1e-4
    return np.where(det > 1e-18, d2, np.where(at_mean, 0.0, np.inf))


def unit(v: np.ndarray) -> np.ndarray | None:
    norm = float(np.hypot(v[0], v[1]))
    return v / norm if norm > STILL_M else None


def headings(last: np.ndarray, path: np.ndarray, before: np.ndarray | None) -> np.ndarray:
    """[12,2] unit headings of a vehicle at `path` [12,2] after `last`: the direction of travel around each step
    (from the point before it to the point after it, the last step's from its own), kept through stops, the first
    known taken back to the start; with no movement, the direction from `before` to `last`, else +x."""
    points = np.concatenate([last[None], path])
    found = [unit(points[min(k + 2, len(points) - 1)] - points[k]) for k in range(len(path))]
    for k in range(1, len(found)):
        if found[k] is None:
            found[k] = found[k - 1]
    known = [h for h in found if h is not None]
    first = known[0] if known else (unit(last - before) if before is not None else None)
    first = np.array([1.0, 0.0]) if first is None else first
    return np.stack([first if h is None else h for h in found])


def inside(points: np.ndarray, centre: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """[S,12]: whether each of `points` [S,12,2] is inside the footprint at `centre` [12,2] pointing along
    `heading` [12,2], grown by the margin."""
    d = points - centre
    along = d[..., 0] * heading[:, 0] + d[..., 1] * heading[:, 1]
    across = -d[..., 0] * heading[:, 1] + d[..., 1] * heading[:, 0]
    return ((np.abs(along) <= CONFLICT_LENGTH_M / 2 + CONFLICT_MARGIN_M)
            & (np.abs(across) <= CONFLICT_WIDTH_M / 2 + CONFLICT_MARGIN_M))
