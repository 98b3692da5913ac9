#!/usr/bin/env python3
"""The "Conflicts" tables of models/MODELS.md, from `pedcast eval` (the service's own path; `src/conflicts.rs`,
`src/eval/conflicts.rs`): every shipped model that reads the vehicles, on DUT val, each vehicle observed at t0 whose
true future covers the 12 steps sent as its own plan (its true future), and each pedestrian's predicted conflict
probability with it (`output.conflicts` at the defaults: a 4.5 m × 1.8 m footprint grown by 0.5 m) set against what
happened (whether its true future came inside that footprint around the vehicle's true future at some step).

    python3 scripts/conflicts_report.py [--bin target/release/pedcast] [--data ../shared/data/dut] [--write models/MODELS.md]

With --write, the tables replace the block between `<!-- BEGIN GENERATED: conflicts -->` and
`<!-- END GENERATED: conflicts -->`, under the exact command that made them. Progress goes to stderr.
"""

import argparse
import sys
from pathlib import Path

from modes_report import eval_val, shipped, write_generated

ROOT = Path(__file__).resolve().parent.parent


def cell(b: dict) -> str:
    return "–" if not b["cases"] else f"{b['observed_rate']:.2f} ({b['cases']:,})"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=str(ROOT / "target/release/pedcast"))
    ap.add_argument("--data", default=str(ROOT.parent / "shared/data/dut"))
    ap.add_argument("--write", type=Path)
    args = ap.parse_args()
    rows = []
    for model in [m["name"] for m in shipped(args.bin) if m["uses_vehicles"]]:
        r = eval_val(args.bin, args.data, model)
        print(f"  {model}: Brier {r['conflicts']['brier']:.4f}", file=sys.stderr)
        rows.append(r)
    c0 = rows[0]["conflicts"]
    lines = [
        f"Every shipped model that reads the vehicles, on DUT val: {c0['cases']:,} (pedestrian, vehicle) cases, of which"
        + f" {c0['observed_rate'] * 100:.2f}% conflicted in truth (footprint {c0['footprint_m'][0]:g} m × {c0['footprint_m'][1]:g} m"
        + f" grown by {c0['margin_m']:g} m). Skill is 1 − Brier / (the Brier of always predicting the observed rate,"
        + f" {c0['brier_of_the_rate']:.4f}): above 0, the probabilities beat that constant.",
        "",
        "| model | mean predicted | Brier | skill | predicted 0: observed rate (cases) | predicted (0.9, 1]: observed rate (cases) |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        c = r["conflicts"]
        skill = 1 - c["brier"] / c["brier_of_the_rate"]
        lines.append(f"| `{r['model']}` | {c['mean_predicted']:.4f} | {c['brier']:.4f} | {skill:+.2f} | {cell(c['bins'][0])} | {cell(c['bins'][-1])} |")
    lines += ["", "Reliability: the observed rate (and the cases) per bin of predicted probability, exactly 0, then tenths:", ""]
    heads = ["0"] + [f"({b['lo']:g}, {b['hi']:g}]" for b in c0["bins"][1:]]
    lines += ["| model | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
    for r in rows:
        lines.append(f"| `{r['model']}` | " + " | ".join(cell(b) for b in r["conflicts"]["bins"]) + " |")
    table = "\n".join(lines)
    print(table)
    if args.write:
        write_generated(args.write, "conflicts", "python3 scripts/conflicts_report.py --write models/MODELS.md", table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
