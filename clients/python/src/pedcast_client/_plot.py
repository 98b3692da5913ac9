"""`plot(scene, forecast)`: a forecast drawn over its scene with matplotlib, for notebooks and reports.

matplotlib is the optional extra `[plot]` (`pip install "./clients/python[plot]"`): it is imported when `plot` is
called, never when pedcast_client is, so the client installs and imports without it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from ._convert import Forecast, predict_request, type_name
from .proto import predictor_pb2 as pb

if TYPE_CHECKING:  # pragma: no cover - types only
    from matplotlib.axes import Axes

# A plan without a footprint is a passenger car (proto: Plan.footprint).
_CAR = (4.5, 1.8)
_MISSING = "pedcast_client.plot needs matplotlib: pip install \"pedcast-client[plot]\" (or matplotlib itself)"


def plot(scene: Mapping[str, Any] | pb.PredictRequest, forecast: Forecast, ax: Axes | None = None, *, samples: bool = True,
         modes: bool = True, ellipses: bool = True, conflicts: bool = True, max_samples: int | None = None,
         legend: bool = True, title: str | None = None) -> Axes:
    """Draws `forecast` over `scene` (the REST body or PredictRequest it was asked with) on `ax`, or on a new
    figure's axes (8 x 8 inches), and returns the axes (`ax.figure` is the figure: `.savefig("f.png")`).

    What it draws, metres in the scene's frame, equal aspect:
    - the observed tracks of the frames: each predicted pedestrian in its own colour (a dot at t0), the other
      pedestrians in grey, vehicles in black with their footprint at t0 (4.5 m x 1.8 m, along their last heading);
    - per predicted pedestrian, the samples (thin; at most `max_samples` of them), the mean (dashed), the modes
      (`output.modes`: width by probability, the probability at the end) and the 90% ellipse of each step's
      Gaussian (`output.gaussian`);
    - with `output.conflicts`: each vehicle's future the conflicts were scored against (its plan, else its last
      velocity held, dotted) and, for each pedestrian whose conflict with it has a `first_step`, the vehicle's
      footprint at that step and a red cross at the pedestrian's mean there, with the conflict's probability.

    Each part can be left out (`samples=False`, ...). matplotlib is imported here: ImportError says how to get it.
    """
    try:
        import matplotlib.pyplot as plt
        from matplotlib.patches import Ellipse, Polygon
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(_MISSING) from e

    req = predict_request(scene)
    if ax is None:
        _, ax = plt.subplots(figsize=(8, 8))
    tracks = _tracks(req)
    predicted = {pid: i for i, pid in enumerate(forecast.ids)}
    colours = plt.get_cmap("tab10")
    seen: list[np.ndarray] = []  # the points the view must hold

    # observed tracks
    for aid, (kind, pts) in tracks.items():
        xy = np.array(pts)
        if aid in predicted:
            c = colours(predicted[aid] % 10)
            ax.plot(xy[:, 0], xy[:, 1], "-", color=c, lw=1.6, zorder=4)
            ax.plot(xy[-1, 0], xy[-1, 1], "o", color=c, ms=4, zorder=5)
            seen.append(xy)
        elif kind == "vehicle":
            ax.plot(xy[:, 0], xy[:, 1], "-", color="black", lw=1.6, zorder=4)
            heading = _heading(xy[-2], xy[-1]) if len(xy) > 1 else 0.0
            ax.add_patch(Polygon(_box(xy[-1], heading, *_CAR), closed=True, fc="0.75", ec="black", lw=1, zorder=3))
            ax.annotate(aid, xy[-1], fontsize=7, xytext=(3, 3), textcoords="offset points")
        else:
            ax.plot(xy[:, 0], xy[:, 1], "-", color="0.6", lw=1, zorder=2)

    # the forecast, per pedestrian
    for i, pid in enumerate(forecast.ids):
        c = colours(i % 10)
        start = np.array(tracks[pid][1][-1]) if pid in tracks else forecast.mean[i, 0]

        def path(traj: np.ndarray, start: np.ndarray = start) -> np.ndarray:  # from the observed position at t0
            return np.vstack([start, traj])

        if samples and forecast.samples.shape[1]:
            for s in forecast.samples[i, :max_samples]:
                p = path(s)
                ax.plot(p[:, 0], p[:, 1], "-", color=c, lw=0.5, alpha=0.3, zorder=1)
        m = path(forecast.mean[i])
        seen.append(m)
        if samples and forecast.samples.shape[1]:
            seen.append(forecast.samples[i, :max_samples].reshape(-1, 2))
        ax.plot(m[:, 0], m[:, 1], "--", color=c, lw=1.2, zorder=6)
        if modes and forecast.modes is not None:
            for k in range(int(forecast.modes.count[i])):
                prob = float(forecast.modes.probabilities[i, k])
                p = path(forecast.modes.trajectories[i, k])
                ax.plot(p[:, 0], p[:, 1], "-", color=c, lw=1 + 3 * prob, alpha=0.9, zorder=7)
                ax.annotate(f"{prob:.2f}", p[-1], fontsize=7, color=c, xytext=(2, 2), textcoords="offset points")
        if ellipses and forecast.gaussians is not None:
            g = forecast.gaussians
            for k in range(g.mean.shape[1]):
                ax.add_patch(Ellipse(tuple(g.mean[i, k]), 2 * g.semi_major[i, k], 2 * g.semi_minor[i, k],
                                     angle=math.degrees(g.angle[i, k]), fc=c, ec=c, alpha=0.12, lw=0.6, zorder=1))

    # conflicts: the vehicles' futures they were scored against, and where each first happens
    if conflicts and any(p.conflicts for p in forecast.raw.pedestrians):
        futures = _futures(req, tracks, forecast)
        for future, _ in futures.values():
            ax.plot(future[:, 0], future[:, 1], ":", color="black", lw=1.2, zorder=4)
        marked = False
        for i, p in enumerate(forecast.raw.pedestrians):
            for cf in p.conflicts:
                if not cf.HasField("first_step") or cf.vehicle not in futures:
                    continue
                step = cf.first_step - 1
                future, size = futures[cf.vehicle]
                heading = _heading(future[max(step - 1, 0)], future[max(step, 1)])
                box = _box(future[step], heading, *size)
                ax.add_patch(Polygon(box, closed=True, fc="red", ec="red", alpha=0.15, lw=1, zorder=3))
                seen.append(box)
                at = forecast.mean[i, step]
                ax.plot(at[0], at[1], "x", color="red", ms=9, mew=2.2, zorder=9, label=None if marked else "first conflict step")
                ax.annotate(f"{cf.vehicle} {cf.probability:.2f}", at, fontsize=7, color="red", xytext=(4, -9),
                            textcoords="offset points", zorder=9)
                marked = True

    # the view: the pedestrians' tracks and forecasts, and the conflicts' footprints, not the vehicles' whole futures
    if seen:
        pts = np.vstack(seen)
        pts = pts[np.isfinite(pts).all(axis=1)]
        lo, hi = pts.min(axis=0) - 3.0, pts.max(axis=0) + 3.0
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, lw=0.3, alpha=0.5)
    ax.set_title(title if title is not None else f"{forecast.model} at t0 = {forecast.t0:g} s, seed {forecast.seed}")
    if legend:
        from matplotlib.lines import Line2D

        handles = [Line2D([], [], color="0.3", lw=1.6, label="observed"), Line2D([], [], color="0.3", lw=0.5, label="samples"),
                   Line2D([], [], color="0.3", ls="--", lw=1.2, label="mean")]
        if modes and forecast.modes is not None:
            handles.append(Line2D([], [], color="0.3", lw=3, label="modes (probability)"))
        if ellipses and forecast.gaussians is not None:
            handles.append(Ellipse((0, 0), 1, 1, fc="0.3", alpha=0.25, label="90% ellipses"))
        handles += [h for h in ax.get_lines() if h.get_label() == "first conflict step"]
        ax.legend(handles=handles, loc="best", fontsize=8)
    return ax


def _tracks(req: pb.PredictRequest) -> dict[str, tuple[str, list[tuple[float, float]]]]:
    """Per agent id, its type word and its positions, oldest first (frames sorted by time)."""
    out: dict[str, tuple[str, list[tuple[float, float]]]] = {}
    for f in sorted(req.frames, key=lambda f: f.t):
        for a in f.agents:
            out.setdefault(a.id, (type_name(a.type), []))[1].append((a.x, a.y))
    return out


def _futures(req: pb.PredictRequest, tracks: dict[str, tuple[str, list[tuple[float, float]]]],
             forecast: Forecast) -> dict[str, tuple[np.ndarray, tuple[float, float]]]:
    """The vehicles' futures the server scores conflicts against: each plan, and each vehicle observed at t0 without
    one, its last velocity held over the horizon (12 x 2 positions, with its footprint)."""
    out: dict[str, tuple[np.ndarray, tuple[float, float]]] = {}
    for p in req.plans:
        size = (p.footprint.length, p.footprint.width) if p.HasField("footprint") else _CAR
        out[p.id] = (np.array(p.path, dtype=np.float64).reshape(-1, 2), size)
    frames = sorted(req.frames, key=lambda f: f.t)
    if not frames:
        return out
    last, dts = frames[-1], np.asarray(forecast.horizon, dtype=np.float64) - forecast.t0
    for a in last.agents:
        if a.type != pb.AGENT_TYPE_VEHICLE or a.id in out:
            continue
        before = [(f.t, ag) for f in frames[:-1] for ag in f.agents if ag.id == a.id]
        if not before:
            continue
        t, prev = before[-1]
        v = (np.array([a.x - prev.x, a.y - prev.y])) / max(last.t - t, 1e-9)
        out[a.id] = (np.array([a.x, a.y]) + dts[:, None] * v, _CAR)
    return out


def _heading(a: Any, b: Any) -> float:
    return math.atan2(float(b[1]) - float(a[1]), float(b[0]) - float(a[0]))


def _box(centre: Any, heading: float, length: float, width: float) -> np.ndarray:
    """The 4 corners of a footprint centred on `centre`, its length along `heading`."""
    c, s = math.cos(heading), math.sin(heading)
    half = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [length / 2, width / 2]
    return np.asarray(centre, dtype=np.float64) + half @ np.array([[c, s], [-s, c]])
