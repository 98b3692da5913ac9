"""Model families under contract v1, one module per family, and the registry of shipped model names."""
from __future__ import annotations

from ..contract import ContractModel
from .conv import CONV_MODELS, ConvPredictor
from .linear import LinearExtrapolation

FAMILIES: dict[str, type[ContractModel]] = {
    "LinearExtrapolation": LinearExtrapolation,
    "ConvPredictor": ConvPredictor,
}


def build(name: str) -> ContractModel:
    """The model shipped as `models/<name>.onnx`, untrained."""
    if name == "linear":
        return LinearExtrapolation()
    if name in CONV_MODELS:
        return ConvPredictor(name=name, **CONV_MODELS[name])
    raise ValueError(f"unknown model {name!r}; known: {', '.join(names())}")


def rebuild(family: str, config: dict) -> ContractModel:
    """A model from a checkpoint's family name and config."""
    return FAMILIES[family](**config)


def names() -> list[str]:
    return ["linear", *CONV_MODELS]
