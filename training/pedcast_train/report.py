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
from .contract import PLAN_INPUTS, PRED_LEN
from .evaluate import onnx_predictor, run_protocol
from .neighbour_input import feeds_with_neighbours

MODELS_DIR = Path(__file__).resolve().parents[2] / "models"
SEED_RECORDS = Path(__file__).resolve().parents[1] / "seed-records"
BEGIN, END = "<!-- BEGIN GENERATED: python -m pedcast_train.report -->", "<!-- END GENERATED -->"
DUT_ORDER = ["linear", "conv", "social-stgcnn", "social-iwstcnn", "pvi-conv", "si-pvi-conv"]
# Files trained on DUT fit (the selection split's complement) are also measured on DUT select, where variants and
# checkpoints are compared; the others trained on all DUT train clips, which include the selection clips.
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
    """Median onnxruntime time of one scene on one thread (the typical benchmark scene's sizes). A file that reads
    plans (contract v1.3) is fed the typical service request's: none (`veh_future_mask` all 0; the plans are
    optional and most requests carry none). Its graph computes every vehicle's plan pair whatever the mask says, so
    a scene with every vehicle planned costs the same (rawcost.py times that case: `plan_feeds`)."""
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    k = next(i for i in sess.get_inputs() if i.name == "noise").shape[-1]
    rng = np.random.default_rng(0)
    steps = np.arange(8, dtype=np.float32)[:, None]
    feeds = {
        "ped_obs": (rng.normal(size=(1, pedestrians, 1, 2)) * 5 + 0.5 * steps).astype(np.float32),
        "ped_mask": np.ones((1, pedestrians), np.float32),
        "veh_obs": (rng.normal(size=(1, vehicles, 1, 2)) * 10 + 3 * steps).astype(np.float32),
        "veh_mask": np.ones((1, vehicles, 8), np.float32),
        "noise": rng.standard_normal((1, samples, pedestrians, k)).astype(np.float32),
    }
    if {i.name for i in sess.get_inputs()} >= set(PLAN_INPUTS):  # v1.3: no plans, as a typical request
        feeds |= {"veh_future": np.zeros((1, vehicles, PRED_LEN, 2), np.float32),
                  "veh_future_mask": np.zeros((1, vehicles, PRED_LEN), np.float32)}
    feeds = feeds_with_neighbours(sess, feeds)  # contract v1.3: as the service chooses them, outside the run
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
    predict, k, scene_k = onnx_predictor(path)
    return run_protocol(predict, windows_cache[key], k, seed=0, scene_noise_dim=scene_k)


def fmt(x: float) -> str:
    return f"{x:.3f}"


def training_cell(rec: dict | None) -> tuple[str, str, str]:
    if rec is None:
        return "none (closed form)", "–", "–"
    chosen = f" (chosen on {rec['select_part']})" if rec.get("select_part", "val") != "val" else ""
    return (f"{rec['data']} {rec.get('train_part', 'train')}", f"{rec['best_epoch'] + 1} of {rec['epochs']}{chosen}",
            f"{rec['wall_minutes']:.1f} min")


def kde_cell(m: dict) -> str:
    if m["kde_nll"] is None:
        return "–"
    degenerate = f" ({m['kde_degenerate_rate'] * 100:.0f}% degenerate)" if m["kde_degenerate_rate"] > 0.005 else ""
    return f"{m['kde_nll']:.2f}{degenerate}"


def metric_cells(m: dict) -> str:
    """The columns every DUT row has, from ADE / FDE to the vehicle proximity rates."""
    return (f"{fmt(m['ade'])} / {fmt(m['fde'])} | {fmt(m['ade_scene_min'])} / {fmt(m['fde_scene_min'])} | "
            f"{fmt(m['ade_mean'])} / {fmt(m['fde_mean'])} | {m['miss_rate'] * 100:.1f}% | {kde_cell(m)} | "
            f"{m['vehicle_proximity_rate'] * 100:.2f}% / {m['vehicle_proximity_rate_05'] * 100:.2f}%")


def dut_results(cache: dict) -> dict[str, tuple[Path, dict, dict | None]]:
    """name -> (file, DUT val metrics, training record) for every shipped DUT model."""
    names = DUT_ORDER + sorted(p.stem for p in MODELS_DIR.glob("*.onnx") if p.stem not in DUT_ORDER)
    out = {}
    for name in names:
        path = MODELS_DIR / f"{name}.onnx"
        if path.exists():
            out[name] = (path, evaluate(path, "dut", "val", cache), record(path))
    return out


