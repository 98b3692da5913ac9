"""REST-shaped Python values to protobuf messages and back: scenes and options in, numpy forecasts out.

The client takes scenes in the REST JSON shape (a dict with "frames", as in examples/typical.json), so that a scene
written for `POST /v1/predict` goes to gRPC unchanged, and answers with numpy arrays, which is what a simulation or
an evaluation computes on. Every value keeps the protobuf message it came from (`.raw`) for the fields not wrapped.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Union

import numpy as np

from .proto import predictor_pb2 as pb

HORIZON = 12
_TYPES = {
    "pedestrian": pb.AGENT_TYPE_PEDESTRIAN,
    "vehicle": pb.AGENT_TYPE_VEHICLE,
    "cyclist": pb.AGENT_TYPE_CYCLIST,
    "other": pb.AGENT_TYPE_OTHER,
}
_TYPE_NAMES = {v: k for k, v in _TYPES.items()}

FrameLike = Union[Mapping[str, Any], "pb.Frame"]
OutputLike = Union[Mapping[str, Any], "pb.OutputOptions", None]


def agent_type(value: Any) -> int:
    """The AgentType of a REST type word ("pedestrian", ...) or an enum value. A word the API does not know maps to
    UNSPECIFIED, which the server refuses with `unknown_agent_type` at the agent's path: the client does not
    second-guess the server's rules."""
    if isinstance(value, int):
        return value
    return _TYPES.get(str(value), pb.AGENT_TYPE_UNSPECIFIED)


def type_name(value: int) -> str:
    """The REST word of an AgentType ("pedestrian", ...; "unspecified" for 0)."""
    return _TYPE_NAMES.get(value, "unspecified")


def frame(f: FrameLike) -> pb.Frame:
    """A REST frame {"t": s, "agents": [{"id", "type", "x", "y"}]} (or a pb.Frame, returned as is). REST ids may be
    integers; gRPC ids are text, and the server sorts both by their text, so 7 and "7" are the same agent."""
    if isinstance(f, pb.Frame):
        return f
    return pb.Frame(t=float(f["t"]), agents=[
        pb.Agent(id=str(a["id"]), type=agent_type(a["type"]), x=float(a["x"]), y=float(a["y"])) for a in f["agents"]
    ])


def frames(fs: Iterable[FrameLike]) -> list[pb.Frame]:
    return [frame(f) for f in fs]


def plan(p: Mapping[str, Any] | pb.Plan) -> pb.Plan:
    """A REST plan {"id", "path": 12 [x, y], "footprint": {"length", "width"}} as a pb.Plan (path flattened)."""
    if isinstance(p, pb.Plan):
        return p
    msg = pb.Plan(id=str(p["id"]), path=[float(v) for xy in p["path"] for v in xy])
    if p.get("footprint") is not None:
        msg.footprint.CopyFrom(pb.Footprint(length=float(p["footprint"]["length"]), width=float(p["footprint"]["width"])))
    return msg


def alternatives(a: Mapping[str, Any] | pb.Alternatives) -> pb.Alternatives:
    """REST `alternatives` {"vehicle", "paths": [12 [x, y], ...]} as pb.Alternatives (paths flattened)."""
    if isinstance(a, pb.Alternatives):
        return a
    return pb.Alternatives(vehicle=str(a["vehicle"]), paths=[pb.Path(xy=[float(v) for xy in p for v in xy]) for p in a["paths"]])


def output_options(o: OutputLike) -> pb.OutputOptions | None:
    """REST `output` {"samples", "modes", "gaussian", "worlds", "conflicts": {"margin", "threshold"}} as
    pb.OutputOptions; None (or {}) is none, the server's default (the samples only). Unknown keys raise here, as
    the REST API would refuse them, rather than being dropped silently."""
    if o is None:
        return None
    if isinstance(o, pb.OutputOptions):
        return o
    known = {"samples", "modes", "gaussian", "worlds", "conflicts"}
    unknown = set(o) - known
    if unknown:
        raise ValueError(f"unknown output option(s) {sorted(unknown)}; known: {sorted(known)}")
    msg = pb.OutputOptions()
    for key in ("samples", "gaussian"):
        if o.get(key) is not None:
            setattr(msg, key, bool(o[key]))
    for key in ("modes", "worlds"):
        if o.get(key) is not None:
            setattr(msg, key, int(o[key]))
    if o.get("conflicts") is not None:
        c = o["conflicts"]
        msg.conflicts.SetInParent()
        for key in ("margin", "threshold"):
            if c.get(key) is not None:
                setattr(msg.conflicts, key, float(c[key]))
    return msg


