"""Model families under contract v1, one module per family, and the registry of shipped model names."""
from __future__ import annotations

from ..contract import ContractModel
from .conv import CONV_MODELS, ConvPredictor
from .linear import LinearExtrapolation
from .lstm import LSTM_MODELS, LSTMPredictor
from .social_gan import SocialGAN
from .social_lstm import SocialLSTM

FAMILIES: dict[str, type[ContractModel]] = {
    cls.__name__: cls for cls in (LinearExtrapolation, ConvPredictor, LSTMPredictor, SocialLSTM, SocialGAN)
}
VELOCITY_VARIANTS = {
    "pvi-conv-vel": dict(CONV_MODELS["pvi-conv"], rel_vel=True,
                         description="PVI-Conv whose interaction inputs add relative velocity to relative position."),
    "si-pvi-conv-vel": dict(CONV_MODELS["si-pvi-conv"], rel_vel=True,
                            description="SI-PVI-Conv whose interaction inputs add relative velocity to relative "
                                        "position."),
}


def build(name: str) -> ContractModel:
    """The model shipped as `models/<name>.onnx`, untrained."""
    if name == "linear":
        return LinearExtrapolation()
    if name in CONV_MODELS:
        return ConvPredictor(name=name, **CONV_MODELS[name])
    if name in VELOCITY_VARIANTS:
        return ConvPredictor(name=name, **VELOCITY_VARIANTS[name])
    if name in LSTM_MODELS:
        return LSTMPredictor(name=name, **LSTM_MODELS[name])
    if name == "social-lstm":
        return SocialLSTM()
    if name == "social-gan":
        return SocialGAN()
    raise ValueError(f"unknown model {name!r}; known: {', '.join(names())}")


def rebuild(family: str, config: dict) -> ContractModel:
    """A model from a checkpoint's family name and config."""
    return FAMILIES[family](**config)


def names() -> list[str]:
    return ["linear", *CONV_MODELS, *VELOCITY_VARIANTS, *LSTM_MODELS, "social-lstm", "social-gan"]