def dut_section(cache: dict, results: dict) -> list[str]:
    rows = ["### DUT (pedestrians and vehicles): validation clips " + ", ".join(data.DUT_VAL_CLIPS), "",
            "Best-of-20 ADE/FDE in metres (minimum per pedestrian; per scene in the next column), the sample mean's "
            "ADE/FDE, the miss rate (best-of-20 FDE > 2 m), the KDE NLL of the true future under the 20 samples "
            "(Trajectron++'s, in nats, averaged over the 12 steps; lower is better; see \"Evaluation protocol\" "
            "for the exact definition), and the vehicle proximity rates (share of predicted points within 1 m / "
            "0.5 m of a vehicle's true position at the same step, over steps where a vehicle is observed). Time: "
            "onnxruntime, one thread, one scene of 12 pedestrians, 6 vehicles, 20 samples (median of 200 runs). A file "
            "that reads the vehicles' plans (contract v1.3) is measured here without plans (`veh_future_mask` all 0), "
            "the typical request's: its figures with plans are in \"Plans (issue 43)\".", "",
            "| model | params | file | trained on | best epoch | wall time | ADE / FDE | per-scene min ADE / FDE "
            "| mean ADE / FDE | miss rate | KDE NLL | vehicle proximity 1 m / 0.5 m | µs / scene |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    commands = []
    for name, (path, m, rec) in results.items():
        trained, best, wall = training_cell(rec)
        rows.append(f"| `{name}` | {parameters(path)} | {path.stat().st_size / 1024:.1f} KiB | {trained} | {best} "
                    f"| {wall} | {metric_cells(m)} | {microseconds_per_scene(path):.0f} |")
        if rec:
            commands.append(f"- `{name}`{_seed_note(name, rec)}: `{rec['command']}`, then `python -m "
                            f"pedcast_train.export --checkpoint {_checkpoint(rec)} --out ../models/{name}.onnx`")
        else:
            commands.append(f"- `{name}`: `python -m pedcast_train.export --model {name} --out ../models/{name}.onnx "
                            f"--trained-on none`")
    cv = {b: run_protocol(_baseline(b), cache[("dut", "val")], 1, seed=0) for b in ("cv", "cvm-s")}
    for label, b in (("CV", "cv"), ("CVM-S", "cvm-s")):
        m = cv[b]
        rows.append(f"| {label} (baseline, not shipped) | 0 | – | – | – | – | {metric_cells(m)} | – |")
    n = cv["cv"]["pedestrians"]
    rows += ["", f"{n} pedestrian-windows in {cv['cv']['scenes']} scenes. The data README gives CVM-S 0.396 / 0.787 "
             "and CV 0.595 / 1.212 on the same windows (CVM-S differs slightly with the random headings).", "",
             "Commands (run in `training/`; `./train_all.sh dut` runs them all, `./train_all.sh ship` only the "
             "exports from the checkpoints kept in `seed-records/`):",
             ""] + commands
    return rows


# The paper's tables: which interactions each model uses (SI: social, PVI: vehicles, RP: relative positions in
# the interaction inputs, RV: relative velocities too).
TABLE_I = ["linear", "lstm", "social-lstm", "social-gan", "si-pvi-lstm", "conv", "social-stgcnn", "social-iwstcnn",
           "si-pvi-conv"]
TABLE_II = ["lstm", "si-lstm", "si-pvi-lstm", "si-lstm-vel", "si-pvi-lstm-vel"]
TABLE_III = ["conv", "pvi-conv", "si-pvi-conv", "pvi-conv-vel", "si-conv-vel", "si-pvi-conv-vel"]


def _flags(path: Path) -> tuple[str, str, str, str]:
    md = meta(path)
    si, pvi = md["pedcast.uses_social"] == "true", md["pedcast.uses_vehicles"] == "true"
    rv = "-vel" in path.stem
    mark = lambda b: "✓" if b else ""  # noqa: E731
    return mark(si), mark(pvi), mark(si or pvi), mark(rv)


def _change(results: dict, model: str, baselines: list[str]) -> str:
    have = [b for b in baselines if b in results]
    if model not in results or not have:
        return "not measured (models missing)"
    best = min(have, key=lambda b: results[b][1]["ade"])
    a, b = results[model][1], results[best][1]
    text = (f"{(a['ade'] - b['ade']) / b['ade'] * 100:+.2f}% ADE, {(a['fde'] - b['fde']) / b['fde'] * 100:+.2f}% FDE "
            f"against `{best}`")
    parts = [_trained_on(results[m][2]) for m in (model, best)]
    if parts[0] != parts[1]:
        text += f" (not like for like: trained on {parts[0]} vs {parts[1]})"
    return text


def _trained_on(rec: dict | None) -> str:
    if rec is None:
        return "nothing"
    return f"{rec['data']} {rec.get('train_part', 'train')}, chosen on {rec.get('select_part', 'val')}"


def paper_tables(results: dict) -> list[str]:
    rows = ["### The paper's three tables, rebuilt on DUT val", "",
            "Zhang & Berger report on the Waymo Open Dataset; its abstract gives the reductions of ADE / FDE that the "
            "PVI extractor brings: 7.46% / 5.24% for the LSTM-based model against Social-LSTM and Social-GAN, "
            "2.10% / 1.27% for the convolutional one against Social-STGCNN and Social-IWSTCNN. Its per-row Waymo "
            "numbers were not available to us, so the reference column holds those reductions, and ours are "
            "computed the same way (change of the error against the better baseline; negative = lower error) on "
            "DUT val.", ""]
    for title, names in (("Table I: all methods", TABLE_I), ("Table II: LSTM-based", TABLE_II),
                         ("Table III: convolutional", TABLE_III)):
        rows += [f"**{title}** (best-of-20, minimum per pedestrian, metres)", "",
                 "| model | SI | PVI | RP | RV | ADE | FDE |", "|---|---|---|---|---|---|---|"]
        for name in names:
            if name in results:
                path, m, _ = results[name]
                rows.append(f"| `{name}` | " + " | ".join(_flags(path)) + f" | {fmt(m['ade'])} | {fmt(m['fde'])} |")
            else:
                rows.append(f"| `{name}` | not shipped yet | | | | | |")
        rows.append("")
    rows += ["| comparison | paper (Waymo) | ours (DUT val) |", "|---|---|---|",
             f"| `si-pvi-lstm` vs Social-LSTM / Social-GAN | −7.46% ADE, −5.24% FDE | "
             f"{_change(results, 'si-pvi-lstm', ['social-lstm', 'social-gan'])} |",
             f"| `si-pvi-conv` vs Social-STGCNN / Social-IWSTCNN | −2.10% ADE, −1.27% FDE | "
             f"{_change(results, 'si-pvi-conv', ['social-stgcnn', 'social-iwstcnn'])} |",
             f"| `si-pvi-lstm` vs `si-lstm` (PVI on the LSTM) | – | {_change(results, 'si-pvi-lstm', ['si-lstm'])} |",
             f"| `si-pvi-conv` vs `social-iwstcnn` (PVI on the conv) | – | "
             f"{_change(results, 'si-pvi-conv', ['social-iwstcnn'])} |",
             f"| `pvi-conv` vs `conv` | – | {_change(results, 'pvi-conv', ['conv'])} |",
             f"| `si-pvi-conv-vel` vs `si-conv-vel` (PVI on the conv, exact twin) | – | "
             f"{_change(results, 'si-pvi-conv-vel', ['si-conv-vel'])} |"]
    return rows


def _run_dir(rec: dict) -> str:
    parts = rec["command"].split()
    return parts[parts.index("--out") + 1]


def _checkpoint(rec: dict) -> str:
    """The checkpoint the file was exported from: the one kept in seed-records/ when there is one."""
    kept = SEED_RECORDS / f"{Path(_run_dir(rec)).name}.pt"
    return f"seed-records/{kept.name}" if kept.exists() else f"{_run_dir(rec)}/best.pt"


def _seed_note(name: str, rec: dict) -> str:
    """Which of the recorded seeds this is, where there are several (the one best on DUT select ships)."""
    seeds = sorted(int(p.stem.rsplit("-seed", 1)[1]) for p in SEED_RECORDS.glob(f"{name}-seed[0-9].json"))
    if len(seeds) < 2:
        return ""
    return f" (seed {rec['seed']}, the best on DUT select of seeds {', '.join(map(str, seeds))})"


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
             "`python -m pedcast_train.export --checkpoint <out>/best.pt "
             "--out ../models/benchmarks/eth-ucy/<split>/<model>.onnx`:", ""] + commands
    return rows


