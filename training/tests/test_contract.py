"""Contract v1 to v1.3 guarantees (models/README.md), checked on every shipped ONNX file (a v1.3 file that reads
plans is fed none here, mask all 0; tests/test_plans.py holds it to the plans' own guarantees)."""
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from pedcast_train import models
from pedcast_train.contract import INPUTS, NEIGHBOUR_INPUTS, OUTPUT, PLAN_INPUTS, PRED_LEN
from pedcast_train.neighbour_input import feeds_with_neighbours

MODELS_DIR = Path(__file__).resolve().parents[2] / "models"
SHIPPED = sorted(MODELS_DIR.rglob("*.onnx"))
TOL = 1e-4
KEYS = ["pedcast.contract", "pedcast.model", "pedcast.obs_len", "pedcast.pred_len", "pedcast.dt",
        "pedcast.uses_vehicles", "pedcast.uses_social", "pedcast.stochastic", "pedcast.trained_on",
        "pedcast.description"]


def test_models_are_shipped():
    assert (MODELS_DIR / "linear.onnx") in SHIPPED


@pytest.fixture(scope="module", params=SHIPPED, ids=lambda p: str(p.relative_to(MODELS_DIR)))
def model(request):
    sess = ort.InferenceSession(str(request.param), providers=["CPUExecutionProvider"])
    k = sess.get_inputs()[INPUTS.index("noise")].shape[-1]
    return request.param, sess, k


def scene(rng, n, m, k, s=6):
    steps = np.arange(8, dtype=np.float32)[:, None]
    ped = (rng.normal(size=(1, n, 1, 2)) * 4 + rng.normal(size=(1, n, 1, 2)) * 0.5 * steps).astype(np.float32)
    veh = (rng.normal(size=(1, m, 1, 2)) * 8 + rng.normal(size=(1, m, 1, 2)) * 2.5 * steps).astype(np.float32)
    vmask = np.ones((1, m, 8), np.float32)
    vmask[0, 0, :3] = 0  # one vehicle enters late
    return {"ped_obs": ped, "ped_mask": np.ones((1, n), np.float32), "veh_obs": veh * vmask[..., None],
            "veh_mask": vmask, "noise": rng.normal(size=(1, s, n, k)).astype(np.float32)}


def run(sess, feeds):
    names = [i.name for i in sess.get_inputs()]
    if "veh_future" in names and "veh_future" not in feeds:  # v1.3: no plans
        b, m = feeds["veh_obs"].shape[:2]
        feeds = dict(feeds, veh_future=np.zeros((b, m, PRED_LEN, 2), np.float32),
                     veh_future_mask=np.zeros((b, m, PRED_LEN), np.float32))
    return sess.run([OUTPUT], feeds_with_neighbours(sess, feeds))[0]


def test_metadata_and_signature(model):
    path, sess, k = model
    proto = onnx.load(str(path), load_external_data=False)
    meta = {p.key: p.value for p in proto.metadata_props}
    assert [key for key in KEYS if key not in meta] == []
    version = meta["pedcast.contract"]
    assert version in ("1", "1.1", "1.2", "1.3")
    if version != "1":  # scene-level noise: the last scene_noise_dim of K, and joint worlds
        assert 0 <= int(meta["pedcast.scene_noise_dim"]) <= k and meta["pedcast.joint"] in ("true", "false")
    else:
        assert "pedcast.scene_noise_dim" not in meta and "pedcast.joint" not in meta
    if version == "1.2" or (version == "1.3" and "pedcast.neighbours" in meta):  # the nearest agents seen
        assert int(meta["pedcast.neighbours"]) >= 0 and int(meta["pedcast.vehicle_neighbours"]) >= 0
    else:
        assert "pedcast.neighbours" not in meta and "pedcast.vehicle_neighbours" not in meta
    # v1.3: optional inputs, each declared by its own key; the plans come after the five
    plans = meta.get("pedcast.uses_plans")
    assert plans in ((None, "true", "false") if version == "1.3" else (None,))
    given = meta.get("pedcast.neighbour_input")  # and the neighbours last, int64, for a neighbourhood file
    assert given in ((None, "true", "false") if version == "1.3" else (None,))
    expected = (list(INPUTS) + (list(PLAN_INPUTS) if plans == "true" else [])
                + (list(NEIGHBOUR_INPUTS) if given == "true" else []))
    if given == "true":
        assert int(meta["pedcast.neighbours"]) > 0 or int(meta["pedcast.vehicle_neighbours"]) > 0
        assert [i.type for i in sess.get_inputs()][-2:] == ["tensor(int64)"] * 2
    assert meta["pedcast.model"] == path.stem
    assert (meta["pedcast.obs_len"], meta["pedcast.pred_len"], float(meta["pedcast.dt"])) == ("8", "12", 0.4)
    for flag in ("pedcast.uses_vehicles", "pedcast.uses_social", "pedcast.stochastic"):
        assert meta[flag] in ("true", "false")
    assert meta["pedcast.description"] and "\n" not in meta["pedcast.description"]
    if "benchmarks" not in path.parts:  # a served file says what it is for (GET /v1/models: use_for)
        assert meta.get("pedcast.use_for") == models.USE_FOR[path.stem]
    assert [i.name for i in sess.get_inputs()] == expected
    assert [o.name for o in sess.get_outputs()] == [OUTPUT]
    assert isinstance(k, int) and k > 0
    shapes = {i.name: i.shape for i in sess.get_inputs()}
    assert all(isinstance(d, str) for d in shapes["ped_obs"][:2]) and shapes["ped_obs"][2:] == [8, 2]
    assert all(isinstance(d, str) for d in shapes["noise"][:3])
    # the output's step and coordinate axes are static, as the contract's [B, S, N, 12, 2] says (V2 metadata and
    # tritonclient read them from the graph)
    assert sess.get_outputs()[0].shape[3:] == [12, 2]


