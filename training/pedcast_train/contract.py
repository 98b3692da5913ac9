"""The pedcast ONNX contract v1 (see models/README.md): the time grid, names, shapes, metadata, and the base class
every model family implements. The service relies on exactly what is written here; the rest of the package
(data.py, the models, export.py) imports these constants from this module."""
from __future__ import annotations

import torch
from torch import nn

from .neighbour_input import NEIGHBOUR_INPUT_KEY, NEIGHBOUR_INPUTS

OBS_LEN = 8  # observed steps
PRED_LEN = 12  # predicted steps
SEQ_LEN = OBS_LEN + PRED_LEN
DT = 0.4  # seconds between steps

CONTRACT_VERSION = "1"
CONTRACT_VERSION_SCENE_NOISE = "1.1"  # v1 plus `pedcast.scene_noise_dim` and `pedcast.joint` (models/README.md)
CONTRACT_VERSION_NEIGHBOURS = "1.2"  # v1.1 plus `pedcast.neighbours` and `pedcast.vehicle_neighbours`
# v1.2 plus optional inputs and outputs, each declared by its own metadata key (issue 43). The first of them: the
# vehicles' planned futures, `veh_future` [B,M,12,2] and `veh_future_mask` [B,M,12], declared by
# `pedcast.uses_plans` = "true" (models/README.md, "v1.3").
CONTRACT_VERSION_OPTIONAL = "1.3"
INPUTS = ("ped_obs", "ped_mask", "veh_obs", "veh_mask", "noise")
PLAN_INPUTS = ("veh_future", "veh_future_mask")  # v1.3, with `pedcast.uses_plans` = "true": after the five
USES_PLANS_KEY = "pedcast.uses_plans"
OUTPUT = "pred"
DYNAMIC_AXES = {
    "ped_obs": {0: "B", 1: "N"},
    "ped_mask": {0: "B", 1: "N"},
    "veh_obs": {0: "B", 1: "M"},
    "veh_mask": {0: "B", 1: "M"},
    "noise": {0: "B", 1: "S", 2: "N"},
    "pred": {0: "B", 1: "S", 2: "N"},
}
PLAN_DYNAMIC_AXES = {
    "veh_future": {0: "B", 1: "M"},
    "veh_future_mask": {0: "B", 1: "M"},
}
# v1.3, with `pedcast.neighbour_input` = "true": the agents each pedestrian's interactions see, chosen outside the
# graph (neighbour_input.neighbour_indices), after the five and any plans
NEIGHBOUR_DYNAMIC_AXES = {
    "ped_neighbours": {0: "B", 1: "N", 2: "W"},
    "veh_neighbours": {0: "B", 1: "N", 2: "W_v"},
}


def inputs_of(model: ContractModel) -> tuple[str, ...]:
    """The graph inputs of a model's file, in order: the five of v1, then the plans where it reads them, then the
    neighbours where it is given them."""
    return INPUTS + (PLAN_INPUTS if model.uses_plans else ()) + (NEIGHBOUR_INPUTS if model.neighbour_input else ())


