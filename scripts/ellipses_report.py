#!/usr/bin/env python3
"""The "Ellipses" table of models/MODELS.md, from `pedcast eval` (the service's own path; `src/eval/ellipses.rs`):
every shipped stochastic model on DUT select and DUT val, the share of true positions inside the `gaussian`
answer's 90% ellipses, as the samples' own covariance makes them and as served (scaled per step by the model's
`pedcast.gaussian_scale`, fitted on DUT select by `python -m pedcast_train.ellipse_scales`), over the 12 steps and at
the worst step; issue 44's target on val is 90% ± 3% over the steps, and each step within ± 6%.

    python3 scripts/ellipses_report.py [--bin target/release/pedcast] [--data ../shared/data/dut] [--write models/MODELS.md]

With --write, the table replaces the block between `<!-- BEGIN GENERATED: ellipses -->` and
`<!-- END GENERATED: ellipses -->`, under the exact command that made it, and each model's val figures go to
models/checks.json (its `checked_on_val` in GET /v1/models). Progress goes to stderr.
"""

import argparse
import json
import subprocess
import sys
from pathlib import Path

from modes_report import SELECT, VAL, record_checks, shipped, write_generated

ROOT = Path(__file__).resolve().parent.parent


def ellipses(binary: str, data: str, files: str, model: str) -> dict:
    cmd = [binary, "eval", "--format", "dut", "--data", data, "--files", files, "--models-dir", str(ROOT / "models"), "--model", model]
    return json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.strip().splitlines()[-1])["ellipses"]


def worst_step(e: dict) -> float:
    """The served step coverage furthest from 0.9."""
    return max(e["per_step"], key=lambda c: abs(c - 0.9))


def cells(e: dict) -> str:
    """Unscaled → served over the steps, and the served worst step."""
    return f"{e['unscaled']['coverage_90']:.3f} → {e['coverage_90']:.3f} | {worst_step(e):.3f}"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=str(ROOT / "target/release/pedcast"))
    ap.add_argument("--data", default=str(ROOT.parent / "shared/data/dut"))
    ap.add_argument("--write", type=Path)
    args = ap.parse_args()
    rows, held, checks = [], 0, {}
    for m in [m for m in shipped(args.bin) if m["stochastic"]]:
        sel, val = (ellipses(args.bin, args.data, files, m["name"]) for files in (SELECT, VAL))
        ok = abs(val["coverage_90"] - 0.9) <= 0.03 and all(abs(c - 0.9) <= 0.06 for c in val["per_step"])
        held += ok
        checks[m["name"]] = (m["version"], {"coverage_90": round(val["coverage_90"], 4), "worst_step": round(worst_step(val), 4),
                                            "coverage_90_unscaled": round(val["unscaled"]["coverage_90"], 4)})
        rows.append(f"| `{m['name']}` | {'yes' if m.get('gaussian_scale') else 'no'} | {cells(sel)} | {cells(val)} | {'yes' if ok else 'no'} |")
        print(f"  {m['name']}: val {val['unscaled']['coverage_90']:.3f} -> {val['coverage_90']:.3f}", file=sys.stderr, flush=True)
    lines = [
        f"Every shipped stochastic model, on DUT select ({sel['pedestrians']:,} pedestrian-windows) and DUT val"
        + f" ({val['pedestrians']:,}): the share of true positions inside the 90% ellipse of the samples' own covariance"
        + " → of the served one (scaled), over the 12 steps, then the served step furthest from 0.9. The target (val"
        + f" within 0.90 ± 0.03 over the steps, every step within ± 0.06) holds for {held} of {len(rows)}.",
        "",
        "| model | scaled | select: unscaled → served | worst step | val: unscaled → served | worst step | val target |",
        "|---|---|---|---|---|---|---|",
        *rows,
    ]
    table = "\n".join(lines)
    print(table)
    if args.write:
        write_generated(args.write, "ellipses", "python3 scripts/ellipses_report.py --write models/MODELS.md", table)
        record_checks("ellipses", checks)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
