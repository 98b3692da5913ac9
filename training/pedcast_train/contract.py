"""The pedcast ONNX contract v1 (see models/README.md): the time grid, names, shapes, metadata, and the base class
every model family implements. The service relies on exactly what is written here; the rest of the package
(data.py, the models, export.py) imports these constants from this module."""
from __future__ import annotations

import torch
from torch import nn

OBS_LEN = 8  # observed steps
PRED_LEN = 12  # predicted steps
SEQ_LEN = OBS_LEN + PRED_LEN
DT = 0.4  # seconds between steps

CONTRACT_VERSION = "1"
CONTRACT_VERSION_SCENE_NOISE = "1.1"  # v1 plus `pedcast.scene_noise_dim` and `pedcast.joint` (models/README.md)
CONTRACT_VERSION_NEIGHBOURS = "1.2"  # v1.1 plus `pedcast.neighbours` and `pedcast.vehicle_neighbours`
INPUTS = ("ped_obs", "ped_mask", "veh_obs", "veh_mask", "noise")
OUTPUT = "pred"
DYNAMIC_AXES = {
    "ped_obs": {0: "B", 1: "N"},
    "ped_mask": {0: "B", 1: "N"},
    "veh_obs": {0: "B", 1: "M"},
    "veh_mask": {0: "B", 1: "M"},
    "noise": {0: "B", 1: "S", 2: "N"},
    "pred": {0: "B", 1: "S", 2: "N"},
}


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

    def loss(self, ped_obs: torch.Tensor, ped_mask: torch.Tensor, veh_obs: torch.Tensor, veh_mask: torch.Tensor,
             ped_fut: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def config(self) -> dict:
        """Constructor arguments, stored in checkpoints so that a model can be rebuilt from one."""
        return {}


def metadata(model: ContractModel, trained_on: str) -> dict[str, str]:
    flag = lambda b: "true" if b else "false"  # noqa: E731
    v12 = model.neighbours > 0 or model.vehicle_neighbours > 0
    v11 = model.scene_noise_dim > 0 or model.joint or v12
    extra = {"pedcast.scene_noise_dim": str(model.scene_noise_dim), "pedcast.joint": flag(model.joint)} if v11 else {}
    if v12:
        extra |= {"pedcast.neighbours": str(model.neighbours),
                  "pedcast.vehicle_neighbours": str(model.vehicle_neighbours)}
    version = CONTRACT_VERSION_NEIGHBOURS if v12 else CONTRACT_VERSION_SCENE_NOISE if v11 else CONTRACT_VERSION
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
