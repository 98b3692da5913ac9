"""Mean and spread over seeds: the training runs of one model with different --seed, measured the same way.

    python -m pedcast_train.seeds runs/dut-select/si-pvi-conv-vel-latent runs/dut-select/si-pvi-conv-vel-latent-seed1 \
        --runs runs/dut-select/si-pvi-lstm-vel runs/dut-select/si-pvi-lstm-vel-seed1

Each `--runs` group (the first group may follow the command directly) is one model trained with several seeds; each
entry is a run directory, holding the `best.pt` that training chose on its selection part, or a record that an
earlier call wrote with `--record DIR` (`DIR/RUN.json`, RUN the run directory's name, `MODEL-seedS`: the run's
summary and its metrics), so that tables
can be printed again after `runs/` is gone (the shipped records are in `training/seed-records/`). Every checkpoint
is evaluated under the standard protocol (evaluate.run_protocol, noise seed 0) on each `--part` (default: DUT
select and DUT val), and a Markdown table prints, per group and part, mean ± sample standard deviation (n − 1)
over the seeds of best-of-20 ADE, FDE, miss rate and KDE NLL, followed by the per-seed values. `--best` prints
instead the seed of each group that `train_all.sh ship` ships (the one best on DUT select).
"""
from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np

from . import data
from .checkpoint import load_checkpoint
from .evaluate import run_protocol, torch_predictor
from .models.plan import selection_score

METRICS = ("ade", "fde", "miss_rate", "kde_nll")
# recorded beside METRICS since issue 30 (older records lack them): the samples read as joint worlds
JOINT_METRICS = ("ade_scene_min", "fde_scene_min", "overlap_rate", "overlap_rate_true")


def mean_sd(values: list[float]) -> str:
    """"m ± sd" (sample standard deviation), or just "m" for one value."""
    if len(values) == 1:
        return f"{values[0]:.3f}"
    return f"{np.mean(values):.3f} ± {np.std(values, ddof=1):.3f}"


def measure(run_dir: Path, parts: list[str], dataset: str, cache: dict, root: Path) -> dict:
    """One run's record: its model, seed and training summary, and the protocol's metrics on each part."""
    run = json.loads((run_dir / "run.json").read_text())
    model, _ = load_checkpoint(run_dir / "best.pt")
    results = {}
    for part in parts:
        if part not in cache:
            cache[part] = data.load(dataset, part, root)
        metrics = run_protocol(torch_predictor(model), cache[part], model.noise_dim, seed=0,
                               scene_noise_dim=model.scene_noise_dim)
        results[part] = {k: float(metrics[k]) for k in METRICS + JOINT_METRICS}
        if model.uses_plans:  # contract v1.3: also with plans (evaluate.plan_inputs), as `PART/plans-MODE`
            for mode in ("true", "one"):
                metrics = run_protocol(torch_predictor(model), cache[part], model.noise_dim, seed=0,
                                       scene_noise_dim=model.scene_noise_dim, plans=mode)
                results[f"{part}/plans-{mode}"] = {k: float(metrics[k]) for k in METRICS + JOINT_METRICS}
    return {"model": run["model"], "seed": run["seed"], "dataset": dataset, "trained_on": run.get("data", "dut"),
            "best_epoch": run["best_epoch"],
            "wall_minutes": run["wall_minutes"], "command": run["command"], "results": results}


def label(record: dict) -> str:
    """The model's name, and its training data where that is not DUT alone."""
    trained_on = record.get("trained_on", "dut")
    return f"`{record['model']}`" + ("" if trained_on == "dut" else f" (trained on {trained_on})")


def best(records: list[dict], part: str = "select") -> dict:
    """The record of the seed to ship: lowest best-of-20 ADE on `part`, then lowest FDE; for a plan-aware model
    (records with `PART/plans-true`) lowest selection_score (the mean ADE without and with the true plans), as its
    epoch was chosen."""
    def key(r: dict) -> tuple[float, float]:
        res, planned = r["results"][part], r["results"].get(f"{part}/plans-true")
        return (res["ade"] if planned is None else selection_score(res["ade"], planned["ade"]), res["fde"])
    return min(records, key=key)