def selection_section(cache: dict, results: dict) -> list[str]:
    """The files trained on DUT fit, measured on DUT select (where they were compared) beside DUT val."""
    fit = {name: r for name, r in results.items() if r[2] and r[2].get("train_part") == "fit"}
    if not fit:
        return []
    rows = ["### DUT selection split: " + ", ".join(data.DUT_SELECT_CLIPS), "",
            "Files trained on DUT fit (the training clips minus these three) had their epoch chosen on DUT select, "
            "and variants are compared here; DUT val (above) was not looked at for any choice. Same metrics as "
            "above.", "",
            "| model | select ADE / FDE | per-scene min | mean | miss rate | KDE NLL | vehicle proximity 1 m / 0.5 m "
            "| val ADE / FDE |", "|---|---|---|---|---|---|---|---|"]
    for name, (path, val, _) in fit.items():
        m = evaluate(path, "dut", "select", cache)
        rows.append(f"| `{name}` | {metric_cells(m)} | {fmt(val['ade'])} / {fmt(val['fde'])} |")
    rows += ["", f"{m['pedestrians']} pedestrian-windows in {m['scenes']} scenes."]
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=MODELS_DIR / "MODELS.md")
    args = p.parse_args(argv)
    cache: dict = {}
    results = dut_results(cache)
    block = ([BEGIN, ""] + dut_section(cache, results) + [""] + selection_section(cache, results) + [""]
             + paper_tables(results) + [""] + eth_ucy_section(cache) + ["", END])
    text = args.out.read_text() if args.out.exists() else f"# Models\n\n{BEGIN}\n{END}\n"
    head, rest = text.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    args.out.write_text(head + "\n".join(block) + tail)
    print("\n".join(block))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
