"""Trajectory data: readers for ETH/UCY and DUT, the standard 20-step window protocol, and batching.

A *track table* is the raw file content: rows (frame, agent_id, x, y, is_vehicle). A *sequence* is that table on a
0.4 s grid (ETH/UCY already is; DUT is 10 Hz and is split into four 2.5 Hz phases, frames f with f % 4 == phase).
A *window* is 20 consecutive grid frames of one sequence: the pedestrians present in all 20 frames (the only ones
predicted and scored, as in Social-STGCNN and Social-GAN) and every vehicle observed at any of the 8 observed
steps, with a per-step mask. Batches pad windows to the largest pedestrian and vehicle counts in the batch and say
which rows are real with masks, so that one forward pass covers many scenes.
"""
from __future__ import annotations

import csv
import math
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .contract import DT, OBS_LEN, PRED_LEN, SEQ_LEN  # noqa: F401  (re-exported: data.OBS_LEN etc.)

DATA_ROOT = Path(__file__).resolve().parents[2].parent / "shared" / "data"
ETH_UCY_SPLITS = ("eth", "hotel", "univ", "zara1", "zara2")
DUT_VAL_CLIPS = ("intersection_07", "intersection_10", "roundabout_02")
# The selection split, carved out of the DUT training clips (issue 11): checkpoints, seeds and variants are chosen
# on it, so that DUT val is reported untouched. Two crosswalk clips and one shared-space clip, like val; with vehicles
# in every one of them; 2,059 pedestrian-windows in 251 windows (val: 2,916 in 130), 3.4% of the training clips'.
DUT_SELECT_CLIPS = ("intersection_06", "intersection_11", "roundabout_11")
DUT_PARTS = ("train", "val", "fit", "select")
# The budgeted selection protocol (issue 30, models/MODELS.md "Choosing by folds"): the DUT training clips (select
# included) in DUT_FOLDS folds, crosswalk and shared-space clips dealt out in turn in name order, so that every fold
# holds both kinds. Part `foldK` is fold K, `foldK-rest` the other training clips.
DUT_FOLDS = 4


@dataclass
class Window:
    """One scene of 20 steps. Arrays are float32; positions in metres in the file's frame."""

    ped: np.ndarray  # [N, 20, 2]
    veh: np.ndarray  # [M, 20, 2] (zeros where unobserved)
    veh_mask: np.ndarray  # [M, 20] 1 where the vehicle is observed at that step
    source: str = ""


# ---------------------------------------------------------------------------------------------- readers


def read_eth_ucy(path: Path) -> np.ndarray:
    """Rows (frame, id, x, y, is_vehicle) of a tab-separated ETH/UCY file (frames step by 10 = 0.4 s)."""
    raw = np.loadtxt(path, dtype=np.float64, ndmin=2)
    if raw.size == 0:
        return np.zeros((0, 5))
    frames = np.round(raw[:, 0] / 10.0)  # grid index: 10 file frames = one 0.4 s step
    return np.column_stack([frames, raw[:, 1], raw[:, 2], raw[:, 3], np.zeros(len(raw))])


def read_dut(path: Path) -> list[np.ndarray]:
    """The four 2.5 Hz phases of a 10 Hz DUT CSV (`frame_id,agent_id,x,y,type_id`), each as rows
    (grid frame, id, x, y, is_vehicle)."""
    with open(path, newline="") as f:
        rows = [(int(r["frame_id"]), float(r["agent_id"]), float(r["x"]), float(r["y"]), float(r["type_id"]))
                for r in csv.DictReader(f)]
    table = np.array(rows, dtype=np.float64).reshape(-1, 5)
    phases = []
    for phase in range(4):
        sel = table[table[:, 0].astype(np.int64) % 4 == phase].copy()
        sel[:, 0] = (sel[:, 0] - phase) // 4
        phases.append(sel)
    return phases


# ---------------------------------------------------------------------------------------------- windows


def windows_from_table(table: np.ndarray, source: str = "", min_peds: int = 1) -> list[Window]:
    """Slide a 20-frame window by one grid step over a sequence (the standard protocol).

    A pedestrian counts when present in all 20 frames; a window counts when it has at least `min_peds` of them.
    Vehicles enter when observed at any of the 8 observed steps, masked per step over all 20.
    """
    if len(table) == 0:
        return []
    frames = np.unique(table[:, 0]).astype(np.int64)
    lo, hi = frames.min(), frames.max()
    is_veh = table[:, 4] > 0.5
    out: list[Window] = []
    # index: (frame, id) -> position, per agent kind
    ped_tracks = _tracks(table[~is_veh])
    veh_tracks = _tracks(table[is_veh])
    for start in range(lo, hi - SEQ_LEN + 2):
        steps = range(start, start + SEQ_LEN)
        peds = [np.array([tr[f] for f in steps], np.float32)
                for tr in ped_tracks.values() if all(f in tr for f in steps)]
        if len(peds) < min_peds:
            continue
        vehs, vmasks = [], []
        for tr in veh_tracks.values():
            mask = np.array([f in tr for f in steps], np.float32)
            if mask[:OBS_LEN].any():
                vehs.append(np.array([tr.get(f, (0.0, 0.0)) for f in steps], np.float32))
                vmasks.append(mask)
        veh = np.stack(vehs) if vehs else np.zeros((0, SEQ_LEN, 2), np.float32)
        vmask = np.stack(vmasks) if vmasks else np.zeros((0, SEQ_LEN), np.float32)
        out.append(Window(np.stack(peds), veh, vmask, source))
    return out