def test_shape_and_finite(model):
    _, sess, k = model
    out = run(sess, scene(np.random.default_rng(0), 5, 3, k))
    assert out.shape == (1, 6, 5, 12, 2)
    assert np.isfinite(out).all()


def test_padding_and_extra_scenes_change_nothing(model):
    _, sess, k = model
    rng = np.random.default_rng(1)
    base = scene(rng, 4, 2, k)
    ref = run(sess, base)
    n, m, pn, pm = 4, 2, 3, 2
    padded = {
        "ped_obs": np.concatenate([base["ped_obs"], rng.normal(size=(1, pn, 8, 2)).astype(np.float32) * 3], 1),
        "ped_mask": np.concatenate([base["ped_mask"], np.zeros((1, pn), np.float32)], 1),
        "veh_obs": np.concatenate([base["veh_obs"], rng.normal(size=(1, pm, 8, 2)).astype(np.float32) * 3], 1),
        "veh_mask": np.concatenate([base["veh_mask"], np.zeros((1, pm, 8), np.float32)], 1),
        "noise": np.concatenate([base["noise"], rng.normal(size=(1, 6, pn, k)).astype(np.float32)], 2),
    }
    other = scene(rng, n + pn, m + pm, k)
    batch = {key: np.concatenate([other[key], padded[key]], 0) for key in INPUTS}
    out = run(sess, batch)
    np.testing.assert_allclose(out[1:, :, :n], ref, atol=TOL)
    np.testing.assert_allclose(run(sess, padded)[:, :, :n], ref, atol=TOL)


def test_permutation_of_pedestrians_permutes_outputs(model):
    _, sess, k = model
    rng = np.random.default_rng(2)
    base = scene(rng, 6, 3, k)
    perm = rng.permutation(6)
    permuted = dict(base, ped_obs=base["ped_obs"][:, perm], noise=base["noise"][:, :, perm])
    np.testing.assert_allclose(run(sess, permuted), run(sess, base)[:, :, perm], atol=TOL)


def test_vehicle_masked_steps_are_ignored(model):
    _, sess, k = model
    rng = np.random.default_rng(3)
    base = scene(rng, 3, 2, k)
    moved = dict(base, veh_obs=base["veh_obs"].copy())
    moved["veh_obs"][0, 0, :3] = 1234.0  # the steps where vehicle 0 is masked
    np.testing.assert_allclose(run(sess, moved), run(sess, base), atol=TOL)


@pytest.mark.parametrize("case", ["lone", "coincident", "stationary", "far", "vehicle_on_pedestrian"])
def test_finite_in_corner_cases(model, case):
    _, sess, k = model
    rng = np.random.default_rng(4)
    feeds = scene(rng, 1 if case == "lone" else 4, 2, k)
    if case == "coincident":
        feeds["ped_obs"][:] = feeds["ped_obs"][:, :1]
    if case == "stationary":
        feeds["ped_obs"][:] = 3.0
        feeds["veh_obs"][:] = 3.0
    if case == "far":
        feeds["ped_obs"] *= 1e4
        feeds["veh_obs"] = (feeds["veh_obs"] * 1e4).clip(-1e5, 1e5)
    if case == "vehicle_on_pedestrian":
        feeds["veh_obs"][:, :] = feeds["ped_obs"][:, :1]
    out = run(sess, feeds)
    assert np.isfinite(out).all()
    assert out.shape[2] == feeds["ped_obs"].shape[1]


def test_deterministic_models_give_identical_samples(model):
    path, sess, k = model
    meta = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    out = run(sess, scene(np.random.default_rng(5), 3, 2, k))
    spread = float(np.abs(out - out[:, :1]).max())
    if meta["pedcast.stochastic"] == "false":
        assert spread < 1e-6
    else:
        assert spread > 1e-3, "a stochastic model's samples must differ (real samples, not copies)"


def test_a_joint_models_pedestrians_share_their_sample_s_world(model):
    """v1.1: the shared components of sample s, changed for every pedestrian alike, move every pedestrian's sample
    s and no other sample."""
    path, sess, k = model
    meta = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    shared = int(meta.get("pedcast.scene_noise_dim", "0"))
    if shared == 0:
        pytest.skip("no scene-level noise")
    feeds = scene(np.random.default_rng(6), 4, 2, k)
    feeds["noise"][..., k - shared:] = feeds["noise"][:, :, :1, k - shared:]  # one draw per sample, as served
    moved = dict(feeds, noise=feeds["noise"].copy())
    moved["noise"][:, 0, :, k - shared:] = np.random.default_rng(7).normal(size=shared).astype(np.float32)
    before, after = run(sess, feeds), run(sess, moved)
    assert (np.abs(after[:, 0] - before[:, 0]).reshape(4, -1).max(1) > 1e-3).all()
    np.testing.assert_allclose(after[:, 1:], before[:, 1:], atol=TOL)
