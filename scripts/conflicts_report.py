#!/usr/bin/env python3
"""The "Conflicts" tables of models/MODELS.md, from `pedcast eval` (the service's own path; `src/conflicts/`,
`src/eval/conflicts.rs`): every shipped model, on DUT val, each vehicle observed at t0 whose
true future covers the 12 steps sent as its own plan (its true future), and each pedestrian's predicted conflict
probability with it (`output.conflicts` at the defaults: a 4.5 m × 1.8 m footprint grown by 0.5 m) set against what
happened (whether its true future came inside that footprint around the vehicle's true future at some step), as the
raw sample share and as the calibrated probability the service answers (the model's `pedcast.conflict_calibration`,
fitted on DUT select by `python -m pedcast_train.conflict_calibration`).

    python3 scripts/conflicts_report.py [--bin target/release/pedcast] [--data ../shared/data/dut] [--write models/MODELS.md]

With --write, the tables replace the block between `<!-- BEGIN GENERATED: conflicts -->` and
`<!-- END GENERATED: conflicts -->`, under the exact command that made them, and each model's figures go to
models/checks.json (its `checked_on_val` in GET /v1/models). Progress goes to stderr.
"""

import argparse
import sys
from pathlib import Path

from modes_report import eval_val, record_checks, shipped, write_generated

ROOT = Path(__file__).resolve().parent.parent


def cell(b: dict) -> str:
    return "–" if not b["cases"] else f"{b['observed_rate']:.2f} ({b['cases']:,})"


def pair(raw: float | None, calibrated: float | None, fmt: str) -> str:
    shown = ["–" if v is None else format(v, fmt).replace("-", "−") for v in (raw, calibrated)]
    return " → ".join(shown)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=str(ROOT / "target/release/pedcast"))
    ap.add_argument("--data", default=str(ROOT.parent / "shared/data/dut"))
    ap.add_argument("--write", type=Path)
    args = ap.parse_args()
    rows = []
    listed = shipped(args.bin)
    for m in listed:
        r = eval_val(args.bin, args.data, m["name"])
        r["calibration"], r["version"] = m.get("conflict_calibration"), m["version"]
        c = r["conflicts"]
        print(f"  {m['name']}: Brier {c['raw']['brier']:.4f} -> {c['brier']:.4f}", file=sys.stderr, flush=True)
        rows.append(r)
    c0 = rows[0]["conflicts"]
    better = [r["model"] for r in rows if (r["conflicts"]["brier_skill"] or 0) > 0]
    lines = [
        f"Every shipped model on DUT val: {c0['cases']:,} (pedestrian, vehicle) cases, of which"
        + f" {c0['observed_rate'] * 100:.2f}% conflicted in truth (footprint {c0['footprint_m'][0]:g} m × {c0['footprint_m'][1]:g} m"
        + f" grown by {c0['margin_m']:g} m). Each cell is the raw sample share → the calibrated probability the service"
        + " answers (`sample_share` → `probability`, the map fitted on DUT select by the method in the second column)."
        + " Skill is 1 − Brier / (the Brier of always predicting the observed rate,"
        + f" {c0['brier_of_the_rate']:.4f}): above 0, the probabilities beat that constant. AUC: the chance that a case"
        + " that conflicted was given more than one that did not (ties half).",
        "",
        f"Calibrated skill above 0: {len(better)} of {len(rows)} models"
        + (f" ({', '.join(f'`{m}`' for m in better)})." if better else "."),
        "",
        "| model | map (select) | mean predicted | Brier | skill | AUC | (0.9, 1]: observed rate (cases) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        c, raw = r["conflicts"], r["conflicts"]["raw"]
        method = r["calibration"]["method"] if r["calibration"] else "none"
        top = f"{cell(raw['bins'][-1])} → {cell(c['bins'][-1])}"
        lines.append(f"| `{r['model']}` | {method} | {pair(raw['mean_predicted'], c['mean_predicted'], '.4f')}"
                     + f" | {pair(raw['brier'], c['brier'], '.4f')} | {pair(raw['brier_skill'], c['brier_skill'], '+.2f')}"
                     + f" | {pair(raw['auc'], c['auc'], '.3f')} | {top} |")
    for title, scores in (("the raw sample shares", lambda r: r["conflicts"]["raw"]),
                          ("the calibrated probabilities", lambda r: r["conflicts"])):
        lines += ["", f"Reliability of {title}: the observed rate (and the cases) per bin of prediction, exactly 0, then"
                  + " tenths:", ""]
        heads = ["0"] + [f"({b['lo']:g}, {b['hi']:g}]" for b in c0["bins"][1:]]
        lines += ["| model | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
        for r in rows:
            lines.append(f"| `{r['model']}` | " + " | ".join(cell(b) for b in scores(r)["bins"]) + " |")
    table = "\n".join(lines)
    print(table)
    if args.write:
        write_generated(args.write, "conflicts", "python3 scripts/conflicts_report.py --write models/MODELS.md", table)
        record_checks("conflicts", {r["model"]: (r["version"], {
            "cases": r["conflicts"]["cases"], "brier_skill": round(r["conflicts"]["brier_skill"], 4),
            "brier_skill_raw": round(r["conflicts"]["raw"]["brier_skill"], 4),
            "auc": None if r["conflicts"]["auc"] is None else round(r["conflicts"]["auc"], 4)}) for r in rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