HEADS = {"ade": "ADE", "fde": "FDE", "miss_rate": "miss rate", "kde_nll": "KDE NLL",
         "ade_scene_min": "per-scene minADE", "fde_scene_min": "per-scene minFDE", "overlap_rate": "within 0.3 m",
         "overlap_rate_true": "within 0.3 m, truth"}


def table(groups: list[list[dict]], parts: list[str], metrics: tuple[str, ...] = METRICS) -> list[str]:
    """Mean ± sd per group (one model's records over seeds) and part, then the per-seed values."""
    rows = ["| model | seeds | part | " + " | ".join(HEADS[k] for k in metrics) + " |",
            "|---|---|---|" + "---|" * len(metrics)]
    per_seed = []
    for records in groups:
        name = label(records[0])
        dataset = records[0]["dataset"]
        seeds = [rec["seed"] for rec in records]
        for part in parts:
            results = [rec["results"][part] for rec in records]
            cells = [mean_sd([res[k] for res in results]) for k in metrics]
            rows.append(f"| {name} | {', '.join(map(str, seeds))} | {dataset} {part} | " + " | ".join(cells) + " |")
            per_seed.append(f"- {name} {dataset} {part}: " + "; ".join(
                f"seed {s}: " + ", ".join(f"{HEADS[k]} {res[k]:.3f}" for k in metrics[:2])
                for s, res in zip(seeds, results, strict=True)))
    return rows + [""] + per_seed


def effects(pair: tuple[list[dict], list[dict]], parts: list[str], metrics: tuple[str, ...] = METRICS) -> list[str]:
    """Rows comparing model B with model A per part and metric: the means, B − A, and whether the difference
    exceeds the spread (|B − A| > 2 × the larger of the two sample standard deviations): only then is it an effect."""
    a, b = pair
    rows = []
    for part in parts:
        for k in metrics:
            va, vb = [r["results"][part][k] for r in a], [r["results"][part][k] for r in b]
            spread = 2 * max(np.std(va, ddof=1), np.std(vb, ddof=1))
            delta = float(np.mean(vb) - np.mean(va))
            verdict = "within the spread" if abs(delta) <= spread else ("B lower" if delta < 0 else "B higher")
            names = f"| {label(a[0])} | {label(b[0])} | {a[0]['dataset']} {part} | {k} |"
            share = 100 * delta / np.mean(va)
            means = f"{np.mean(va):.3f} | {np.mean(vb):.3f}"
            rows.append(f"{names} {means} | {delta:+.3f} ({share:+.0f}%) | {spread:.3f} | {verdict} |")
    return rows


def load_group(paths: list[Path], parts: list[str], dataset: str, root: Path, cache: dict,
               record_dir: Path | None) -> list[dict]:
    """Each path is a run directory (measured now, and recorded when asked) or a record written earlier."""
    records = []
    for path in paths:
        if path.is_dir():
            rec = measure(path, parts, dataset, cache, root)
            if record_dir is not None:
                record_dir.mkdir(parents=True, exist_ok=True)
                out = record_dir / f"{path.name}.json"  # MODEL-seedS, or MODEL+DATA-seedS
                out.write_text(json.dumps(rec, indent=1) + "\n")
                print(f"recorded {out}")
        else:
            rec = json.loads(path.read_text())
            missing = [p for p in parts if p not in rec["results"]]
            if missing:
                raise SystemExit(f"{path} has no results for {missing}: measure the run directory again")
        records.append(rec)
    return records