def _tracks(rows: np.ndarray) -> dict[float, dict[int, tuple[float, float]]]:
    tracks: dict[float, dict[int, tuple[float, float]]] = {}
    for f, aid, x, y, _ in rows:
        tracks.setdefault(aid, {})[int(f)] = (float(x), float(y))
    return tracks


def load_eth_ucy(split: str, part: str, root: Path = DATA_ROOT) -> list[Window]:
    """Windows of one ETH/UCY leave-one-out split (`eth`, …) and part (`train`, `val`, `test`).

    As in Social-STGCNN's data loader, a window needs at least 2 pedestrians present in all 20 frames."""
    files = sorted((root / "eth-ucy" / split / part).glob("*.txt"))
    if not files:
        raise FileNotFoundError(f"no ETH/UCY files under {root / 'eth-ucy' / split / part}")
    return [w for f in files for w in windows_from_table(read_eth_ucy(f), f.stem, min_peds=2)]


def dut_clips(part: str, root: Path = DATA_ROOT) -> list[Path]:
    """DUT clips of the split by clip: `val` is DUT_VAL_CLIPS, `train` every other file; `train` is itself split
    into `select` (DUT_SELECT_CLIPS, for choosing epochs, seeds and variants) and `fit` (the rest, trained on)."""
    files = sorted((root / "dut").glob("*.txt"))
    if not files:
        raise FileNotFoundError(f"no DUT files under {root / 'dut'}")
    if part == "val":
        return [f for f in files if f.stem in DUT_VAL_CLIPS]
    if part == "train":
        return [f for f in files if f.stem not in DUT_VAL_CLIPS]
    if part == "select":
        return [f for f in files if f.stem in DUT_SELECT_CLIPS]
    if part == "fit":
        return [f for f in files if f.stem not in DUT_VAL_CLIPS and f.stem not in DUT_SELECT_CLIPS]
    fold = re.fullmatch(r"fold(\d+)(-rest)?", part)
    if fold and int(fold.group(1)) < DUT_FOLDS:
        train = [f for f in files if f.stem not in DUT_VAL_CLIPS]
        dealt = [f for kind in ("intersection", "roundabout") for f in train if f.stem.startswith(kind)]
        held = {f.stem for f in dealt[int(fold.group(1))::DUT_FOLDS]}
        return [f for f in train if (f.stem in held) != bool(fold.group(2))]
    raise ValueError(f"DUT has parts {', '.join(DUT_PARTS)} and fold0..fold{DUT_FOLDS - 1} (each with -rest) here "
                     f"(test clips are held back), not {part!r}")


def load_dut(part: str, root: Path = DATA_ROOT, files: Sequence[Path] | None = None) -> list[Window]:
    """Windows of a DUT part (`train`, `val`, `fit`, `select`): every 4th 10 Hz frame, all four phases, one
    pedestrian suffices."""
    files = dut_clips(part, root) if files is None else files
    return [w for f in files for phase in read_dut(f) for w in windows_from_table(phase, f.stem, min_peds=1)]


def load_eth_ucy_all(root: Path = DATA_ROOT) -> list[Window]:
    """Windows of all eight ETH/UCY source files (`eth-ucy/raw/all_data`), each scene once (the leave-one-out
    splits repeat scenes across their parts): pedestrians only, so every window's vehicles are the masked dummy."""
    files = sorted((root / "eth-ucy" / "raw" / "all_data").glob("*.txt"))
    if not files:
        raise FileNotFoundError(f"no ETH/UCY files under {root / 'eth-ucy' / 'raw' / 'all_data'}")
    return [w for f in files for w in windows_from_table(read_eth_ucy(f), f.stem, min_peds=2)]


def load(dataset: str, part: str, root: Path = DATA_ROOT) -> list[Window]:
    """`dataset` is `dut`, `eth-ucy/<split>`, or `dut+eth-ucy`: DUT, with every ETH/UCY scene added to the parts
    trained on (`train`, `fit`) and nothing added to the parts that choose and report (`select`, `val`)."""
    if dataset == "dut":
        return load_dut(part, root)
    if dataset == "dut+eth-ucy":
        trained_on = part in ("train", "fit") or part.endswith("-rest")
        return load_dut(part, root) + (load_eth_ucy_all(root) if trained_on else [])
    if dataset.startswith("eth-ucy/"):
        return load_eth_ucy(dataset.split("/", 1)[1], part, root)
    raise ValueError(f"unknown dataset {dataset!r}: use 'dut', 'dut+eth-ucy' or "
                     f"'eth-ucy/<{'|'.join(ETH_UCY_SPLITS)}>'")


