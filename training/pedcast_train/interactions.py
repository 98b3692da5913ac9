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


def pairs(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Coordinate-first differences of every pair: a [C,...,N], b [C,...,M] -> [C,...,N,M], entry i,j = b_j - a_i.
    Coordinates first, so that the broadcast runs along the contiguous agent axis (with the coordinate last,
    onnxruntime broadcasts element by element over a last axis of size 2, several times slower)."""
    return b[..., None, :] - a[..., :, None]


def pair_mlp(net: nn.Sequential, rel: torch.Tensor, rel_vel: torch.Tensor | None) -> torch.Tensor:
    """net(pair_features(rel, rel_vel)), computed for speed (issue 10), channels first: rel, rel_vel [2, ...]
    (coordinate-first, see `pairs`) -> [out, ...]. The pairs are one 2-D matrix [F, pairs], so that every layer
    is one GEMM (weight @ activations + bias) whose ReLU onnxruntime fuses into it (on [..., pairs, F] tensors the
    exported MatMul and its broadcast bias Add were most of a crowded scene's time); the scaling of the pair inputs
    is folded into the first layer's weight (a constant of the exported graph), so no pass over the pairs divides."""
    dist = torch.sqrt((rel * rel).sum(0, keepdim=True) + 1e-6)  # safe_norm
    x = torch.cat([rel, dist] + ([rel_vel] if rel_vel is not None else []), 0)
    lead = x.shape[1:]
    x = x.reshape(x.shape[0], -1)
    first = net[0]
    scale = torch.tensor([1 / POSITION_SCALE] * 3 + [1 / VELOCITY_SCALE] * 2, dtype=first.weight.dtype,
                         device=first.weight.device)[: first.in_features]
    for i, layer in enumerate(net):
        if isinstance(layer, nn.Linear):
            w = layer.weight * scale if i == 0 else layer.weight
            x = torch.addmm(layer.bias[:, None], w, x)
        else:
            x = layer(x)
    return x.reshape(x.shape[0], *lead)


class SocialMaxPool(nn.Module):
    """SI feature of each pedestrian from the other real pedestrians of its scene (zeros when alone)."""

    def __init__(self, out: int, hidden: int, rel_vel: bool):
        super().__init__()
        self.rel_vel = rel_vel
        self.net = mlp([pair_inputs(rel_vel), hidden, out], final_activation=True)

    def forward(self, pos: torch.Tensor, vel: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """pos, vel [B,N,2], mask [B,N] -> [B,N,out]."""
        pc = pos.permute(2, 0, 1)  # [2,B,N]
        rel = pairs(pc, pc)  # [2,B,N,N], entry i,k = X^k - X^i
        rel_v = pairs(vel.permute(2, 0, 1), vel.permute(2, 0, 1)) if self.rel_vel else None
        h = pair_mlp(self.net, rel, rel_v)  # [out,B,N,N], >= 0 after the ReLU
        n = mask.shape[1]
        others = mask[:, None, :] * (1 - torch.eye(n, dtype=mask.dtype, device=mask.device))  # [B,N,N]
        return (h * others).amax(3).permute(1, 2, 0)  # masked entries are 0, the floor of a ReLU output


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
    """The PVI aggregation with the given networks (see PVIExtractor.forward for the shapes), time-major inside:
    pairs [B,T,N,M], so that the sum over vehicles is one batched matrix product."""
    mask_t = veh_mask.transpose(1, 2)  # [B,T,M]
    state = vehicle_state(veh_vel).transpose(1, 2) * mask_t[..., None]  # m^j [B,T,M,out]
    cf = lambda x: x.permute(3, 0, 2, 1)  # noqa: E731  [B,A,T,2] -> [2,B,T,A]
    rel = pairs(cf(ped_pos), cf(veh_pos))  # d^ij [2,B,T,N,M]
    rel_v = pairs(cf(ped_vel), cf(veh_vel)) if rel_vel else None
    weights = torch.sigmoid(pair_mlp(vehicle_weights, rel, rel_v)[0]) * mask_t[:, :, None]  # [B,T,N,M]
    return torch.matmul(weights, state).transpose(1, 2)  # [B,N,T,out]
