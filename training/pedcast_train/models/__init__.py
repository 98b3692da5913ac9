"""Model families under contract v1, one module per family, and the registry of shipped model names.

`REGISTRY` is the one table of what `models/<name>.onnx` is: name -> (family class, constructor arguments).
Its order is the order in which `names()` lists the models.
"""
from __future__ import annotations

from ..contract import ContractModel
from .conv import CONV_MODELS, ConvPredictor
from .linear import LinearExtrapolation
from .lstm import LSTM_MODELS, LSTMPredictor
from .plan import PlanConvPredictor
from .social_gan import SocialGAN
from .social_lstm import SocialLSTM

FAMILIES: dict[str, type[ContractModel]] = {
    cls.__name__: cls for cls in (LinearExtrapolation, ConvPredictor, LSTMPredictor, SocialLSTM, SocialGAN,
                                  PlanConvPredictor)
}
VELOCITY_VARIANTS = {
    "pvi-conv-vel": dict(CONV_MODELS["pvi-conv"], rel_vel=True,
                         description="PVI-Conv whose interaction inputs add relative velocity to relative position."),
    "si-pvi-conv-vel": dict(CONV_MODELS["si-pvi-conv"], rel_vel=True,
                            description="SI-PVI-Conv whose interaction inputs add relative velocity to relative "
                                        "position."),
    "si-conv-vel": dict(CONV_MODELS["social-iwstcnn"], rel_vel=True,
                        description="Social-IWSTCNN whose interaction inputs add relative velocity to relative "
                                    "position (the no-PVI twin of si-pvi-conv-vel)."),
}
# The convolutional family with samples that are coherent over the 12 steps (conv.py, `sampler`).
SAMPLER_VARIANTS = {
    "si-pvi-conv-vel-corr": dict(VELOCITY_VARIANTS["si-pvi-conv-vel"], sampler="corr",
                                 description="SI-PVI-Conv-vel whose per-step Gaussian samples are correlated over "
                                             "the 12 steps by a learned time correlation (K = 24)."),
    "si-pvi-conv-vel-latent": dict(VELOCITY_VARIANTS["si-pvi-conv-vel"], sampler="latent",
                                   description="SI-PVI-Conv-vel backbone with a per-sample 16-d latent decoded into "
                                               "the whole future, trained with the variety loss (K = 16)."),
    "si-conv-vel-latent": dict(VELOCITY_VARIANTS["si-conv-vel"], sampler="latent",
                               description="SI-Conv-vel backbone with a per-sample 16-d latent decoded into the whole "
                                           "future (the no-PVI twin of si-pvi-conv-vel-latent; K = 16)."),
}
# Samples that are joint worlds (contract v1.1, conv.py "world"): one latent per sample of the scene (issue 30).
JOINT_VARIANTS = {
    "si-pvi-conv-vel-world": dict(VELOCITY_VARIANTS["si-pvi-conv-vel"], sampler="world", scene_weight=1.0,
                                  description="SI-PVI-Conv-vel backbone with one 16-d latent per sample shared by "
                                              "the scene's pedestrians (joint worlds), trained with the per-"
                                              "pedestrian and the scene variety loss (K = 16, all shared)."),
    "si-pvi-conv-vel-joint": dict(VELOCITY_VARIANTS["si-pvi-conv-vel"], sampler="world", scene_weight=1.0,
                                  collision_weight=1.0,
                                  description="si-pvi-conv-vel-world trained with a hinge on pedestrians of one "
                                              "world closer than 0.3 m (joint worlds; K = 16, all shared)."),
}
# Interactions limited to each pedestrian's nearest agents (contract v1.2, interactions.nearest; issue 31): a scene
# costs N·k pairs instead of N². k = 8 pedestrians by measurement (`python -m pedcast_train.neighbourhood`, in
# models/MODELS.md "Neighbourhoods"); 8 vehicles, more than any DUT pedestrian has within 20 m, so that on DUT the
# vehicle stream is its full-pair twin's and only a crowd of vehicles is cut.
NEIGHBOURS, VEHICLE_NEIGHBOURS = 8, 8
NEIGHBOURHOOD_VARIANTS = {
    "si-pvi-conv-vel-latent-k8": (ConvPredictor, dict(
        SAMPLER_VARIANTS["si-pvi-conv-vel-latent"], neighbours=NEIGHBOURS, vehicle_neighbours=VEHICLE_NEIGHBOURS,
        description="si-pvi-conv-vel-latent whose interactions see each pedestrian's 8 nearest pedestrians and 8 "
                    "nearest vehicles (N·k pairs, not N²; K = 16).")),
    "si-pvi-lstm-vel-k8": (LSTMPredictor, dict(
        LSTM_MODELS["si-pvi-lstm-vel"], neighbours=NEIGHBOURS, vehicle_neighbours=VEHICLE_NEIGHBOURS,
        description="si-pvi-lstm-vel whose interactions see each pedestrian's 8 nearest pedestrians and 8 nearest "
                    "vehicles (N·k pairs, not N²).")),
}
# Plan-aware forecasts (contract v1.3, issue 43; models/plan.py): the default's backbone with a PVI-style extractor
# over the vehicles' planned futures (`veh_future`, `veh_future_mask`), trained with the true futures as plans.
PLAN_VARIANTS = {
    "si-pvi-conv-vel-latent-plan": (PlanConvPredictor, dict(
        SAMPLER_VARIANTS["si-pvi-conv-vel-latent"],
        description="si-pvi-conv-vel-latent plus a PVI extractor over the vehicles' planned futures (contract v1.3 "
                    "veh_future), trained on DUT fit with the true futures as plans, each dropped at random "
                    "(K = 16).")),
}