def predict_request(scene: Mapping[str, Any] | pb.PredictRequest, *, request_id: str = "", model: str | None = None,
                    num_samples: int | None = None, seed: int | None = None, output: OutputLike = None) -> pb.PredictRequest:
    """The PredictRequest of a REST body. The keyword arguments win over the scene's own "model", "num_samples",
    "seed" and "output" keys (typical.json carries a seed), so a REST body sent as is gets REST's answer."""
    if isinstance(scene, pb.PredictRequest):
        req = pb.PredictRequest()
        req.CopyFrom(scene)
        if request_id:
            req.request_id = request_id
    else:
        req = pb.PredictRequest(request_id=request_id, frames=frames(scene["frames"]), plans=[plan(p) for p in scene.get("plans") or ()])
        if scene.get("alternatives") is not None:
            req.alternatives.CopyFrom(alternatives(scene["alternatives"]))
        model = model if model is not None else scene.get("model")
        num_samples = num_samples if num_samples is not None else scene.get("num_samples")
        seed = seed if seed is not None else scene.get("seed")
        output = output if output is not None else scene.get("output")
    if model is not None:
        req.model = model
    if num_samples is not None:
        req.num_samples = int(num_samples)
    if seed is not None:
        req.seed = int(seed)
    out = output_options(output)
    if out is not None:
        req.output.CopyFrom(out)
    return req


@dataclass(frozen=True)
class ModelInfo:
    """One loaded model, as ListModels (and `GET /v1/models`) describe it; `raw` has every other field."""

    name: str
    version: str
    description: str
    stochastic: bool
    joint: bool
    uses_social: bool
    uses_vehicles: bool
    trained_on: str
    use_for: str
    uses_plans: bool  # its forecast reacts to the vehicles' plans (contract v1.3)
    raw: pb.ModelInfo = field(repr=False, compare=False)

    @classmethod
    def from_pb(cls, m: pb.ModelInfo) -> ModelInfo:
        return cls(m.name, m.version, m.description, m.stochastic, m.joint, m.uses_social, m.uses_vehicles, m.trained_on, m.use_for,
                   m.uses_plans, m)


@dataclass(frozen=True)
class Modes:
    """`output.modes`: per pedestrian at most k trajectories, most probable first. A pedestrian whose samples hold
    fewer distinct trajectories has fewer: its rows past `count[p]` are NaN, with probability 0."""

    trajectories: np.ndarray  # [P, k, 12, 2] float64
    probabilities: np.ndarray  # [P, k] float64
    count: np.ndarray  # [P] int
    samples: list[list[list[int]]]  # per pedestrian, per mode: the sample indices it stands for


@dataclass(frozen=True)
class Gaussians:
    """`output.gaussian`: each future step's mean and (unbiased) covariance of the samples times the model's variance
    scale at that step (`scale`: fitted so that the 90% ellipse holds 90%; 1 without one, and `cov / scale` is the
    samples' own covariance), and its 90% ellipse."""

    mean: np.ndarray  # [P, 12, 2]
    cov: np.ndarray  # [P, 12, 2, 2]
    semi_major: np.ndarray  # [P, 12]
    semi_minor: np.ndarray  # [P, 12]
    angle: np.ndarray  # [P, 12] radians from +x
    scale: np.ndarray | None = None  # [P, 12]


@dataclass(frozen=True)
class Worlds:
    """`output.worlds`: scene-level modes, sample `sample[w]` of every pedestrian, most probable first. `joint` is
    whether the model is joint: false, the worlds pair samples drawn each on its own and are no coherent scene."""

    probabilities: np.ndarray  # [W]
    sample: np.ndarray  # [W] int
    trajectories: np.ndarray  # [P, W, 12, 2]
    joint: bool = True


