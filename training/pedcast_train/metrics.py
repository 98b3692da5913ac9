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
        }
