"""Rebuild the measured tables of models/MODELS.md from the shipped files.

    python -m pedcast_train.report            # evaluates every shipped model, rewrites the generated block

Every number in the block is printed by this command: accuracy from `evaluate.run_protocol` on the exported ONNX
file (DUT val for DUT models, the held-out test scene for ETH/UCY benchmark models), parameter counts and sizes
from the file, training facts from the `<model>.run.json` record that `export` copied beside it, and inference time
from onnxruntime on one thread.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort

from . import data
from .evaluate import onnx_predictor, run_protocol

MODELS_DIR = Path(__file__).resolve().parents[2] / "models"
BEGIN, END = "<!-- BEGIN GENERATED: python -m pedcast_train.report -->", "<!-- END GENERATED -->"
DUT_ORDER = ["linear", "conv", "social-stgcnn", "social-iwstcnn", "pvi-conv", "si-pvi-conv"]
# Published best-of-20 ADE/FDE (minimum per pedestrian), from ../shared/data/README.md
PUBLISHED = {
    "social-stgcnn": {"eth": (0.64, 1.11), "hotel": (0.49, 0.85), "univ": (0.44, 0.79), "zara1": (0.34, 0.53),
                      "zara2": (0.30, 0.48), "avg": (0.44, 0.75)},
}
CVM_S = {"eth": (0.86, 1.91), "hotel": (0.25, 0.46), "univ": (0.39, 0.82), "zara1": (0.31, 0.62),
         "zara2": (0.23, 0.48), "avg": (0.41, 0.86)}


def parameters(path: Path) -> int:
    proto = onnx.load(str(path))
    return int(sum(np.prod(t.dims) for t in proto.graph.initializer if t.data_type == onnx.TensorProto.FLOAT))


def microseconds_per_scene(path: Path, pedestrians: int = 12, vehicles: int = 6, samples: int = 20,
                           repeats: int = 200) -> float:
    """Median onnxruntime time of one scene on one thread (the typical benchmark scene's sizes)."""
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    k = sess.get_inputs()[4].shape[-1]
    rng = np.random.default_rng(0)
    steps = np.arange(8, dtype=np.float32)[:, None]
    feeds = {
        "ped_obs": (rng.normal(size=(1, pedestrians, 1, 2)) * 5 + 0.5 * steps).astype(np.float32),
        "ped_mask": np.ones((1, pedestrians), np.float32),
        "veh_obs": (rng.normal(size=(1, vehicles, 1, 2)) * 10 + 3 * steps).astype(np.float32),
        "veh_mask": np.ones((1, vehicles, 8), np.float32),
        "noise": rng.standard_normal((1, samples, pedestrians, k)).astype(np.float32),
    }
    for _ in range(20):
        sess.run(["pred"], feeds)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        sess.run(["pred"], feeds)
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e6)


def meta(path: Path) -> dict[str, str]:
    return {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}


def record(path: Path) -> dict | None:
    run = path.with_suffix(".run.json")
    return json.loads(run.read_text()) if run.exists() else None


def evaluate(path: Path, dataset: str, part: str, windows_cache: dict) -> dict:
    key = (dataset, part)
    if key not in windows_cache:
        windows_cache[key] = data.load(dataset, part)
    predict, k = onnx_predictor(path)
    return run_protocol(predict, windows_cache[key], k, seed=0)


def fmt(x: float) -> str:
    return f"{x:.3f}"


def training_cell(rec: dict | None) -> tuple[str, str, str]:
    if rec is None:
        return "none (closed form)", "–", "–"
    return (f"{rec['data']} train", f"{rec['best_epoch'] + 1} of {rec['epochs']}", f"{rec['wall_minutes']:.1f} min")