@dataclass(frozen=True)
class Forecast:
    """A forecast as numpy arrays. Positions are the server's float32 values (the REST numbers, rounded to 0.1 mm,
    to the nearest float32) widened to float64: `np.float32(rest_value) == value` holds exactly.

    `ids` lists the predicted pedestrians in the order the request first listed them; `samples` is [P, S, 12, 2]
    (S = 0 with output samples=false), `mean` [P, 12, 2], `horizon` the 12 future times. `skipped` is
    [(id, type word, reason)]. `modes`, `gaussians` and `worlds` are set when `output` asked for them. With
    `alternatives` in the request, `alternatives[k]` is the forecast for path k (its pedestrians; the rest is this
    one's), and `uses_plans` says whether the model reads plans (False: every alternative is the same forecast, with
    its own conflicts in `raw`). `routed_from` is set where the request named no model and its scene was a crowd: the
    default it would have gone to (`model` is the crowd model that answered instead)."""

    ids: list[str]
    samples: np.ndarray
    mean: np.ndarray
    horizon: np.ndarray
    t0: float
    seed: int
    model: str
    model_version: str
    num_samples: int
    observed_steps: np.ndarray
    skipped: list[tuple[str, str, str]]
    modes: Modes | None
    gaussians: Gaussians | None
    worlds: Worlds | None
    alternatives: list[Forecast]
    uses_plans: bool | None
    routed_from: str | None
    raw: pb.PredictResponse = field(repr=False, compare=False)

    @classmethod
    def from_pb(cls, r: pb.PredictResponse) -> Forecast:
        peds = list(r.pedestrians)
        n = len(peds)
        mean = np.array([p.mean for p in peds], dtype=np.float32).astype(np.float64).reshape(n, HORIZON, 2)
        per = [len(p.samples) // (HORIZON * 2) for p in peds]
        s = per[0] if per else 0
        samples = np.array([p.samples for p in peds], dtype=np.float32).astype(np.float64).reshape(n, s, HORIZON, 2)
        return cls(
            ids=[p.id for p in peds], samples=samples, mean=mean, horizon=np.array(r.horizon, dtype=np.float64), t0=r.t0,
            seed=r.seed, model=r.model, model_version=r.model_version, num_samples=r.num_samples,
            observed_steps=np.array([p.observed_steps for p in peds], dtype=np.int64),
            skipped=[(sk.id, type_name(sk.type), sk.reason) for sk in r.skipped],
            modes=_modes(peds), gaussians=_gaussians(peds), worlds=_worlds(r, peds),
            alternatives=[cls.from_pb(_alternative(r, a)) for a in r.alternatives],
            uses_plans=r.uses_plans if r.HasField("uses_plans") else None, routed_from=r.routed_from or None, raw=r,
        )


def _alternative(r: pb.PredictResponse, a: pb.AlternativeForecast) -> pb.PredictResponse:
    """An alternative's forecast as a response of its own: its pedestrians, and the rest of `r`."""
    return pb.PredictResponse(request_id=r.request_id, model=r.model, model_version=r.model_version, dt=r.dt, t0=r.t0,
                              horizon=r.horizon, num_samples=r.num_samples, seed=r.seed, pedestrians=a.pedestrians,
                              skipped=r.skipped)


def _modes(peds: list[pb.PedestrianForecast]) -> Modes | None:
    if not any(p.modes for p in peds):
        return None
    k = max(len(p.modes) for p in peds)
    traj = np.full((len(peds), k, HORIZON, 2), np.nan)
    prob = np.zeros((len(peds), k))
    for i, p in enumerate(peds):
        for j, m in enumerate(p.modes):
            traj[i, j] = np.array(m.trajectory, dtype=np.float32).reshape(HORIZON, 2)
            prob[i, j] = m.probability
    return Modes(traj, prob, np.array([len(p.modes) for p in peds]), [[list(m.samples) for m in p.modes] for p in peds])


def _gaussians(peds: list[pb.PedestrianForecast]) -> Gaussians | None:
    if not any(p.gaussian for p in peds):
        return None
    mean = np.array([[g.mean for g in p.gaussian] for p in peds], dtype=np.float64).reshape(len(peds), HORIZON, 2)
    c = np.array([[g.cov for g in p.gaussian] for p in peds], dtype=np.float64).reshape(len(peds), HORIZON, 3)
    cov = np.stack([np.stack([c[..., 0], c[..., 1]], -1), np.stack([c[..., 1], c[..., 2]], -1)], -2)
    get = lambda name: np.array([[getattr(g, name) for g in p.gaussian] for p in peds], dtype=np.float64)  # noqa: E731
    return Gaussians(mean, cov, get("semi_major"), get("semi_minor"), get("angle"), get("scale"))


def _worlds(r: pb.PredictResponse, peds: list[pb.PedestrianForecast]) -> Worlds | None:
    if not r.worlds:
        return None
    w = len(r.worlds)
    traj = np.array([p.worlds for p in peds], dtype=np.float32).astype(np.float64).reshape(len(peds), w, HORIZON, 2)
    joint = r.worlds_joint if r.HasField("worlds_joint") else True
    return Worlds(np.array([x.probability for x in r.worlds]), np.array([x.sample for x in r.worlds]), traj, joint)
