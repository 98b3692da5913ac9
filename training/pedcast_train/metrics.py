"""Forecast metrics under the standard protocol: best-of-S ADE/FDE (minimum per pedestrian and per scene),
ADE/FDE of the sample mean, and the vehicle proximity rate."""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

PROXIMITY_M = 1.0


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
    points_with_vehicles: float = 0.0  # predicted points of steps where at least one vehicle is observed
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
        self.ade_scene += float((ade * m).sum(2).min(1).values.sum())
        self.fde_scene += float((fde * m).sum(2).min(1).values.sum())
        mean_err = (pred.mean(1) - fut).norm(dim=-1)  # [B,N,12]
        self.ade_mean += float((mean_err.mean(-1) * ped_mask).sum())
        self.fde_mean += float((mean_err[..., -1] * ped_mask).sum())
        # distance of each predicted point to every vehicle's true position at the same step
        d = (pred[:, :, :, None] - veh_fut[:, None, None]).norm(dim=-1)  # [B,S,N,M,12]
        vm = veh_fut_mask[:, None, None] > 0.5  # [B,1,1,M,12]
        near = ((d < PROXIMITY_M) & vm).any(3)  # [B,S,N,12]
        has_veh = vm.any(3).expand_as(near)
        pm = (ped_mask[:, None, :, None] > 0.5).expand_as(near)
        self.near_vehicle += float((near & pm).sum())
        self.points_with_vehicles += float((has_veh & pm).sum())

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
            "vehicle_proximity_rate": self.near_vehicle / max(self.points_with_vehicles, 1.0),
        }
