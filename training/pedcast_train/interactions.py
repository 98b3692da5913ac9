"""The interaction extractors shared by the model families (Zhang & Berger):

- social interaction (SI) by max pooling: s^i = max_k MLP(phi(d^ik; W_r); W_s), k != i, d^ik = X^k - X^i;
- the pedestrian-vehicle interaction (PVI) extractor: v^i = sum_j a^ij m^j, with vehicle movement states
  m^j = phi(dV^j; W_m) and interaction weights a^ij = sigmoid(MLP(phi(d^ij; W_d); W_a)), d^ij = V^j - X^i.
  Sigmoid weights (not a softmax over vehicles) let "no vehicle near" give no PVI feature at all.

Pair inputs are the relative position scaled to O(1), its length (a distance cue the MLP need not learn to build),
and, for the velocity variants, the relative velocity.
"""
from __future__ import annotations

import torch
from torch import nn

from .geometry import safe_norm

POSITION_SCALE = 5.0  # metres
VELOCITY_SCALE = 1.0  # metres per 0.4 s step


def mlp(sizes: list[int], final_activation: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or final_activation:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def pair_features(rel: torch.Tensor, rel_vel: torch.Tensor | None) -> torch.Tensor:
    feats = [rel / POSITION_SCALE, safe_norm(rel)[..., None] / POSITION_SCALE]
    if rel_vel is not None:
        feats.append(rel_vel / VELOCITY_SCALE)
    return torch.cat(feats, -1)


def pair_inputs(rel_vel: bool) -> int:
    return 5 if rel_vel else 3


class SocialMaxPool(nn.Module):
    """SI feature of each pedestrian from the other real pedestrians of its scene (zeros when alone)."""

    def __init__(self, out: int, hidden: int, rel_vel: bool):
        super().__init__()
        self.rel_vel = rel_vel
        self.net = mlp([pair_inputs(rel_vel), hidden, out], final_activation=True)

    def forward(self, pos: torch.Tensor, vel: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """pos, vel [B,N,2], mask [B,N] -> [B,N,out]."""
        rel = pos[:, None] - pos[:, :, None]  # [B,N,N,2], entry i,k = X^k - X^i
        rel_v = (vel[:, None] - vel[:, :, None]) if self.rel_vel else None
        h = self.net(pair_features(rel, rel_v))  # [B,N,N,out], >= 0 after the ReLU
        n = mask.shape[1]
        others = mask[:, None, :] * (1 - torch.eye(n, dtype=mask.dtype, device=mask.device))  # [B,N,N]
        return (h * others[..., None]).amax(2)  # masked entries are 0, the floor of a ReLU output


class PVIExtractor(nn.Module):
    """PVI feature of each pedestrian from all vehicles of its scene, at any number of steps T."""

    def __init__(self, out: int, hidden: int, rel_vel: bool):
        super().__init__()
        self.rel_vel = rel_vel
        self.vehicle_state = mlp([2, out], final_activation=True)
        self.vehicle_weights = mlp([pair_inputs(rel_vel), hidden, hidden, 1])

    def forward(self, ped_pos: torch.Tensor, ped_vel: torch.Tensor, veh_pos: torch.Tensor, veh_vel: torch.Tensor,
                veh_mask: torch.Tensor) -> torch.Tensor:
        """ped_pos, ped_vel [B,N,T,2], veh_pos, veh_vel [B,M,T,2], veh_mask [B,M,T] -> [B,N,T,out]."""
        return pvi(self.vehicle_state, self.vehicle_weights, self.rel_vel, ped_pos, ped_vel, veh_pos, veh_vel,
                   veh_mask)


def pvi(vehicle_state: nn.Module, vehicle_weights: nn.Module, rel_vel: bool, ped_pos: torch.Tensor,
        ped_vel: torch.Tensor, veh_pos: torch.Tensor, veh_vel: torch.Tensor, veh_mask: torch.Tensor) -> torch.Tensor:
    """The PVI aggregation with the given networks (see PVIExtractor.forward for the shapes)."""
    state = vehicle_state(veh_vel) * veh_mask[..., None]  # m^j [B,M,T,out]
    rel = veh_pos[:, None] - ped_pos[:, :, None]  # d^ij [B,N,M,T,2]
    rel_v = (veh_vel[:, None] - ped_vel[:, :, None]) if rel_vel else None
    weights = torch.sigmoid(vehicle_weights(pair_features(rel, rel_v))[..., 0]) * veh_mask[:, None]
    return torch.einsum("bnmt,bmtw->bntw", weights, state)
