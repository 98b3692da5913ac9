"""The interaction extractors shared by the model families (Zhang & Berger):

- social interaction (SI) by max pooling: s^i = max_k MLP(phi(d^ik; W_r); W_s), k != i, d^ik = X^k - X^i;
- the pedestrian-vehicle interaction (PVI) extractor: v^i = sum_j a^ij m^j, with vehicle movement states
  m^j = phi(dV^j; W_m) and interaction weights a^ij = sigmoid(MLP(phi(d^ij; W_d); W_a)), d^ij = V^j - X^i.
  Sigmoid weights (not a softmax over vehicles) let "no vehicle near" give no PVI feature at all.

Pair inputs are the relative position scaled to O(1), its length (a distance cue the MLP need not learn to build),
and, for the velocity variants, the relative velocity.

Neighbourhood variants (issue 31, contract v1.2 `pedcast.neighbours` / `pedcast.vehicle_neighbours`) run the pair
MLPs only on each pedestrian's k nearest pedestrians (by distance at the last observed step) and k nearest vehicles
(by the distance from the pedestrian's last position to where the vehicle was last seen), so that a scene costs N·k
pairs instead of N². The selection is one TopK over squared distances, which the exported graph computes for every
pair (two subtractions and a square each, no MLP).
Ties: TopK orders equal keys by index, so which of two agents tied at the k-th place is kept would depend on the
order of the input; every agent tied with the k-th nearest is kept instead, up to TIE_MARGIN of them beyond k
(`nearest`), so the answer does not depend on the order while fewer than TIE_MARGIN + 1 agents are at exactly the
k-th distance.

Given neighbours (contract v1.3 `pedcast.neighbour_input`, issue 45): that TopK still builds every pair's distance,
N² of them, which is what a crowd of 2,000 costs. A file with the key takes the kept agents as inputs instead,
`ped_neighbours` [B,N,W] and `veh_neighbours` [B,N,W_v] (int64, -1 where none), chosen outside the graph by the same
rule (`neighbour_input.neighbour_indices`, a grid search in the service): `given_neighbours` makes
`nearest_pedestrians` and `nearest_vehicles` read them while the graph is traced, so that every model family is
exported the same way.
"""
from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
from torch import nn

from .geometry import safe_norm
from .neighbour_input import NEIGHBOUR_INPUTS, TIE_MARGIN, neighbour_indices

POSITION_SCALE = 5.0  # metres
VELOCITY_SCALE = 1.0  # metres per 0.4 s step
FAR = 1e30  # the key of a candidate that is not one (padded, absent, or the pedestrian itself)
_GIVEN: list[tuple[torch.Tensor, torch.Tensor]] = []  # the inputs `given_neighbours` stands for, innermost last


@contextlib.contextmanager
def given_neighbours(ped_neighbours: torch.Tensor, veh_neighbours: torch.Tensor) -> Iterator[None]:
    """Within it, the selections read these indices (see the module docstring) instead of computing them."""
    _GIVEN.append((ped_neighbours, veh_neighbours))
    try:
        yield
    finally:
        _GIVEN.pop()


