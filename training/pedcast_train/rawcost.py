"""Raw onnxruntime cost of every shipped model on the benchmark scenes (issue 10, part 1).

    python -m pedcast_train.rawcost                          # every models/*.onnx, typical and crowded scene
    python -m pedcast_train.rawcost --compare old.onnx=new.onnx --options   # side by side, per session option

The scenes are `examples/typical.json` (12 pedestrians, 6 vehicles, 20 samples) and `examples/crowded.json` (150,
40, 20), turned into contract tensors as the service does (a file that reads plans, contract v1.3, gets every
vehicle planned at constant velocity: `plan_feeds`) (src/validate.rs: agents in id order, centred on the mean
pedestrian position at t0). Sessions are built as the service builds them (src/model.rs): one thread, sequential,
ORT_ENABLE_ALL, no CPU arena, no memory pattern. Times are the median of `--repeats` runs of one scene (B = 1),
after warm-up, in µs per scene. Each model (or OLD=NEW pair) is timed in its own process, so that one model's
allocations do not change another's; an old and a new file are timed interleaved (round-robin), so that a shared
machine's load falls on both alike and their ratio holds.

The scenes that check a rewritten graph's answers are here too, for fast_export.py and chunking.py alike (as
contract feeds): `scene_feeds` for the benchmark scenes, `contract_scenes` for those of tests/test_contract.py.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

from .contract import INPUTS, OBS_LEN, PLAN_INPUTS, PRED_LEN
from .neighbour_input import feeds_with_neighbours

ROOT = Path(__file__).resolve().parents[2]
SCENES = {"typical": ROOT / "examples" / "typical.json", "crowded": ROOT / "examples" / "crowded.json"}


def scene_tensors(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]:
    """(ped_obs [1,N,8,2], ped_mask, veh_obs [1,M,8,2], veh_mask, num_samples, seed) of a request file whose 8
    frames all hold every agent (as the benchmark scenes do)."""
    req = json.loads(path.read_text())
    frames = req["frames"][-OBS_LEN:]
    tracks: dict[str, dict[str, list]] = {"pedestrian": {}, "vehicle": {}}
    for k, frame in enumerate(frames):
        for a in frame["agents"]:
            kind = "pedestrian" if a["type"] == "pedestrian" else "vehicle"
            tracks[kind].setdefault(str(a["id"]), [None] * OBS_LEN)[k] = (a["x"], a["y"])
    peds = [tracks["pedestrian"][i] for i in sorted(tracks["pedestrian"])]
    vehs = [tracks["vehicle"][i] for i in sorted(tracks["vehicle"])]
    origin = np.mean([p[-1] for p in peds], 0)
    ped = np.array(peds, np.float64) - origin
    veh = np.zeros((max(len(vehs), 1), OBS_LEN, 2))
    vmask = np.zeros((max(len(vehs), 1), OBS_LEN), np.float32)
    for j, v in enumerate(vehs):
        for k, q in enumerate(v):
            if q is not None:
                veh[j, k], vmask[j, k] = np.array(q) - origin, 1.0
    return (ped[None].astype(np.float32), np.ones((1, len(peds)), np.float32), veh[None].astype(np.float32),
            vmask[None], int(req.get("num_samples", 20)), int(req.get("seed", 0)))


def scene_feeds(name_or_path: str | Path, k: int, batch: int = 1, noise_seed: int = 0) -> dict[str, np.ndarray]:
    """Contract feeds of a benchmark scene ("typical", "crowded" or a file), repeated `batch` times, noise of K
    from a fixed seed."""
    path = SCENES.get(str(name_or_path), Path(name_or_path))
    ped, mask, veh, vmask, s, _ = scene_tensors(path)
    rep = lambda x: np.repeat(x, batch, 0)  # noqa: E731
    noise = np.random.default_rng(noise_seed).standard_normal((batch, s, ped.shape[1], k)).astype(np.float32)
    return {"ped_obs": rep(ped), "ped_mask": rep(mask), "veh_obs": rep(veh), "veh_mask": rep(vmask), "noise": noise}


def plan_feeds(feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Contract v1.3's plan inputs for a scene's feeds: every vehicle seen at the last two steps planned at constant
    velocity over the 12 steps (the cost does not depend on the values: every pair is computed)."""
    veh, vmask = feeds["veh_obs"], feeds["veh_mask"]
    seen = vmask[:, :, -1] * vmask[:, :, -2]  # [B,M]
    vel = (veh[:, :, -1] - veh[:, :, -2]) * seen[..., None]
    steps = np.arange(1, PRED_LEN + 1, dtype=np.float32)[:, None]
    future = (veh[:, :, -1:] + vel[:, :, None] * steps).astype(np.float32)
    mask = np.repeat(seen[:, :, None], PRED_LEN, 2).astype(np.float32)
    return {"veh_future": future * mask[..., None], "veh_future_mask": mask}