REGISTRY: dict[str, tuple[type[ContractModel], dict]] = {
    "linear": (LinearExtrapolation, {}),
    **{name: (ConvPredictor, config) for name, config in CONV_MODELS.items()},
    **{name: (ConvPredictor, config) for name, config in VELOCITY_VARIANTS.items()},
    **{name: (ConvPredictor, config) for name, config in SAMPLER_VARIANTS.items()},
    **{name: (ConvPredictor, config) for name, config in JOINT_VARIANTS.items()},
    **{name: (LSTMPredictor, config) for name, config in LSTM_MODELS.items()},
    "social-lstm": (SocialLSTM, {}),
    "social-gan": (SocialGAN, {}),
    **NEIGHBOURHOOD_VARIANTS,
    **PLAN_VARIANTS,
}

# What each shipped model is for, written into its file (`pedcast.use_for`) and served by `GET /v1/models`; the
# measured grounds are in models/MODELS.md ("Which model for what").
_ABLATION = "an ablation of Zhang & Berger's tables (which interaction or input helps), for comparison"
_BASELINE = "a published baseline of Zhang & Berger's Table I, for comparison"
USE_FOR = {
    "si-pvi-conv-vel-latent": "the default: the most accurate PVI model on DUT val within 1 ms per typical scene "
                              "(the rule in models/MODELS.md); its 20 samples are 20 coherent paths",
    "si-pvi-conv-vel-joint": "the default for joint use (sessions, simulations, output.worlds): its sample s of every "
                             "pedestrian is one world of the scene (the rule in models/MODELS.md)",
    "si-pvi-conv-vel-latent-plan": "plans: the default's design that also reads where the vehicles will go "
                                   "(veh_future, contract v1.3); without plans it forecasts as the default",
    "linear": "a deterministic reference: closed form, the same numbers for any seed",
    "si-pvi-conv-vel-latent-k8": "crowds: the default's design on each pedestrian's 8 nearest pedestrians and "
                                 "vehicles, so cost grows with N, not N² (admits thousands of pedestrians)",
    "si-pvi-lstm-vel-k8": "crowds, sequential: si-pvi-lstm-vel on each pedestrian's 8 nearest pedestrians and "
                          "vehicles",
    "conv": "the cheapest learned forecast (each pedestrian alone, no interactions)",
    "pvi-conv": "a cheap learned forecast that reads the vehicles (no pedestrian interactions)",
    "si-pvi-conv": "Zhang & Berger's proposed convolutional model, for comparison with the paper",
    "si-pvi-lstm": "Zhang & Berger's proposed LSTM model, for comparison with the paper",
    "social-lstm": _BASELINE, "social-gan": _BASELINE, "social-stgcnn": _BASELINE, "social-iwstcnn": _BASELINE,
    **{name: _ABLATION for name in ("lstm", "si-lstm", "si-lstm-vel", "si-pvi-lstm-vel", "pvi-conv-vel",
                                    "si-conv-vel", "si-pvi-conv-vel", "si-pvi-conv-vel-corr", "si-conv-vel-latent")},
}


def build(name: str) -> ContractModel:
    """The model shipped as `models/<name>.onnx`, untrained."""
    if name not in REGISTRY:
        raise ValueError(f"unknown model {name!r}; known: {', '.join(names())}")
    family, config = REGISTRY[name]
    return family(name=name, **config)


def rebuild(family: str, config: dict) -> ContractModel:
    """A model from a checkpoint's family name and config."""
    return FAMILIES[family](**config)


def names() -> list[str]:
    return list(REGISTRY)
