#!/usr/bin/env python3
"""The "Joint futures" table of models/MODELS.md, from `pedcast eval` (the service's own path; `src/joint.rs`): every
shipped model on DUT val, its samples read as joint worlds (sample s of every pedestrian of a window together):
best-of-20 ADE and FDE per pedestrian beside the per-scene minADE and minFDE (the one sample best for the window's
pedestrians together), and the rates of predicted pedestrian–pedestrian collisions (within 1 m, Argoverse 2's
threshold, and within 0.3 m, where bodies overlap, at the same step in the same sample) beside the same rates in the
true futures; and the samples as 6 scene-level modes (`output.worlds: 6`, one probability vector per window, their
shares): Argoverse 2's world minFDE_6 and world brier-minFDE_6 (`pedcast eval --modes 6`).

    python3 scripts/joint_report.py [--bin target/release/pedcast] [--data ../shared/data/dut] [--write models/MODELS.md]

With --write, the table replaces the block between `<!-- BEGIN GENERATED: joint -->` and
`<!-- END GENERATED: joint -->`, under the exact command that made it. Progress goes to stderr.
"""

import argparse
import sys
from pathlib import Path

from modes_report import eval_val, shipped, write_generated

ROOT = Path(__file__).resolve().parent.parent


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=str(ROOT / "target/release/pedcast"))
    ap.add_argument("--data", default=str(ROOT.parent / "shared/data/dut"))
    ap.add_argument("--write", type=Path)
    args = ap.parse_args()
    rows = []
    joint = {m["name"]: m["joint"] for m in shipped(args.bin)}
    for model in joint:
        r = eval_val(args.bin, args.data, model, "--modes", "6")
        print(f"  {model}: scene minADE {r['ade_scene_min']:.3f}, collisions {r['collision_rate']:.4f}", file=sys.stderr)
        rows.append(r)
    truth, overlap = rows[0]["collision_rate_true"], rows[0]["overlap_rate_true"]
    lines = [
        f"Every shipped model on DUT val ({rows[0]['pedestrians']:,} pedestrian-windows in {rows[0]['windows']:,} windows), 20 samples;"
        + f" the share of pedestrian-samples within {rows[0]['collision_m']:g} m (within {rows[0]['overlap_m']:g} m) of another pedestrian"
        + f" at the same step, where the true futures' share is {truth:.4f} ({overlap:.4f}):",
        "",
        f"| model | joint | best-of-20 ADE / FDE, per pedestrian | per-scene minADE / minFDE | per-scene / per-pedestrian ADE | within {rows[0]['collision_m']:g} m | within {rows[0]['overlap_m']:g} m | 6 worlds: minFDE / brier-minFDE |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| `{r['model']}` | {'yes' if joint[r['model']] else 'no'} | {r['ade']:.3f} / {r['fde']:.3f} | {r['ade_scene_min']:.3f} / {r['fde_scene_min']:.3f}"
            + f" | {r['ade_scene_min'] / r['ade']:.2f}× | {r['collision_rate']:.4f} | {r['overlap_rate']:.4f}"
            + f" | {r['world_modes_fde_min']:.3f} / {r['world_modes_brier_fde_min']:.3f} |"
        )
    table = "\n".join(lines)
    print(table)
    if args.write:
        write_generated(args.write, "joint", "python3 scripts/joint_report.py --write models/MODELS.md", table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
