"""`linear`: per-pedestrian least-squares line through the 8 observed positions, per axis, extrapolated."""
from __future__ import annotations

import torch

from ..contract import OBS_LEN, PRED_LEN, ContractModel, tie


class LinearExtrapolation(ContractModel):
    name = "linear"
    description = "Least-squares line through the 8 observed positions per axis, extrapolated 12 steps."
    stochastic = False

    def __init__(self, name: str = "linear"):
        super().__init__()
        self.name = name
        t = torch.arange(OBS_LEN, dtype=torch.float32)
        tc = t - t.mean()
        # position(t) = mean + slope * (t - t_mean); slope = sum(tc * x) / sum(tc^2)
        self.register_buffer("weights", tc / (tc * tc).sum())
        self.register_buffer("future_offsets", torch.arange(OBS_LEN, OBS_LEN + PRED_LEN, dtype=torch.float32)
                             - t.mean())

    def forward(self, ped_obs, ped_mask, veh_obs, veh_mask, noise):
        mean = ped_obs.mean(2)  # [B,N,2]
        slope = torch.einsum("t,bntc->bnc", self.weights, ped_obs)
        pred = mean[:, :, None] + slope[:, :, None] * self.future_offsets[:, None]  # [B,N,12,2]
        # the same forecast for every sample; noise only gives the sample axis its size
        zeros = (noise[..., :1].clamp(-1.0, 1.0) * 0.0)[..., None]  # [B,S,N,1,1]
        ignored = tie(ped_mask) + tie(veh_obs) + tie(veh_mask)
        return pred[:, None] + zeros + ignored

    def config(self) -> dict:
        return {"name": self.name}
