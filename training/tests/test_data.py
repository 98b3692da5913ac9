"""Loaders and the window protocol, on small files the tests write themselves."""
from pathlib import Path

import numpy as np
import torch

from pedcast_train import data


def write_eth_ucy(path: Path, tracks: dict[int, range]) -> None:
    """Pedestrian id -> grid frames it is present at; positions walk along x."""
    lines = []
    for f in range(0, 40):
        for pid, frames in tracks.items():
            if f in frames:
                lines.append(f"{f * 10:.1f}\t{pid:.1f}\t{0.5 * f + pid:.2f}\t{float(pid):.2f}")
    path.write_text("\n".join(lines) + "\n")


def test_eth_ucy_windows_need_full_tracks_and_two_pedestrians(tmp_path):
    f = tmp_path / "scene.txt"
    write_eth_ucy(f, {1: range(0, 25), 2: range(0, 22), 3: range(3, 30)})
    windows = data.windows_from_table(data.read_eth_ucy(f), min_peds=2)
    # starts 0..2: peds 1 and 2 full (3 starts at 3); starts 3..5: peds 1, 3 (ped 2 ends at 21: start 2 is last)
    counts = [len(w.ped) for w in windows]
    assert counts == [2, 2, 2, 2, 2, 2]
    w0 = windows[0]
    assert w0.ped.shape == (2, 20, 2)
    np.testing.assert_allclose(w0.ped[0, :, 0], 0.5 * np.arange(20) + 1, atol=1e-5)
    assert w0.veh.shape == (0, 20, 2)


def test_dut_phases_and_vehicle_masks(tmp_path):
    f = tmp_path / "clip.txt"
    rows = ["frame_id,agent_id,x,y,type_id"]
    for fr in range(0, 100):  # 10 Hz, 10 s
        rows.append(f"{fr},7,{0.13 * fr},1.0,0")
        if 30 <= fr < 60:  # a vehicle seen for 3 s
            rows.append(f"{fr},9,{20 - 0.8 * fr},-2.0,1")
    f.write_text("\n".join(rows) + "\n")
    phases = data.read_dut(f)
    assert [len(p) for p in phases] == [25 + 7, 25 + 7, 25 + 8, 25 + 8]  # vehicle frames 30..59 split 7, 7, 8, 8
    windows = data.load_dut("train", files=[f])
    # 25 grid frames per phase -> 6 windows per phase
    assert len(windows) == 24
    w = windows[0]  # phase 0, observed grid steps 0..7; the vehicle is at grid 8..14 (frames 32..56)
    assert w.veh.shape[0] == 0
    with_vehicle = [w for w in windows if len(w.veh)]
    assert with_vehicle, "windows whose observed steps see the vehicle must include it"
    v = with_vehicle[0]
    assert v.veh_mask[0, : data.OBS_LEN].any()
    assert ((v.veh_mask[0] == 0) <= (v.veh[0].sum(-1) == 0)).all()
    # 2.5 Hz: consecutive grid steps are 0.4 s = 4 file frames apart
    np.testing.assert_allclose(np.diff(v.ped[0, :, 0]), 0.13 * 4, atol=1e-4)


def test_collate_pads_and_centres():
    a = data.Window(np.ones((2, 20, 2), np.float32), np.zeros((0, 20, 2), np.float32), np.zeros((0, 20), np.float32))
    b = data.Window(np.full((3, 20, 2), 5.0, np.float32), np.full((1, 20, 2), 7.0, np.float32),
                    np.ones((1, 20), np.float32))
    batch = data.collate([a, b])
    assert batch.ped_obs.shape == (2, 3, 8, 2) and batch.ped_fut.shape == (2, 3, 12, 2)
    assert batch.veh_obs.shape == (2, 1, 8, 2)
    assert batch.ped_mask.tolist() == [[1, 1, 0], [1, 1, 1]]
    assert batch.veh_mask[0].sum() == 0 and batch.veh_mask[1].sum() == 8
    assert torch.allclose(batch.ped_obs[1], torch.zeros(3, 8, 2))  # centred on the mean last position
    assert torch.allclose(batch.veh_obs[1], torch.full((1, 8, 2), 2.0))


