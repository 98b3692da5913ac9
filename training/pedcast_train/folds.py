"""The budgeted selection protocol's table (issue 30, part 4; models/MODELS.md, "Choosing by folds").

    python -m pedcast_train.folds seed-records/folds [--write ../models/MODELS.md]

Reads the run records that `fold_runs.sh` writes (MODEL[+DATA]-foldK.run.json: 20 epochs on DUT's training clips
minus fold K, each epoch measured best-of-20 on fold K) and prints, per fold, the last epoch's ADE / FDE of the model
trained on DUT alone and with every ETH/UCY scene added, the difference, and the verdict of the written rule: the
added data is adopted when it lowers the last-epoch ADE on at least FOLDS_TO_WIN folds and on the mean over folds.
The last epoch decides, so that no epoch is chosen on the fold it is measured on. The verdict "keep" is given as
soon as the folds run leave the added data too few folds to win, whatever the others show.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from . import data

FOLDS_TO_WIN = 3  # of data.DUT_FOLDS = 4: a majority that one noisy fold cannot make


def last_epochs(folder: Path, model: str, data_name: str) -> dict[int, dict]:
    """fold -> the last epoch's history entry of MODEL[+DATA]-foldK.run.json."""
    name = model if data_name == "dut" else f"{model}+{data_name}"
    out = {}
    for k in range(data.DUT_FOLDS):
        path = folder / f"{name}-fold{k}.run.json"
        if path.exists():
            run = json.loads(path.read_text())
            if run["history"] and run["history"][-1]["epoch"] == run["epochs"] - 1:
                out[k] = run["history"][-1] | {"wall_minutes": run["wall_minutes"]}
    return out


def table(folder: Path, model: str, added: str = "dut+eth-ucy", root: Path = data.DATA_ROOT
          ) -> tuple[list[str], bool | None]:
    """The Markdown lines, and whether the rule adopts `added` (None until every fold has both runs); the held
    clips of each fold are listed from the DUT files under `root`."""
    alone, more = last_epochs(folder, model, "dut"), last_epochs(folder, model, added)
    rows = [f"`{model}`, seed 0, 20 epochs, the last epoch's best-of-20 on the held fold (m):", "",
            f"| fold | held clips | DUT alone ADE / FDE | with {added} ADE / FDE | ADE difference "
            "| minutes (alone / with) |",
            "|---|---|---|---|---|---|"]
    diffs = []
    for k in range(data.DUT_FOLDS):
        clips = ", ".join(f.stem for f in data.dut_clips(f"fold{k}", root))
        if k not in alone or k not in more:
            rows.append(f"| {k} | {clips} | {cell(alone.get(k))} | {cell(more.get(k))} | not run yet | |")
            continue
        d = more[k]["val_ade"] - alone[k]["val_ade"]
        diffs.append(d)
        rows.append(f"| {k} | {clips} | {cell(alone[k])} | {cell(more[k])} | {d:+.4f} | "
                    f"{alone[k]['wall_minutes']:.1f} / {more[k]['wall_minutes']:.1f} |")
    if len(diffs) < data.DUT_FOLDS:
        lost = sum(d >= 0 for d in diffs)
        if lost > data.DUT_FOLDS - FOLDS_TO_WIN:
            verdict = (f"{len(diffs)} of {data.DUT_FOLDS} folds have both runs, and {added} is not lower on {lost} of"
                       f" them: it can no longer be lower on {FOLDS_TO_WIN} folds, so the rule says, whatever the other"
                       " folds show: keep DUT alone.")
            return rows + ["", verdict], False
        return rows + ["", f"{len(diffs)} of {data.DUT_FOLDS} folds have both runs: no verdict yet."], None
    mean = sum(diffs) / len(diffs)
    wins = sum(d < 0 for d in diffs)
    adopt = wins >= FOLDS_TO_WIN and mean < 0
    mean_alone = sum(alone[k]["val_ade"] for k in alone) / len(alone)
    mean_more = sum(more[k]["val_ade"] for k in more) / len(more)
    verdict = "adopt it" if adopt else "keep DUT alone"
    rows += ["", f"Mean ADE over the folds: {mean_alone:.4f} alone, {mean_more:.4f} with {added} ({mean:+.4f}); "
                 f"lower with it on {wins} of {data.DUT_FOLDS} folds. The rule (lower on at least {FOLDS_TO_WIN} "
                 f"folds and on the mean) says: {verdict}."]
    return rows, adopt


def cell(entry: dict | None) -> str:
    return "–" if entry is None else f"{entry['val_ade']:.4f} / {entry['val_fde']:.4f}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", type=Path)
    p.add_argument("--model", default="si-pvi-conv-vel-latent")
    p.add_argument("--write", type=Path, metavar="FILE", help="also write the table into FILE's `folds` block")
    args = p.parse_args(argv)
    lines, _ = table(args.folder, args.model)
    print("\n".join(lines))
    if args.write:
        begin, end = "<!-- BEGIN GENERATED: folds -->", "<!-- END GENERATED: folds -->"
        text = args.write.read_text()
        if begin not in text or end not in text:
            raise SystemExit(f"{args.write} has no {begin} … {end} block")
        head, rest = text.split(begin, 1)
        command = f"python -m pedcast_train.folds {args.folder}" + (
            f" --model {args.model}" if args.model != "si-pvi-conv-vel-latent" else "")
        body = [f"Printed by `cd training && {command}`:", ""] + lines
        args.write.write_text(head + begin + "\n" + "\n".join(body) + "\n" + end + rest.split(end, 1)[1])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
