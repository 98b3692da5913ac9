"""A two-epoch training smoke run on synthetic DUT-format clips: progress, checkpoints, determinism, resume."""
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from pedcast_train import train


def write_clip(path: Path, seed: int) -> None:
    rng = np.random.default_rng(seed)
    rows = ["frame_id,agent_id,x,y,type_id"]
    for agent in range(6):
        start, vel = rng.normal(size=2) * 5, rng.normal(size=2) * 0.13
        for fr in range(0, 120):
            x, y = start + vel * fr
            rows.append(f"{fr},{agent},{x:.4f},{y:.4f},0")
    for fr in range(0, 120):
        rows.append(f"{fr},99,{-20 + 0.9 * fr:.4f},0.5,1")
    path.write_text("\n".join(rows) + "\n")


def make_root(tmp_path: Path) -> Path:
    dut = tmp_path / "data" / "dut"
    dut.mkdir(parents=True)
    write_clip(dut / "intersection_01.txt", 1)
    write_clip(dut / "roundabout_01.txt", 2)
    write_clip(dut / "intersection_07.txt", 3)  # a val clip
    return tmp_path / "data"


def test_two_epochs_deterministic_and_resumable(tmp_path, capsys):
    root = make_root(tmp_path)
    common = ["--model", "si-pvi-conv", "--data", "dut", "--root", str(root), "--batch-peds", "64"]
    assert train.main(common + ["--epochs", "2", "--out", str(tmp_path / "a")]) == 0
    assert "epoch   1" in capsys.readouterr().out
    rec = json.loads((tmp_path / "a" / "run.json").read_text())
    assert [h["epoch"] for h in rec["history"]] == [0, 1]
    assert rec["command"].startswith("python -m pedcast_train.train --model si-pvi-conv")
    assert (tmp_path / "a" / "best.pt").exists()

    assert train.main(common + ["--epochs", "2", "--out", str(tmp_path / "b")]) == 0
    rec_b = json.loads((tmp_path / "b" / "run.json").read_text())
    assert [h["loss"] for h in rec_b["history"]] == [h["loss"] for h in rec["history"]]

    # stop after one epoch, then resume: the same weights as the straight two-epoch run
    one = tmp_path / "e"
    assert train.main(common + ["--epochs", "2", "--out", str(one), "--stop-after", "1"]) == 0
    assert train.main(common + ["--epochs", "2", "--out", str(one), "--resume"]) == 0
    last_a = torch.load(tmp_path / "a" / "last.pt", weights_only=False)
    resumed = torch.load(one / "last.pt", weights_only=False)
    for key, value in last_a["model"].items():
        assert torch.equal(value, resumed["model"][key]), key


@pytest.mark.parametrize("name", ["social-gan", "social-lstm", "si-pvi-lstm-vel"])
def test_other_families_train_resume_and_export(tmp_path, name):
    from pedcast_train.export import main as export_main

    root = make_root(tmp_path)
    out = tmp_path / name
    common = ["--model", name, "--data", "dut", "--root", str(root), "--batch-peds", "64", "--epochs", "2",
              "--out", str(out)]
    assert train.main(common + ["--stop-after", "1"]) == 0
    assert train.main(common + ["--resume"]) == 0
    assert [h["epoch"] for h in json.loads((out / "run.json").read_text())["history"]] == [0, 1]
    onnx_path = tmp_path / f"{name}.onnx"
    assert export_main(["--checkpoint", str(out / "best.pt"), "--out", str(onnx_path)]) == 0
    assert onnx_path.with_suffix(".run.json").exists()


