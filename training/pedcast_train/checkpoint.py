"""Training checkpoints (`best.pt`, `last.pt`, `seed-records/*.pt`): the model's family, config and weights, and
whatever else the run keeps (optimizer state, history, ...).

Written by train.py, read by train.py (`--init`, `--resume`), export.py, parity.py, evaluate.py and seeds.py. In
a module of its own, importing only `models` and `contract`, so that reading a checkpoint does not import train.py,
which imports evaluate.py (evaluate importing train for `load_checkpoint` was an import cycle).
"""
from __future__ import annotations

from pathlib import Path

import torch

from . import models
from .contract import ContractModel


def load_checkpoint(path: Path) -> tuple[ContractModel, dict]:
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    model = models.rebuild(ckpt["family"], ckpt["config"])
    model.load_state_dict(ckpt["model"])
    model.eval()
    return model, ckpt


def save_checkpoint(path: Path, model: ContractModel, **extra) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"family": type(model).__name__, "config": model.config(), "model": model.state_dict(), **extra}, tmp)
    tmp.replace(path)  # atomic: a run killed mid-write keeps the previous checkpoint