def brace(paths: list[Path]) -> str:
    """A group of paths as the shell brace form that printed it (`dir/X-seed{0,1,2}.json`) where they differ only
    in the seed number, else the paths themselves."""
    parts = [re.fullmatch(r"(.*-seed)(\d+)(\.json)?", str(p)) for p in paths]
    if len(paths) > 1 and all(parts) and len({(m.group(1), m.group(3)) for m in parts}) == 1:
        head, tail = parts[0].group(1), parts[0].group(3) or ""
        return f"{head}{{{','.join(m.group(2) for m in parts)}}}{tail}"
    return " ".join(map(str, paths))


def write_block(path: Path, block: str, command: str, lines: list[str]) -> None:
    """Replace the text between `<!-- BEGIN GENERATED: seeds BLOCK -->` and its END marker in `path` with the
    command and what it printed."""
    begin, end = f"<!-- BEGIN GENERATED: seeds {block} -->", f"<!-- END GENERATED: seeds {block} -->"
    text = path.read_text()
    if begin not in text or end not in text:
        raise SystemExit(f"{path} has no {begin} … {end} block")
    head, rest = text.split(begin, 1)
    tail = rest.split(end, 1)[1]
    body = [f"Printed by `cd training && {command}`:", ""] + lines
    path.write_text(head + begin + "\n" + "\n".join(body) + "\n" + end + tail)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("first", nargs="*", type=Path, help="run directories of the first group")
    p.add_argument("--runs", nargs="+", type=Path, action="append", default=[], help="run directories of one group")
    p.add_argument("--data", default="dut")
    p.add_argument("--root", type=Path, default=data.DATA_ROOT)
    p.add_argument("--part", action="append", help="parts to measure (default: select and val)")
    p.add_argument("--record", type=Path, help="write each measured run's record (JSON) into this folder")
    p.add_argument("--pairs", action="store_true",
                   help="groups are pairs (A B A B ...): after the table, each B against its A (see `effects`)")
    p.add_argument("--best", action="store_true",
                   help="print only the seed of each group best on DUT select (the one shipped; see `best`)")
    p.add_argument("--write", type=Path, metavar="FILE",
                   help="also write the command and its tables into FILE's `seeds BLOCK` generated block")
    p.add_argument("--block", default="claims", help="the block's name (with --write)")
    p.add_argument("--joint", action="store_true",
                   help="the samples as joint worlds: per-pedestrian ADE beside the per-scene minADE and minFDE and "
                        "the share of pedestrian-samples within 0.3 m of another (records made since issue 30)")
    args = p.parse_args(argv)
    paths = ([args.first] if args.first else []) + args.runs
    if not paths:
        p.error("give at least one group of run directories or records")
    parts = args.part or ["select", "val"]
    cache: dict = {}
    groups = [load_group(g, parts, args.data, args.root, cache, args.record) for g in paths]
    if args.best:
        print("\n".join(str(best(g)["seed"]) for g in groups))
        return 0
    metrics = ("ade", "ade_scene_min", "fde_scene_min", "overlap_rate") if args.joint else METRICS
    missing = [r["model"] for g in groups for r in g if any(k not in r["results"][parts[0]] for k in metrics)]
    if missing:
        p.error(f"records without the joint metrics ({', '.join(sorted(set(missing)))}): "
                "measure their run directories again")
    lines = table(groups, parts, metrics)
    if args.pairs:
        if len(groups) % 2:
            p.error("--pairs needs an even number of groups")
        lines += ["", "| A | B | part | metric | A | B | B − A | 2 × larger sd | effect |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for i in range(0, len(groups), 2):
            lines += effects((groups[i], groups[i + 1]), parts, metrics)
    print("\n".join(lines))
    if args.write:
        options = [f"--part {x}" for x in args.part or []] + (["--pairs"] if args.pairs else []) + (
            ["--joint"] if args.joint else [])
        if args.data != "dut":
            options.append(f"--data {args.data}")
        command = " ".join(["python -m pedcast_train.seeds"] + [f"--runs {brace(g)}" for g in paths] + options)
        write_block(args.write, args.block, command, lines)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