def feeds_for(sess: ort.InferenceSession, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """`feeds` plus the plans of `plan_feeds` where the session reads them, and the neighbours where it is given
    them (contract v1.3)."""
    names = {i.name for i in sess.get_inputs()}
    plans = set(PLAN_INPUTS) <= names and PLAN_INPUTS[0] not in feeds
    return feeds_with_neighbours(sess, feeds | plan_feeds(feeds) if plans else feeds)


def contract_scenes(k: int) -> list[dict[str, np.ndarray]]:
    """The scenes of tests/test_contract.py (the same generator and seeds) plus the padded two-scene batch, a
    lone pedestrian and an all-masked vehicle."""
    rng = np.random.default_rng(0)

    def scene(n: int, m: int, s: int = 6) -> dict[str, np.ndarray]:
        steps = np.arange(8, dtype=np.float32)[:, None]
        ped = (rng.normal(size=(1, n, 1, 2)) * 4 + rng.normal(size=(1, n, 1, 2)) * 0.5 * steps).astype(np.float32)
        veh = (rng.normal(size=(1, m, 1, 2)) * 8 + rng.normal(size=(1, m, 1, 2)) * 2.5 * steps).astype(np.float32)
        vmask = np.ones((1, m, 8), np.float32)
        vmask[0, 0, :3] = 0
        return {"ped_obs": ped, "ped_mask": np.ones((1, n), np.float32), "veh_obs": veh * vmask[..., None],
                "veh_mask": vmask, "noise": rng.normal(size=(1, s, n, k)).astype(np.float32)}

    out = [scene(5, 3), scene(4, 2), scene(6, 3), scene(3, 2), scene(1, 2), scene(4, 2)]
    a, b = scene(7, 4), scene(7, 4)
    b["ped_mask"][0, 4:] = 0
    b["veh_mask"][0, 2:] = 0
    out.append({key: np.concatenate([a[key], b[key]], 0) for key in INPUTS})
    lone = scene(1, 1)
    lone["veh_mask"][:] = 0
    out.append(lone)
    return out


def session(path: Path | str, level: str = "all", arena: bool = False, mem_pattern: bool = False,
            optimized_out: Path | None = None, threads: int = 1, spinning: bool = False, inter_op: bool = False,
            profile_prefix: str | None = None) -> ort.InferenceSession:
    """A session as the service builds it (one thread, sequential, ORT_ENABLE_ALL, no arena, no memory pattern,
    no spinning), unless told otherwise: `threads` intra-op threads, or with `inter_op` that many inter-op threads
    (independent nodes at once, ORT_PARALLEL) and one intra-op thread; ONNX Runtime's profile with
    `profile_prefix`."""
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1 if inter_op else threads
    opts.inter_op_num_threads = threads if inter_op else 1
    opts.execution_mode = ort.ExecutionMode.ORT_PARALLEL if inter_op else ort.ExecutionMode.ORT_SEQUENTIAL
    opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    if profile_prefix is not None:
        opts.enable_profiling = True
        opts.profile_file_prefix = profile_prefix
    opts.graph_optimization_level = {"disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
                                     "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
                                     "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
                                     "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL}[level]
    opts.enable_cpu_mem_arena = arena
    opts.enable_mem_pattern = mem_pattern
    if optimized_out is not None:
        opts.optimized_model_filepath = str(optimized_out)
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def noise_dim(sess: ort.InferenceSession) -> int:
    return int(next(i for i in sess.get_inputs() if i.name == "noise").shape[-1])


def median_us(runs: dict[str, tuple[ort.InferenceSession, dict]], repeats: int, budget_s: float = 20.0,
              batch: int = 1) -> dict[str, float]:
    """Median µs per scene of each (session, feeds), timed round-robin; at most about `budget_s` seconds each."""
    runs = {key: (sess, feeds_for(sess, feeds)) for key, (sess, feeds) in runs.items()}
    for sess, feeds in runs.values():  # warm-up, and a first estimate that bounds the repeats
        for _ in range(3):
            sess.run(["pred"], feeds)
    t = time.perf_counter()
    for sess, feeds in runs.values():
        sess.run(["pred"], feeds)
    per_round = max(time.perf_counter() - t, 1e-6)
    repeats = max(5, min(repeats, int(budget_s * len(runs) / per_round)))
    times: dict[str, list[float]] = {key: [] for key in runs}
    for _ in range(repeats):
        for key, (sess, feeds) in runs.items():
            t = time.perf_counter()
            sess.run(["pred"], feeds)
            times[key].append(time.perf_counter() - t)
    return {key: float(np.median(v) * 1e6 / batch) for key, v in times.items()}


def print_rows(pairs: list[tuple[str, Path]], args: argparse.Namespace) -> None:
    """Time one group: its files under the service's options or, with --options, each file under every variant
    below, all interleaved."""
    variants: list[tuple[str, dict]] = [("service (all)", {})]
    if args.options:
        variants += [("extended", {"level": "extended"}), ("basic", {"level": "basic"}),
                     ("disable", {"level": "disable"}),
                     ("all + arena + mem pattern", {"arena": True, "mem_pattern": True}),
                     ("offline (extended), loaded with disable", {"offline": True})]
    with tempfile.TemporaryDirectory() as tmp:
        sessions = {}
        for label, path in pairs:
            for vname, kw in variants:
                if kw.get("offline"):  # an offline-optimised file, as a service could ship it beside the model
                    offline = Path(tmp) / f"{path.stem}.offline.onnx"
                    session(path, level="extended", optimized_out=offline)
                    sessions[(label, vname)] = session(offline, level="disable")
                else:
                    sessions[(label, vname)] = session(path, **kw)
        cells: dict[tuple[str, str], list[float]] = {key: [] for key in sessions}
        for scene in ("typical", "crowded"):
            runs = {key: (sess, scene_feeds(scene, noise_dim(sess))) for key, sess in sessions.items()}
            for key, us in median_us(runs, args.repeats, args.budget).items():
                cells[key].append(us)
    for (label, vname), (typical, crowded) in cells.items():
        print(f"| `{label}` | {vname} | {typical:.0f} | {crowded:.0f} |", flush=True)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="*", type=Path, help="models to time (default: every models/*.onnx)")
    p.add_argument("--compare", action="append", default=[], metavar="OLD=NEW",
                   help="time OLD and NEW side by side (repeatable)")
    p.add_argument("--options", action="store_true",
                   help="also time each file under other session options (optimisation levels, CPU arena and memory "
                        "pattern, an offline-optimised file), interleaved")
    p.add_argument("--repeats", type=int, default=200)
    p.add_argument("--budget", type=float, default=8.0, help="seconds per file and scene, at most (about)")
    p.add_argument("--group", type=int, help=argparse.SUPPRESS)
    args = p.parse_args(argv)

    groups: list[list[tuple[str, Path]]] = []
    for spec in args.compare:
        old, new = spec.split("=")
        groups.append([(f"{Path(new).stem} old", Path(old)), (f"{Path(new).stem} new", Path(new))])
    if not args.compare:
        groups = [[(f.stem, f)] for f in (args.files or sorted((ROOT / "models").glob("*.onnx")))]
    if args.group is not None:  # the child: time one group, print its rows
        print_rows(groups[args.group], args)
        return 0
    print(f"onnxruntime {ort.__version__}, one thread; µs per scene (B = 1), median; "
          f"typical = 12 peds, 6 vehicles, 20 samples; crowded = 150 peds, 40 vehicles, 20 samples")
    print()
    print("| model | session | typical µs | crowded µs |")
    print("|---|---|---|---|", flush=True)
    for i in range(len(groups)):
        env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
        subprocess.run([sys.executable, "-m", "pedcast_train.rawcost", *sys.argv[1:], "--group", str(i)], check=True,
                       env=env)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
