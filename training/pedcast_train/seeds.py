"""Mean and spread over seeds: the training runs of one model with different --seed, measured the same way.

    python -m pedcast_train.seeds runs/dut-select/si-pvi-conv-vel-latent runs/dut-select/si-pvi-conv-vel-latent-seed1 \
        --runs runs/dut-select/si-pvi-lstm-vel runs/dut-select/si-pvi-lstm-vel-seed1

Each `--runs` group (the first group may follow the command directly) is one model trained with several seeds; each
run directory holds the `best.pt` that training chose on its selection part. Every checkpoint is evaluated under
the standard protocol (evaluate.run_protocol, noise seed 0) on each `--part` (default: DUT select and DUT val), and
a Markdown table prints, per group and part, mean ± sample standard deviation (n − 1) over the seeds of
best-of-20 ADE, FDE, miss rate and KDE NLL, followed by the per-seed values.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from . import data
from .evaluate import run_protocol, torch_predictor

METRICS = ("ade", "fde", "miss_rate", "kde_nll")


def mean_sd(values: list[float]) -> str:
    """"m ± sd" (sample standard deviation), or just "m" for one value."""
    if len(values) == 1:
        return f"{values[0]:.3f}"
    return f"{np.mean(values):.3f} ± {np.std(values, ddof=1):.3f}"


def measure(run_dir: Path, parts: list[str], dataset: str, cache: dict, root: Path) -> dict[str, dict]:
    from .train import load_checkpoint

    model, _ = load_checkpoint(run_dir / "best.pt")
    out = {}
    for part in parts:
        if part not in cache:
            cache[part] = data.load(dataset, part, root)
        out[part] = run_protocol(torch_predictor(model), cache[part], model.noise_dim, seed=0)
    return out


def table(groups: list[list[Path]], parts: list[str], dataset: str, root: Path = data.DATA_ROOT) -> list[str]:
    cache: dict = {}
    rows = ["| model | seeds | part | ADE | FDE | miss rate | KDE NLL |", "|---|---|---|---|---|---|---|"]
    per_seed = []
    for runs in groups:
        records = [json.loads((r / "run.json").read_text()) for r in runs]
        name = records[0]["model"]
        seeds = [rec["seed"] for rec in records]
        results = [measure(r, parts, dataset, cache, root) for r in runs]
        for part in parts:
            cells = [mean_sd([res[part][k] for res in results]) for k in METRICS]
            rows.append(f"| `{name}` | {', '.join(map(str, seeds))} | {dataset} {part} | " + " | ".join(cells) + " |")
            per_seed.append(f"- `{name}` {dataset} {part}: " + "; ".join(
                f"seed {s}: ADE {res[part]['ade']:.3f}, FDE {res[part]['fde']:.3f}" for s, res in zip(seeds, results,
                                                                                                        strict=True)))
    return rows + [""] + per_seed


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("first", nargs="*", type=Path, help="run directories of the first group")
    p.add_argument("--runs", nargs="+", type=Path, action="append", default=[], help="run directories of one group")
    p.add_argument("--data", default="dut")
    p.add_argument("--root", type=Path, default=data.DATA_ROOT)
    p.add_argument("--part", action="append", help="parts to measure (default: select and val)")
    args = p.parse_args(argv)
    groups = ([args.first] if args.first else []) + args.runs
    if not groups:
        p.error("give at least one group of run directories")
    print("\n".join(table(groups, args.part or ["select", "val"], args.data, args.root)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