def test_augment_preserves_distances():
    b = data.collate([data.Window(np.random.default_rng(0).normal(size=(4, 20, 2)).astype(np.float32),
                                  np.zeros((0, 20, 2), np.float32), np.zeros((0, 20), np.float32))])
    r = data.augment(b, torch.Generator().manual_seed(1))
    def dists(x):
        p = x.reshape(-1, 2)
        return (p[:, None] - p[None]).norm(dim=-1)
    d0, d1 = dists(b.ped_obs[0]), dists(r.ped_obs[0])
    assert torch.allclose(d0, d1, atol=1e-4)
    assert not torch.allclose(b.ped_obs, r.ped_obs)


def test_batches_cover_every_window_once():
    ws = [data.Window(np.zeros((n, 20, 2), np.float32), np.zeros((0, 20, 2), np.float32),
                      np.zeros((0, 20), np.float32), source=str(i)) for i, n in enumerate([1, 5, 3, 9, 2, 2, 7])]
    groups = list(data.batches(ws, 10, shuffle=True, rng=np.random.default_rng(0)))
    seen = sorted(w.source for g in groups for w in g)
    assert seen == sorted(str(i) for i in range(7))
    assert all(sum(len(w.ped) for w in g) <= 10 or len(g) == 1 for g in groups)


def test_dut_parts_split_by_clip(tmp_path):
    dut = tmp_path / "dut"
    dut.mkdir()
    for stem in ["intersection_01", "intersection_06", "intersection_07", "roundabout_11", "roundabout_03"]:
        (dut / f"{stem}.txt").write_text("frame_id,agent_id,x,y,type_id\n")
    stems = {part: [f.stem for f in data.dut_clips(part, tmp_path)] for part in data.DUT_PARTS}
    assert stems["val"] == ["intersection_07"]
    assert stems["train"] == ["intersection_01", "intersection_06", "roundabout_03", "roundabout_11"]
    assert stems["select"] == ["intersection_06", "roundabout_11"]
    assert stems["fit"] == ["intersection_01", "roundabout_03"]
    assert not set(data.DUT_SELECT_CLIPS) & set(data.DUT_VAL_CLIPS)


def test_dut_plus_eth_ucy_adds_pedestrians_to_the_trained_parts_only(tmp_path):
    dut = tmp_path / "dut"
    dut.mkdir()
    rows = ["frame_id,agent_id,x,y,type_id"] + [f"{fr},7,{0.13 * fr},1.0,0" for fr in range(100)]
    for clip in ("intersection_01", data.DUT_SELECT_CLIPS[0], data.DUT_VAL_CLIPS[0]):
        (dut / f"{clip}.txt").write_text("\n".join(rows) + "\n")
    raw = tmp_path / "eth-ucy" / "raw" / "all_data"
    raw.mkdir(parents=True)
    write_eth_ucy(raw / "scene.txt", {1: range(0, 25), 2: range(0, 22), 3: range(3, 30)})
    eth = data.load_eth_ucy_all(tmp_path)
    assert len(eth) == 6 and all(len(w.veh) == 0 for w in eth)
    for part in ("fit", "train"):
        combined = data.load("dut+eth-ucy", part, tmp_path)
        assert len(combined) == len(data.load("dut", part, tmp_path)) + len(eth)
        assert {w.source for w in combined} >= {"intersection_01", "scene"}
    for part in ("select", "val"):
        dut_only = data.load("dut+eth-ucy", part, tmp_path)
        assert [w.source for w in dut_only] == [w.source for w in data.load("dut", part, tmp_path)]
        assert all(w.source != "scene" for w in dut_only)