# ---------------------------------------------------------------------------------------------- batches


@dataclass
class Batch:
    """Padded tensors of the ONNX contract plus the ground truth. Shapes: ped_obs [B,N,8,2], ped_mask [B,N],
    veh_obs [B,M,8,2], veh_mask [B,M,8], ped_fut [B,N,12,2], veh_fut [B,M,12,2], veh_fut_mask [B,M,12]."""

    ped_obs: torch.Tensor
    ped_mask: torch.Tensor
    veh_obs: torch.Tensor
    veh_mask: torch.Tensor
    ped_fut: torch.Tensor
    veh_fut: torch.Tensor
    veh_fut_mask: torch.Tensor

    def to(self, device: torch.device | str) -> Batch:
        return Batch(*(getattr(self, f).to(device) for f in self.__dataclass_fields__))


def collate(windows: Sequence[Window], centre: bool = True) -> Batch:
    """Pad windows into one batch. With `centre`, each scene is shifted so that the mean last observed pedestrian
    position is the origin, as the service does (models only see relative quantities anyway)."""
    b = len(windows)
    n = max(len(w.ped) for w in windows)
    m = max(1, max(len(w.veh) for w in windows))  # contract: M >= 1, a masked dummy when there are none
    ped = np.zeros((b, n, SEQ_LEN, 2), np.float32)
    pmask = np.zeros((b, n), np.float32)
    veh = np.zeros((b, m, SEQ_LEN, 2), np.float32)
    vmask = np.zeros((b, m, SEQ_LEN), np.float32)
    for i, w in enumerate(windows):
        origin = w.ped[:, OBS_LEN - 1].mean(0) if centre else np.zeros(2, np.float32)
        ped[i, : len(w.ped)] = w.ped - origin
        pmask[i, : len(w.ped)] = 1
        if len(w.veh):
            veh[i, : len(w.veh)] = (w.veh - origin) * w.veh_mask[..., None]
            vmask[i, : len(w.veh)] = w.veh_mask
    t = torch.from_numpy
    return Batch(t(ped[:, :, :OBS_LEN]).contiguous(), t(pmask), t(veh[:, :, :OBS_LEN]).contiguous(),
                 t(vmask[:, :, :OBS_LEN]).contiguous(), t(ped[:, :, OBS_LEN:]).contiguous(),
                 t(veh[:, :, OBS_LEN:]).contiguous(), t(vmask[:, :, OBS_LEN:]).contiguous())


def batches(windows: Sequence[Window], max_peds: int, shuffle: bool, rng: np.random.Generator | None = None
            ) -> Iterator[list[Window]]:
    """Group windows into batches of about `max_peds` real pedestrians. Windows are bucketed by size so that
    padding stays small; with `shuffle` the buckets and their order are drawn from `rng`."""
    order = np.argsort([len(w.ped) for w in windows], kind="stable")
    if shuffle:
        assert rng is not None
        # jitter the size order so that batches differ between epochs but stay roughly size-homogeneous
        keys = np.array([len(w.ped) for w in windows], np.float64) * (1 + 0.3 * rng.random(len(windows)))
        order = np.argsort(keys, kind="stable")
    groups: list[list[Window]] = []
    cur: list[Window] = []
    count = 0
    for idx in order:
        w = windows[int(idx)]
        if cur and count + len(w.ped) > max_peds:
            groups.append(cur)
            cur, count = [], 0
        cur.append(w)
        count += len(w.ped)
    if cur:
        groups.append(cur)
    if shuffle:
        assert rng is not None
        groups = [groups[i] for i in rng.permutation(len(groups))]
    yield from groups


def augment(batch: Batch, rng: torch.Generator) -> Batch:
    """Rotate and reflect each scene about the origin by a random angle: valid for bird's-eye data without maps."""
    b = batch.ped_obs.shape[0]
    theta = torch.rand(b, generator=rng) * 2 * math.pi
    flip = (torch.rand(b, generator=rng) < 0.5).float() * 2 - 1
    c, s = torch.cos(theta), torch.sin(theta)
    rot = torch.stack([torch.stack([c, -s], -1), torch.stack([s * flip, c * flip], -1)], -2)  # [B,2,2]

    def apply(x: torch.Tensor) -> torch.Tensor:
        return torch.einsum("bij,b...j->b...i", rot, x)

    return Batch(apply(batch.ped_obs), batch.ped_mask, apply(batch.veh_obs) * batch.veh_mask[..., None],
                 batch.veh_mask, apply(batch.ped_fut), apply(batch.veh_fut) * batch.veh_fut_mask[..., None],
                 batch.veh_fut_mask)


def describe(windows: Iterable[Window]) -> str:
    ws = list(windows)
    peds = sum(len(w.ped) for w in ws)
    vehs = sum(int(w.veh_mask[:, :OBS_LEN].any(1).sum()) for w in ws)
    return f"{len(ws)} windows, {peds} pedestrian-windows, {vehs} vehicle-windows"