def test_select_on_the_selection_split_trains_on_fit(tmp_path, capsys):
    from pedcast_train.export import main as export_main

    root = make_root(tmp_path)
    write_clip(root / "dut" / "intersection_06.txt", 4)  # a selection clip
    out = tmp_path / "sel"
    assert train.main(["--model", "conv", "--data", "dut", "--root", str(root), "--batch-peds", "64", "--epochs", "1",
                       "--select-on", "select", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "fit: " in printed and "select: " in printed
    rec = json.loads((out / "run.json").read_text())
    assert (rec["train_part"], rec["select_part"]) == ("fit", "select")
    onnx_path = tmp_path / "conv.onnx"
    assert export_main(["--checkpoint", str(out / "best.pt"), "--out", str(onnx_path)]) == 0
    import onnx
    meta = {p.key: p.value for p in onnx.load(str(onnx_path)).metadata_props}
    assert meta["pedcast.trained_on"] == "dut-fit"


def test_seeds_table_gives_mean_and_spread(tmp_path):
    from pedcast_train import seeds

    root = make_root(tmp_path)
    write_clip(root / "dut" / "intersection_06.txt", 4)  # a selection clip
    runs = []
    for seed in (0, 1):
        out = tmp_path / f"conv-seed{seed}"  # a record is named after its run directory
        assert train.main(["--model", "conv", "--data", "dut", "--root", str(root), "--batch-peds", "64",
                           "--epochs", "1", "--select-on", "select", "--seed", str(seed), "--out", str(out)]) == 0
        runs.append(out)
    records = seeds.load_group(runs, ["select", "val"], "dut", root, {}, tmp_path / "records")
    rows = seeds.table([records], ["select", "val"])
    assert rows[2].startswith("| `conv` | 0, 1 | dut select | ") and " ± " in rows[2]
    assert any(r.startswith("- `conv` dut val: seed 0: ADE") for r in rows)
    # The records print the same table without the run directories.
    saved = sorted((tmp_path / "records").glob("conv-seed*.json"))
    assert [p.name for p in saved] == ["conv-seed0.json", "conv-seed1.json"]
    again = seeds.load_group(saved, ["select", "val"], "dut", root, {}, None)
    assert seeds.table([again], ["select", "val"]) == rows
    # A model against itself shifted: an effect only where the shift exceeds twice the spread.
    shifted = [json.loads(json.dumps(r)) for r in again]
    spread = max(abs(again[0]["results"]["val"]["ade"] - again[1]["results"]["val"]["ade"]), 1e-6)
    for r in shifted:
        r["results"]["val"]["ade"] -= 10 * spread
    rows = seeds.effects((again, shifted), ["val"])
    verdicts = {row.split(" | ")[2] + " " + row.split(" | ")[3]: row.rsplit(" | ", 1)[1] for row in rows}
    assert verdicts["dut val ade"] == "B lower |"
    assert verdicts["dut val fde"] == "within the spread |"
    # The seed shipped is the one best on select; --write puts the command and its tables into a document.
    winner = min(again, key=lambda r: r["results"]["select"]["ade"])
    assert seeds.best(again)["seed"] == winner["seed"]
    doc = tmp_path / "MODELS.md"
    doc.write_text("intro\n<!-- BEGIN GENERATED: seeds t -->\nstale\n<!-- END GENERATED: seeds t -->\nend\n")
    argv = ["--runs", *map(str, saved), "--root", str(root), "--write", str(doc), "--block", "t"]
    assert seeds.main(argv) == 0
    text = doc.read_text()
    assert "stale" not in text and text.startswith("intro\n") and text.endswith("end\n")
    assert f"--runs {tmp_path}/records/conv-seed{{0,1}}.json`" in text and rows[0] not in text
    assert "\n".join(seeds.table([again], ["select", "val"])) in text
    # A checkpoint kept beside its run record (seed-records/MODEL-seedS.{pt,run.json}) exports with that record.
    import shutil

    import onnx

    from pedcast_train.export import main as export_main
    shutil.copyfile(runs[1] / "best.pt", tmp_path / "records" / "conv-seed1.pt")
    shutil.copyfile(runs[1] / "run.json", tmp_path / "records" / "conv-seed1.run.json")
    onnx_path = tmp_path / "conv-seed1.onnx"
    assert export_main(["--checkpoint", str(tmp_path / "records" / "conv-seed1.pt"), "--out", str(onnx_path)]) == 0
    meta = {p.key: p.value for p in onnx.load(str(onnx_path)).metadata_props}
    assert meta["pedcast.trained_on"] == "dut-fit"
    assert json.loads(onnx_path.with_suffix(".run.json").read_text())["seed"] == 1


def test_plan_aware_model_trains_resumes_and_exports(tmp_path):
    """Issue 43: the plan-aware model trains on the true futures as plans (dropped at random, deterministically),
    chooses its epoch on the mean ADE without and with plans, resumes to the same weights, and exports v1.3."""
    import onnx

    from pedcast_train.export import main as export_main

    root = make_root(tmp_path)
    name = "si-pvi-conv-vel-latent-plan"
    common = ["--model", name, "--data", "dut", "--root", str(root), "--batch-peds", "64", "--epochs", "2",
              "--max-windows", "40"]
    assert train.main(common + ["--out", str(tmp_path / "a")]) == 0
    one = tmp_path / "e"
    assert train.main(common + ["--out", str(one), "--stop-after", "1"]) == 0
    assert train.main(common + ["--out", str(one), "--resume"]) == 0
    straight = torch.load(tmp_path / "a" / "last.pt", weights_only=False)["model"]
    resumed = torch.load(one / "last.pt", weights_only=False)["model"]
    assert all(torch.equal(value, resumed[key]) for key, value in straight.items())
    from pedcast_train.checkpoint import load_checkpoint
    from pedcast_train.contract import example_inputs, example_plans

    model = load_checkpoint(one / "last.pt")[0]
    inputs = example_inputs(2, 3, 2, 4, k=model.noise_dim, seed=1)
    with torch.no_grad():  # the plan stream is alive: plans move the forecast
        moved = (model(*inputs, *example_plans(inputs[2], inputs[3], seed=1)) - model(*inputs)).abs().max()
    assert moved > 1e-6
    rec = json.loads((one / "run.json").read_text())
    assert all({"val_ade_plans", "val_score"} <= set(h) for h in rec["history"])
    onnx_path = tmp_path / f"{name}.onnx"
    assert export_main(["--checkpoint", str(one / "best.pt"), "--out", str(onnx_path)]) == 0
    proto = onnx.load(str(onnx_path))
    meta = {p.key: p.value for p in proto.metadata_props}
    assert (meta["pedcast.contract"], meta["pedcast.uses_plans"]) == ("1.3", "true")
    assert [i.name for i in proto.graph.input][5:] == ["veh_future", "veh_future_mask"]