class ContractModel(nn.Module):
    """A trajectory model under contract v1.

    forward(ped_obs [B,N,8,2], ped_mask [B,N], veh_obs [B,M,8,2], veh_mask [B,M,8], noise [B,S,N,K])
        -> pred [B,S,N,12,2], absolute future positions in the input frame.
    Subclasses set the class attributes and implement `forward`; trained ones also implement `loss`.
    """

    name: str = ""
    description: str = ""
    noise_dim: int = 2 * PRED_LEN  # K
    uses_vehicles: bool = False
    uses_social: bool = False
    stochastic: bool = True
    # contract v1.1: the last `scene_noise_dim` components of noise[b, s, i] are one draw per sample of the scene,
    # the same for every pedestrian i (draw_noise); `joint`: sample s of every pedestrian is one world
    scene_noise_dim: int = 0
    joint: bool = False
    # contract v1.2: how many nearest pedestrians / vehicles each pedestrian's interactions see (0: all of them)
    neighbours: int = 0
    vehicle_neighbours: int = 0
    # contract v1.3: forward also takes veh_future [B,M,12,2] and veh_future_mask [B,M,12] (optional in PyTorch:
    # None is no plan at all, mask 0)
    uses_plans: bool = False
    # contract v1.3: its file takes the neighbours of `neighbours` and `vehicle_neighbours` as inputs
    # (NEIGHBOUR_INPUTS) instead of choosing them in the graph; the PyTorch forward still chooses them itself
    neighbour_input: bool = False

    def loss(self, ped_obs: torch.Tensor, ped_mask: torch.Tensor, veh_obs: torch.Tensor, veh_mask: torch.Tensor,
             ped_fut: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def config(self) -> dict:
        """Constructor arguments, stored in checkpoints so that a model can be rebuilt from one."""
        return {}


def metadata(model: ContractModel, trained_on: str) -> dict[str, str]:
    flag = lambda b: "true" if b else "false"  # noqa: E731
    v13 = model.uses_plans or model.neighbour_input
    v12 = model.neighbours > 0 or model.vehicle_neighbours > 0
    v11 = model.scene_noise_dim > 0 or model.joint or v12 or v13
    extra = {"pedcast.scene_noise_dim": str(model.scene_noise_dim), "pedcast.joint": flag(model.joint)} if v11 else {}
    if v12:
        extra |= {"pedcast.neighbours": str(model.neighbours),
                  "pedcast.vehicle_neighbours": str(model.vehicle_neighbours)}
    if model.uses_plans:
        extra[USES_PLANS_KEY] = "true"
    if model.neighbour_input:
        extra[NEIGHBOUR_INPUT_KEY] = "true"
    version = (CONTRACT_VERSION_OPTIONAL if v13 else CONTRACT_VERSION_NEIGHBOURS if v12
               else CONTRACT_VERSION_SCENE_NOISE if v11 else CONTRACT_VERSION)
    return {
        "pedcast.contract": version,
        "pedcast.model": model.name,
        "pedcast.obs_len": str(OBS_LEN),
        "pedcast.pred_len": str(PRED_LEN),
        "pedcast.dt": str(DT),
        "pedcast.uses_vehicles": flag(model.uses_vehicles),
        "pedcast.uses_social": flag(model.uses_social),
        "pedcast.stochastic": flag(model.stochastic),
        "pedcast.trained_on": trained_on,
        "pedcast.description": model.description,
        **extra,
    }


def draw_noise(b: int, s: int, n: int, k: int, scene_noise_dim: int = 0,
               generator: torch.Generator | None = None) -> torch.Tensor:
    """The contract's noise [B,S,N,K]: i.i.d. standard normal, except that the last `scene_noise_dim` components
    are one draw per (scene, sample), repeated for every pedestrian (v1.1). With 0 it is one `torch.randn` call,
    so that v1 models see exactly the draws they always saw for a seed."""
    if scene_noise_dim == 0:
        return torch.randn(b, s, n, k, generator=generator)
    own = torch.randn(b, s, n, k - scene_noise_dim, generator=generator)
    shared = torch.randn(b, s, 1, scene_noise_dim, generator=generator).expand(b, s, n, scene_noise_dim)
    return torch.cat([own, shared], -1)


def tie(x: torch.Tensor) -> torch.Tensor:
    """A zero that depends on `x`, finite for any finite `x`: added to an output, it keeps an input the model
    ignores in the exported graph (torch.onnx.export drops unused inputs, and the contract needs all five)."""
    return x.sum().clamp(-1.0, 1.0) * 0.0


def example_inputs(b: int = 2, n: int = 3, m: int = 2, s: int = 4, k: int = 2 * PRED_LEN,
                   seed: int = 0) -> tuple[torch.Tensor, ...]:
    """Small random contract inputs (walking pedestrians, driving vehicles) for export tracing and tests."""
    g = torch.Generator().manual_seed(seed)
    steps = torch.arange(OBS_LEN, dtype=torch.float32)[:, None]
    start = torch.randn(b, n, 1, 2, generator=g) * 5
    vel = torch.randn(b, n, 1, 2, generator=g) * 0.5
    ped = start + vel * steps + torch.randn(b, n, OBS_LEN, 2, generator=g) * 0.05
    vstart = torch.randn(b, m, 1, 2, generator=g) * 10
    vvel = torch.randn(b, m, 1, 2, generator=g) * 3
    veh = vstart + vvel * steps
    return (ped, torch.ones(b, n), veh, torch.ones(b, m, OBS_LEN), torch.randn(b, s, n, k, generator=g))


def no_plans(veh_obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """v1.3 plan inputs that say nothing: veh_future [B,M,12,2] zeros and veh_future_mask [B,M,12] all 0."""
    b, m = veh_obs.shape[0], veh_obs.shape[1]
    return (torch.zeros(b, m, PRED_LEN, 2, dtype=veh_obs.dtype, device=veh_obs.device),
            torch.zeros(b, m, PRED_LEN, dtype=veh_obs.dtype, device=veh_obs.device))


def example_plans(veh_obs: torch.Tensor, veh_mask: torch.Tensor, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Plan inputs for export tracing and tests: each vehicle's constant-velocity future from its last two observed
    steps, given (mask 1) at random steps of about half the vehicles, garbage where the mask is 0."""
    g = torch.Generator().manual_seed(seed + 1)
    b, m = veh_obs.shape[0], veh_obs.shape[1]
    vel = (veh_obs[:, :, -1] - veh_obs[:, :, -2]) * (veh_mask[:, :, -1] * veh_mask[:, :, -2])[..., None]
    steps = torch.arange(1, PRED_LEN + 1, dtype=veh_obs.dtype)[:, None]
    future = veh_obs[:, :, -1:] + vel[:, :, None] * steps
    planned = (torch.rand(b, m, 1, generator=g) < 0.5).to(veh_obs.dtype)
    mask = planned * (torch.rand(b, m, PRED_LEN, generator=g) < 0.9).to(veh_obs.dtype)
    future = torch.where(mask[..., None] > 0.5, future, torch.randn(b, m, PRED_LEN, 2, generator=g) * 50)
    return future, mask
