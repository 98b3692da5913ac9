"""The neighbours a file with `pedcast.neighbour_input` is given (contract v1.3, models/README.md; issue 45): the
reference of the rule the graph's `interactions.nearest` follows and the service's grid search (src/engine/
neighbours.rs) reproduces. numpy only, so that a client without torch (tests/v2/check.py) can feed such a file."""
from __future__ import annotations

import numpy as np

NEIGHBOUR_INPUTS = ("ped_neighbours", "veh_neighbours")  # after the five inputs and any plans
NEIGHBOUR_INPUT_KEY = "pedcast.neighbour_input"
TIE_MARGIN = 4  # agents tied with the k-th nearest kept beyond k (the permutation guarantee under ties)


def neighbour_indices(ped_obs: np.ndarray, ped_mask: np.ndarray, veh_obs: np.ndarray, veh_mask: np.ndarray,
                      k: int, k_v: int) -> dict[str, np.ndarray]:
    """The reference of the v1.3 neighbour inputs (models/README.md), what `nearest` keeps, in its order: for each
    pedestrian, the real pedestrians whose key (squared float32 distance at the last observed step) is at most the
    (k+1)-th smallest, itself included, the smaller key first and the lower index first among equal keys, at most
    k+1+TIE_MARGIN of them; and the same over the vehicles seen at some step (distance to where each was last seen)
    with k_v and at most k_v+TIE_MARGIN. -1 pads each row to that most (1 where k is 0), whatever the scene, so
    that a scene's inputs have the same shape alone and batched."""
    last = ped_obs[:, :, -1].astype(np.float32)
    none = np.full((last.shape[0], last.shape[1], 1), -1, np.int64)  # k = 0: the model sees every agent
    seen_at = np.where(veh_mask > 0.5, np.arange(1, veh_mask.shape[2] + 1), 0).max(2)  # [B,M], 0: never
    at = np.maximum(seen_at - 1, 0)
    veh_last = np.take_along_axis(veh_obs, at[:, :, None, None].repeat(2, 3), 2)[:, :, 0].astype(np.float32)

    def chosen(real: np.ndarray, points: np.ndarray, want: int) -> list[list[list[int]]]:
        out = []
        for b in range(last.shape[0]):
            rows = []
            for i in range(last.shape[1]):
                if ped_mask[b, i] <= 0.5:
                    rows.append([])
                    continue
                d = points[b] - last[b, i]
                key = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
                cand = np.flatnonzero(real[b])
                order = cand[np.lexsort((cand, key[cand]))]
                if len(order) > want:
                    kth = key[order[want - 1]]
                    order = order[key[order] <= kth]
                rows.append(order[: want + TIE_MARGIN].tolist())
            out.append(rows)
        return out

    def padded(rows: list[list[list[int]]], width: int) -> np.ndarray:
        out = np.full((last.shape[0], last.shape[1], width), -1, np.int64)
        for b, scene in enumerate(rows):
            for i, r in enumerate(scene):
                out[b, i, : len(r)] = r
        return out

    return {"ped_neighbours": padded(chosen(ped_mask > 0.5, last, k + 1), k + 1 + TIE_MARGIN) if k else none,
            "veh_neighbours": padded(chosen(seen_at > 0, veh_last, k_v), k_v + TIE_MARGIN) if k_v else none}


def feeds_with_neighbours(sess, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """`feeds` plus `neighbour_indices` where an onnxruntime session takes them (contract v1.3), for its
    `pedcast.neighbours` and `pedcast.vehicle_neighbours`."""
    if NEIGHBOUR_INPUTS[0] not in {i.name for i in sess.get_inputs()} or NEIGHBOUR_INPUTS[0] in feeds:
        return feeds
    meta = sess.get_modelmeta().custom_metadata_map
    return feeds | neighbour_indices(feeds["ped_obs"], feeds["ped_mask"], feeds["veh_obs"], feeds["veh_mask"],
                                     int(meta["pedcast.neighbours"]), int(meta["pedcast.vehicle_neighbours"]))