def nearest_pedestrians(pos: torch.Tensor, mask: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """`nearest` over `pedestrian_key`: each pedestrian's k nearest real pedestrians at pos [B,N,2], itself among
    them, or those given (`given_neighbours`)."""
    if _GIVEN:
        return _from_given(_GIVEN[-1][0], mask)
    return nearest(pedestrian_key(pos, mask), k)


def nearest_vehicles(ped_last: torch.Tensor, veh_pos: torch.Tensor, veh_mask: torch.Tensor,
                     k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """`nearest` over `vehicle_key`, or the vehicles given (`given_neighbours`)."""
    if _GIVEN:
        return _from_given(_GIVEN[-1][1], veh_mask[..., 0])
    return nearest(vehicle_key(ped_last, veh_pos, veh_mask), k)


def _from_given(given: torch.Tensor, agents: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """`nearest`'s (idx, keep) from given indices [B,N,W] into the A agents of agents [B,A]: an index outside
    [0, A) is no agent (a pad, so whatever a client sends indexes nothing outside the scene)."""
    count = torch.ones_like(agents[:1]).sum().to(given.dtype)  # A, a value of the graph (A is a dynamic axis)
    valid = (given >= 0) & (given < count)
    return torch.where(valid, given, count), valid.to(agents.dtype)


def example_neighbours(model, args: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, torch.Tensor]:
    """The neighbour inputs of a contract model's inputs `args` (the five first), by `neighbour_indices`."""
    given = neighbour_indices(*(a.numpy() for a in args[:4]), model.neighbours, model.vehicle_neighbours)
    return torch.from_numpy(given[NEIGHBOUR_INPUTS[0]]), torch.from_numpy(given[NEIGHBOUR_INPUTS[1]])


def nearest(key: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Per row of key [B,N,M] (squared distances, FAR where j is no candidate for i): the indices [B,N,k+m] of the
    k smallest and of those tied with the k-th (m = TIE_MARGIN), and keep [B,N,k+m] (1 for a kept candidate).
    The candidates are padded with k+m non-candidates first, so one TopK of fixed width works for any M >= 1;
    an index >= M is a pad (`gather_agents` gives zeros there)."""
    width = k + TIE_MARGIN
    # [B,N,width] by broadcasting: an exported Expand to -1 fails in onnxruntime (the contract has M >= 1)
    pad = (key * 0).sum(-1, keepdim=True) + torch.full((width,), FAR, dtype=key.dtype, device=key.device)
    vals, idx = torch.topk(torch.cat([key, pad], -1), width, dim=-1, largest=False, sorted=True)
    keep = (vals <= vals[..., k - 1:k]) & (vals < FAR)
    return idx, keep.to(key.dtype)


def gather_agents(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x [B,M,...] per agent, idx [B,N,W] from `nearest` -> [B,N,W,...]: agent idx[b,i,w] of scene b (zeros for a
    pad). One Gather over the flattened batch, so no [B,N,M,...] tensor is built."""
    b, width = idx.shape[0], idx.shape[2]
    rest = x.shape[2:]
    zeros = torch.zeros((width, *(1 for _ in rest)), dtype=x.dtype, device=x.device)
    padded = torch.cat([x, x[:, :1] * 0 + zeros], 1)  # [B,M+W,...]
    rows = padded.shape[1]
    flat = padded.reshape(-1, *rest)
    offsets = torch.arange(b, device=idx.device)[:, None, None] * rows
    return flat[(idx + offsets).reshape(-1)].reshape(b, -1, width, *rest)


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
    """SI feature of each pedestrian from the other real pedestrians of its scene (zeros when alone), or from its
    `neighbours` nearest of them when that is not 0."""

    def __init__(self, out: int, hidden: int, rel_vel: bool, neighbours: int = 0):
        super().__init__()
        self.rel_vel, self.neighbours = rel_vel, neighbours
        self.net = mlp([pair_inputs(rel_vel), hidden, out], final_activation=True)

    def forward(self, pos: torch.Tensor, vel: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """pos, vel [B,N,2], mask [B,N] -> [B,N,out]."""
        if self.neighbours:
            return self._nearest(pos, vel, mask)
        pc = pos.permute(2, 0, 1)  # [2,B,N]
        rel = pairs(pc, pc)  # [2,B,N,N], entry i,k = X^k - X^i
        n = mask.shape[1]
        others = mask[:, None, :] * (1 - torch.eye(n, dtype=mask.dtype, device=mask.device))  # [B,N,N]
        rel_v = pairs(vel.permute(2, 0, 1), vel.permute(2, 0, 1)) if self.rel_vel else None
        h = pair_mlp(self.net, rel, rel_v)  # [out,B,N,N], >= 0 after the ReLU
        return (h * others).amax(3).permute(1, 2, 0)  # masked entries are 0, the floor of a ReLU output

    def _nearest(self, pos, vel, mask) -> torch.Tensor:
        idx, keep = nearest_pedestrians(pos, mask, self.neighbours + 1)  # [B,N,W], itself among them
        itself = idx == torch.arange(idx.shape[1], device=idx.device)[None, :, None]
        keep = keep * (~itself).to(keep.dtype)
        own = torch.cat([pos, vel], -1)  # one Gather for both
        rel = (gather_agents(own, idx) - own[:, :, None]).permute(3, 0, 1, 2)  # [4,B,N,W]: position, velocity
        rel, rel_v = rel[:2], (rel[2:] if self.rel_vel else None)
        h = pair_mlp(self.net, rel, rel_v)  # [out,B,N,W]
        return (h * keep).amax(3).permute(1, 2, 0)


def pedestrian_key(pos: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """The `nearest` key of pedestrian k for pedestrian i [B,N,N]: their squared distance at pos [B,N,2], FAR for a
    padded k. The pedestrian itself is at distance 0, so it comes first (with any coincident with it). Each
    coordinate on its own and no mask of the diagonal: in a crowd these passes over all N² pairs are what the
    selection costs, so there are as few of them as can be."""
    dx = pairs(pos[None, ..., 0], pos[None, ..., 0])[0]  # [B,N,N], entry i,k = x^k - x^i
    dy = pairs(pos[None, ..., 1], pos[None, ..., 1])[0]
    return dx * dx + dy * dy + ((1 - mask) * FAR)[:, None, :]


class PVIExtractor(nn.Module):
    """PVI feature of each pedestrian from all vehicles of its scene (or its `neighbours` nearest), at any number of
    steps T."""

    def __init__(self, out: int, hidden: int, rel_vel: bool, neighbours: int = 0):
        super().__init__()
        self.rel_vel, self.neighbours = rel_vel, neighbours
        self.vehicle_state = mlp([2, out], final_activation=True)
        self.vehicle_weights = mlp([pair_inputs(rel_vel), hidden, hidden, 1])

    def forward(self, ped_pos: torch.Tensor, ped_vel: torch.Tensor, veh_pos: torch.Tensor, veh_vel: torch.Tensor,
                veh_mask: torch.Tensor) -> torch.Tensor:
        """ped_pos, ped_vel [B,N,T,2], veh_pos, veh_vel [B,M,T,2], veh_mask [B,M,T] -> [B,N,T,out]."""
        return pvi(self.vehicle_state, self.vehicle_weights, self.rel_vel, ped_pos, ped_vel, veh_pos, veh_vel,
                   veh_mask, self.neighbours)


def pvi(vehicle_state: nn.Module, vehicle_weights: nn.Module, rel_vel: bool, ped_pos: torch.Tensor,
        ped_vel: torch.Tensor, veh_pos: torch.Tensor, veh_vel: torch.Tensor, veh_mask: torch.Tensor,
        neighbours: int = 0) -> torch.Tensor:
    """The PVI aggregation with the given networks (see PVIExtractor.forward for the shapes), time-major inside:
    pairs [B,T,N,M], so that the sum over vehicles is one batched matrix product. With `neighbours`, over each
    pedestrian's nearest vehicles only (`vehicle_key`)."""
    if neighbours:
        return pvi_nearest(vehicle_state, vehicle_weights, rel_vel, ped_pos, ped_vel, veh_pos, veh_vel, veh_mask,
                           nearest_vehicles(ped_pos[:, :, -1], veh_pos, veh_mask, neighbours))
    mask_t = veh_mask.transpose(1, 2)  # [B,T,M]
    cf = lambda x: x.permute(3, 0, 2, 1)  # noqa: E731  [B,A,T,2] -> [2,B,T,A]
    rel = pairs(cf(ped_pos), cf(veh_pos))  # d^ij [2,B,T,N,M]
    state = vehicle_state(veh_vel).transpose(1, 2) * mask_t[..., None]  # m^j [B,T,M,out]
    rel_v = pairs(cf(ped_vel), cf(veh_vel)) if rel_vel else None
    weights = torch.sigmoid(pair_mlp(vehicle_weights, rel, rel_v)[0]) * mask_t[:, :, None]  # [B,T,N,M]
    return torch.matmul(weights, state).transpose(1, 2)  # [B,N,T,out]


def vehicle_key(ped_last: torch.Tensor, veh_pos: torch.Tensor, veh_mask: torch.Tensor) -> torch.Tensor:
    """The `nearest` key of vehicle j for pedestrian i [B,N,M]: the squared distance from the pedestrian's last
    position ped_last [B,N,2] to where the vehicle was last observed (veh_pos [B,M,T,2], veh_mask [B,M,T]), FAR
    for a vehicle never observed. One distance per pair, not one per step: in a crowd this pass over all N × M
    pairs is what the selection costs."""
    steps = torch.arange(1, veh_mask.shape[2] + 1, dtype=veh_mask.dtype, device=veh_mask.device)
    latest = (veh_mask * steps).amax(2, keepdim=True)  # [B,M,1], 0 when never observed
    at_latest = ((veh_mask * steps == latest) & (latest > 0)).to(veh_pos.dtype)  # [B,M,T] one-hot
    last = (veh_pos * at_latest[..., None]).sum(2).permute(2, 0, 1)  # [2,B,M]
    rel = pairs(ped_last.permute(2, 0, 1), last)  # [2,B,N,M]
    dist2 = (rel * rel).sum(0)
    seen = latest.transpose(1, 2) > 0  # [B,1,M]
    return torch.where(seen, dist2, torch.full_like(dist2, FAR))


def pvi_nearest(vehicle_state: nn.Module, vehicle_weights: nn.Module, rel_vel: bool, ped_pos: torch.Tensor,
                ped_vel: torch.Tensor, veh_pos: torch.Tensor, veh_vel: torch.Tensor, veh_mask: torch.Tensor,
                chosen: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """`pvi` over the vehicles `chosen` by `nearest` for each pedestrian: [B,N,T,out]."""
    idx, keep = chosen  # [B,N,W]
    # one Gather for all a vehicle carries: position, velocity, observed, movement state m^j (masked)
    carried = torch.cat([veh_pos, veh_vel, veh_mask[..., None], vehicle_state(veh_vel) * veh_mask[..., None]], -1)
    near = gather_agents(carried, idx)  # [B,N,W,T,5+out]
    observed, state = near[..., 4] * keep[..., None], near[..., 5:]  # [B,N,W,T], [B,N,W,T,out]
    to_cf = lambda x: x.permute(4, 0, 1, 2, 3)  # noqa: E731  [B,N,W,T,2] -> [2,B,N,W,T]
    rel = to_cf(near[..., 0:2] - ped_pos[:, :, None])
    rel_v = to_cf(near[..., 2:4] - ped_vel[:, :, None]) if rel_vel else None
    weights = torch.sigmoid(pair_mlp(vehicle_weights, rel, rel_v)[0]) * observed  # [B,N,W,T]
    return (weights[..., None] * state).sum(2)  # [B,N,T,out]