def dut_section(cache: dict) -> list[str]:
    rows = ["### DUT (pedestrians and vehicles): validation clips " + ", ".join(data.DUT_VAL_CLIPS), "",
            "Best-of-20 ADE/FDE in metres (minimum per pedestrian; per scene in the next column), the sample mean's "
            "ADE/FDE, and the vehicle proximity rate (share of predicted points within 1 m of a vehicle's true "
            "position at the same step, over steps where a vehicle is observed). Time: onnxruntime, one thread, "
            "one scene of 12 pedestrians, 6 vehicles, 20 samples (median of 200 runs).", "",
            "| model | params | file | trained on | best epoch | wall time | ADE / FDE | per-scene min ADE / FDE "
            "| mean ADE / FDE | vehicle proximity | µs / scene |",
            "|---|---|---|---|---|---|---|---|---|---|---|"]
    commands = []
    for name in DUT_ORDER + sorted(p.stem for p in MODELS_DIR.glob("*.onnx") if p.stem not in DUT_ORDER):
        path = MODELS_DIR / f"{name}.onnx"
        if not path.exists():
            continue
        m = evaluate(path, "dut", "val", cache)
        rec = record(path)
        trained, best, wall = training_cell(rec)
        rows.append(f"| `{name}` | {parameters(path)} | {path.stat().st_size / 1024:.1f} KiB | {trained} | {best} "
                    f"| {wall} | {fmt(m['ade'])} / {fmt(m['fde'])} | {fmt(m['ade_scene_min'])} / "
                    f"{fmt(m['fde_scene_min'])} | {fmt(m['ade_mean'])} / {fmt(m['fde_mean'])} "
                    f"| {m['vehicle_proximity_rate'] * 100:.2f}% | {microseconds_per_scene(path):.0f} |")
        if rec:
            commands.append(f"- `{name}`: `{rec['command']}`, then `python -m pedcast_train.export --checkpoint "
                            f"{_run_dir(rec)}/best.pt --out ../models/{name}.onnx`")
        else:
            commands.append(f"- `{name}`: `python -m pedcast_train.export --model {name} --out ../models/{name}.onnx "
                            f"--trained-on none`")
    cv = {b: run_protocol(_baseline(b), cache[("dut", "val")], 1, seed=0) for b in ("cv", "cvm-s")}
    rows.append(f"| CV (baseline, not shipped) | 0 | – | – | – | – | {fmt(cv['cv']['ade'])} / {fmt(cv['cv']['fde'])} "
                f"| – | – | {cv['cv']['vehicle_proximity_rate'] * 100:.2f}% | – |")
    rows.append(f"| CVM-S (baseline, not shipped) | 0 | – | – | – | – | {fmt(cv['cvm-s']['ade'])} / "
                f"{fmt(cv['cvm-s']['fde'])} | {fmt(cv['cvm-s']['ade_scene_min'])} / {fmt(cv['cvm-s']['fde_scene_min'])}"
                f" | {fmt(cv['cvm-s']['ade_mean'])} / {fmt(cv['cvm-s']['fde_mean'])} "
                f"| {cv['cvm-s']['vehicle_proximity_rate'] * 100:.2f}% | – |")
    n = cv["cv"]["pedestrians"]
    rows += ["", f"{n} pedestrian-windows in {cv['cv']['scenes']} scenes. The data README gives CVM-S 0.396 / 0.787 "
             "and CV 0.595 / 1.212 on the same windows (CVM-S differs slightly with the random headings).", "",
             "Commands (run in `training/`; `./train_all.sh dut` runs them all):", ""] + commands
    return rows


def _run_dir(rec: dict) -> str:
    parts = rec["command"].split()
    return parts[parts.index("--out") + 1]


def _baseline(kind: str):
    from .evaluate import constant_velocity
    return constant_velocity(kind == "cvm-s")


def eth_ucy_section(cache: dict) -> list[str]:
    bench = MODELS_DIR / "benchmarks" / "eth-ucy"
    names = sorted({p.stem for p in bench.glob("*/*.onnx")}) if bench.exists() else []
    if not names:
        return []
    rows = ["### ETH/UCY leave-one-out benchmark (no vehicles): held-out test scene", "",
            "Best-of-20 ADE / FDE in metres, minimum per pedestrian (per-scene minimum in parentheses, ADE only). "
            "Each split's model trains on the other four scenes (`train`), keeps the best epoch on `val`, and is "
            "measured once on `test`.", "",
            "| model | " + " | ".join(s.upper() for s in data.ETH_UCY_SPLITS) + " | AVG |",
            "|---|" + "---|" * (len(data.ETH_UCY_SPLITS) + 1)]
    commands = []
    for name in names:
        cells, ades, fdes = [], [], []
        for split in data.ETH_UCY_SPLITS:
            path = bench / split / f"{name}.onnx"
            if not path.exists():
                cells.append("–")
                continue
            m = evaluate(path, f"eth-ucy/{split}", "test", cache)
            ades.append(m["ade"])
            fdes.append(m["fde"])
            cells.append(f"{fmt(m['ade'])} / {fmt(m['fde'])} ({fmt(m['ade_scene_min'])})")
            rec = record(path)
            if rec:
                commands.append(f"- `{name}` on `{split}` ({rec['best_epoch'] + 1} of {rec['epochs']} epochs, "
                                f"{rec['wall_minutes']:.1f} min, {parameters(path)} parameters): `{rec['command']}`")
        avg = f"{fmt(np.mean(ades))} / {fmt(np.mean(fdes))}" if len(ades) == len(data.ETH_UCY_SPLITS) else "–"
        rows.append(f"| `{name}` (ours) | " + " | ".join(cells) + f" | {avg} |")
        if name in PUBLISHED:
            pub = PUBLISHED[name]
            rows.append(f"| `{name}` (published) | " + " | ".join(f"{pub[s][0]:.2f} / {pub[s][1]:.2f}"
                                                                    for s in data.ETH_UCY_SPLITS)
                        + f" | {pub['avg'][0]:.2f} / {pub['avg'][1]:.2f} |")
    rows.append("| CVM-S (data README) | " + " | ".join(f"{CVM_S[s][0]:.2f} / {CVM_S[s][1]:.2f}"
                                                       for s in data.ETH_UCY_SPLITS)
                + f" | {CVM_S['avg'][0]:.2f} / {CVM_S['avg'][1]:.2f} |")
    rows += ["", "Commands (run in `training/`; `./train_all.sh eth-ucy` runs them all), each followed by "
             "`python -m pedcast_train.export --checkpoint <out>/best.pt --out ../models/benchmarks/eth-ucy/<split>/<model>.onnx`:", ""] + commands
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=MODELS_DIR / "MODELS.md")
    args = p.parse_args(argv)
    cache: dict = {}
    block = [BEGIN, ""] + dut_section(cache) + [""] + eth_ucy_section(cache) + ["", END]
    text = args.out.read_text() if args.out.exists() else f"# Models\n\n{BEGIN}\n{END}\n"
    head, rest = text.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    args.out.write_text(head + "\n".join(block) + tail)
    print("\n".join(block))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
