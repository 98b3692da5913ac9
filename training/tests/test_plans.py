"""Contract v1.3 plans (issue 43, models/README.md "v1.3"): every file that declares `pedcast.uses_plans` = "true"
(the shipped ones under models/, and a small one exported here, so that the guarantees are tested before any is
shipped) against the plans' guarantees: no plan = no information, padding with plan rows, permutations with plans,
and a planned vehicle that the frames do not show (veh_mask all 0) counts through its plan."""
import os
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from pedcast_train import models
from pedcast_train.contract import INPUTS, OUTPUT, PLAN_INPUTS, PRED_LEN, USES_PLANS_KEY
from pedcast_train.export import export
from pedcast_train.neighbour_input import feeds_with_neighbours

MODELS_DIR = Path(__file__).resolve().parents[2] / "models"
TOL = 1e-4
PLAN_MODEL = "si-pvi-conv-vel-latent-plan"


def _meta(path: Path) -> dict[str, str]:
    return {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}


SHIPPED = [p for p in sorted(MODELS_DIR.rglob("*.onnx")) if _meta(p).get(USES_PLANS_KEY) == "true"]
# files not (yet) shipped, e.g. PEDCAST_PLAN_FILES=runs/plan/si-pvi-conv-vel-latent-plan.onnx
SHIPPED += [Path(p).resolve() for p in os.environ.get("PEDCAST_PLAN_FILES", "").split(os.pathsep) if p]


@pytest.fixture(scope="module", params=["exported here"] + SHIPPED,
                ids=lambda p: p if isinstance(p, str) else p.name)
def plan_file(request, tmp_path_factory):
    if isinstance(request.param, Path):
        path = request.param
    else:  # untrained, with the plan stream's last layer drawn (zero at init) so that plans matter
        torch.manual_seed(0)
        model = models.build(PLAN_MODEL)
        with torch.no_grad():
            w = model.plan_out[-1].weight
            w.copy_(torch.randn(w.shape, generator=torch.Generator().manual_seed(1)) * 0.3)
        path = tmp_path_factory.mktemp("plans") / f"{PLAN_MODEL}.onnx"
        export(model, path, "none")
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return path, sess, sess.get_inputs()[INPUTS.index("noise")].shape[-1]


def scene(rng, n, m, k, s=6, planned=None):
    """Walking pedestrians and driving vehicles, each vehicle planned at constant velocity (`planned`: which)."""
    steps = np.arange(8, dtype=np.float32)[:, None]
    ped = (rng.normal(size=(1, n, 1, 2)) * 4 + rng.normal(size=(1, n, 1, 2)) * 0.5 * steps).astype(np.float32)
    vstart, vvel = rng.normal(size=(1, m, 1, 2)) * 8, rng.normal(size=(1, m, 1, 2)) * 2.5
    veh = (vstart + vvel * steps).astype(np.float32)
    fut = (vstart + vvel * np.arange(8, 8 + PRED_LEN)[:, None]).astype(np.float32)
    vmask = np.ones((1, m, 8), np.float32)
    vmask[0, 0, :3] = 0  # one vehicle enters late
    fmask = np.zeros((1, m, PRED_LEN), np.float32)
    fmask[0, list(range(m)) if planned is None else planned] = 1
    fmask[0, 0, -4:] = 0  # and its plan ends early
    return {"ped_obs": ped, "ped_mask": np.ones((1, n), np.float32), "veh_obs": veh * vmask[..., None],
            "veh_mask": vmask, "noise": rng.normal(size=(1, s, n, k)).astype(np.float32),
            "veh_future": fut * fmask[..., None], "veh_future_mask": fmask}


def run(sess, feeds):
    return sess.run([OUTPUT], feeds_with_neighbours(sess, feeds))[0]


def test_signature_and_metadata(plan_file):
    path, sess, k = plan_file
    meta = _meta(path)
    assert (meta["pedcast.contract"], meta[USES_PLANS_KEY]) == ("1.3", "true")
    assert {"pedcast.scene_noise_dim", "pedcast.joint"} <= set(meta)  # v1.1's keys kept
    inputs = {i.name: i for i in sess.get_inputs()}
    assert [i.name for i in sess.get_inputs()] == list(INPUTS) + list(PLAN_INPUTS)
    b, m = inputs["veh_obs"].shape[:2]
    assert inputs["veh_future"].shape == [b, m, PRED_LEN, 2] and inputs["veh_future_mask"].shape == [b, m, PRED_LEN]
    assert isinstance(b, str) and isinstance(m, str)
    assert all(inputs[name].type == "tensor(float)" for name in PLAN_INPUTS)


def test_no_plan_is_no_information(plan_file):
    _, sess, k = plan_file
    rng = np.random.default_rng(0)
    base = scene(rng, 5, 3, k)
    base["veh_future_mask"][:] = 0
    ref = run(sess, dict(base, veh_future=np.zeros_like(base["veh_future"])))
    for junk in (rng.normal(size=base["veh_future"].shape) * 100, np.full(base["veh_future"].shape, 1e6),
                 np.full(base["veh_future"].shape, np.nan), np.full(base["veh_future"].shape, np.inf)):
        np.testing.assert_allclose(run(sess, dict(base, veh_future=junk.astype(np.float32))), ref, atol=TOL)
    # and a planned vehicle's steps without a position given are ignored
    planned = scene(np.random.default_rng(1), 4, 3, k)
    moved = dict(planned, veh_future=planned["veh_future"].copy())
    moved["veh_future"][0, 0, -4:] = 1234.0  # vehicle 0's plan ends 4 steps early
    np.testing.assert_allclose(run(sess, moved), run(sess, planned), atol=TOL)


def test_padding_with_plan_rows_changes_nothing(plan_file):
    _, sess, k = plan_file
    rng = np.random.default_rng(2)
    base = scene(rng, 4, 3, k)
    ref = run(sess, base)
    pn, pm = 2, 3
    junk = lambda *shape: rng.normal(size=(1, *shape)).astype(np.float32) * 3  # noqa: E731
    padded = {
        "ped_obs": np.concatenate([base["ped_obs"], junk(pn, 8, 2)], 1),
        "ped_mask": np.concatenate([base["ped_mask"], np.zeros((1, pn), np.float32)], 1),
        "veh_obs": np.concatenate([base["veh_obs"], junk(pm, 8, 2)], 1),
        "veh_mask": np.concatenate([base["veh_mask"], np.zeros((1, pm, 8), np.float32)], 1),
        "noise": np.concatenate([base["noise"], junk(6, pn, k).reshape(1, 6, pn, k)], 2),
        "veh_future": np.concatenate([base["veh_future"], junk(pm, PRED_LEN, 2)], 1),
        "veh_future_mask": np.concatenate([base["veh_future_mask"], np.zeros((1, pm, PRED_LEN), np.float32)], 1),
    }
    np.testing.assert_allclose(run(sess, padded)[:, :, :4], ref, atol=TOL)
    other = scene(rng, 4 + pn, 3 + pm, k)
    batch = {key: np.concatenate([other[key], padded[key]], 0) for key in padded}
    np.testing.assert_allclose(run(sess, batch)[1:, :, :4], ref, atol=TOL)


def test_permutations_with_plans(plan_file):
    _, sess, k = plan_file
    rng = np.random.default_rng(3)
    base = scene(rng, 6, 4, k, planned=[0, 2, 3])
    ref = run(sess, base)
    perm = rng.permutation(4)
    vehicles = {key: base[key][:, perm] for key in ("veh_obs", "veh_mask", "veh_future", "veh_future_mask")}
    np.testing.assert_allclose(run(sess, dict(base, **vehicles)), ref, atol=TOL)
    perm = rng.permutation(6)
    peds = dict(base, ped_obs=base["ped_obs"][:, perm], noise=base["noise"][:, :, perm])
    np.testing.assert_allclose(run(sess, peds), ref[:, :, perm], atol=TOL)


def test_a_planned_vehicle_without_a_past_changes_the_forecast(plan_file):
    """The planner's own vehicle, not in the frames: veh_mask all 0, its plan driving through the pedestrians'
    path. With the plan it changes the forecast; with its plan mask 0 too it is padding."""
    _, sess, k = plan_file
    base = scene(np.random.default_rng(4), 3, 2, k, planned=[])
    ref = run(sess, base)
    ped = base["ped_obs"][0]
    cv = ped[:, -1] + (ped[:, -1] - ped[:, -2]) * np.arange(1, PRED_LEN + 1)[:, None, None]  # [12,N,2]
    own = cv[:, 0][None, None].astype(np.float32)  # on pedestrian 0's constant-velocity path, step by step
    with_own = dict(base, veh_obs=np.concatenate([base["veh_obs"], np.full((1, 1, 8, 2), 77.0, np.float32)], 1),
                    veh_mask=np.concatenate([base["veh_mask"], np.zeros((1, 1, 8), np.float32)], 1),
                    veh_future=np.concatenate([base["veh_future"], own], 1),
                    veh_future_mask=np.concatenate([base["veh_future_mask"], np.ones((1, 1, PRED_LEN),
                                                                                     np.float32)], 1))
    assert np.abs(run(sess, with_own) - ref).max() > 1e-3
    unplanned = dict(with_own, veh_future_mask=np.zeros_like(with_own["veh_future_mask"]))
    np.testing.assert_allclose(run(sess, unplanned), ref, atol=TOL)


@pytest.mark.parametrize("case", ["far", "plan_on_pedestrian", "lone_planned_only"])
def test_finite_with_plans(plan_file, case):
    _, sess, k = plan_file
    feeds = scene(np.random.default_rng(5), 1 if case == "lone_planned_only" else 4, 2, k)
    if case == "far":
        for key in ("ped_obs", "veh_obs", "veh_future"):
            feeds[key] = (feeds[key] * 1e4).clip(-1e5, 1e5)
    if case == "plan_on_pedestrian":
        feeds["veh_future"][:] = feeds["ped_obs"][:, :1, -1:]
    if case == "lone_planned_only":  # every vehicle known by its plan alone
        feeds["veh_mask"][:] = 0
    out = run(sess, feeds)
    assert np.isfinite(out).all() and out.shape[2] == feeds["ped_obs"].shape[1]


def test_go_and_stop(plan_file):
    """Issue 43's sanity check of a trained file: a pedestrian walking towards the lane of a car that reaches its
    crossing point at +2.8 s; the car's plan drives through, or brakes to a stop 4 m short of it. The forecasts
    differ, and under the plan that drives through the samples keep further from that car."""
    path, sess, k = plan_file
    if not isinstance(path, Path) or not path.exists() or _meta(path)["pedcast.trained_on"] == "none":
        pytest.skip("an untrained file has no reaction to check")
    obs, fut = np.arange(-7, 1, dtype=np.float32), np.arange(1, PRED_LEN + 1, dtype=np.float32)
    ped = np.stack([np.zeros(8), -3.6 + 0.52 * obs], -1)[None, None]  # walking +y, 1.3 m/s, towards y = 0
    veh = np.stack([-14 + 2.0 * obs, np.zeros(8)], -1)[None, None]  # driving +x along y = 0 at 5 m/s
    go = np.stack([-14 + 2.0 * fut, np.zeros(PRED_LEN)], -1)
    stop = np.stack([-14 + np.cumsum(2.0 * np.maximum(0, 1 - fut / 5)), np.zeros(PRED_LEN)], -1)
    base = {"ped_obs": ped.astype(np.float32), "ped_mask": np.ones((1, 1), np.float32),
            "veh_obs": veh.astype(np.float32), "veh_mask": np.ones((1, 1, 8), np.float32),
            "noise": np.random.default_rng(0).standard_normal((1, 20, 1, k)).astype(np.float32),
            "veh_future_mask": np.ones((1, 1, PRED_LEN), np.float32)}
    out = {name: run(sess, dict(base, veh_future=plan[None, None].astype(np.float32)))[0, :, 0]
           for name, plan in (("go", go), ("stop", stop))}
    assert np.abs(out["go"] - out["stop"]).max() > 0.05
    closest = {name: np.linalg.norm(p - go[None], axis=-1).min(1).mean() for name, p in out.items()}
    assert closest["go"] > closest["stop"], closest


def test_a_plan_model_started_from_its_twin_forecasts_as_the_twin_and_a_stranger_is_refused(tmp_path) -> None:
    """train.py --init-twin: the backbone from the plan-blind twin's checkpoint, the plan stream at zero: the same
    forecasts as the twin, with plans or without."""
    import argparse

    from pedcast_train import train
    from pedcast_train.checkpoint import save_checkpoint

    torch.manual_seed(3)
    twin = models.build("si-pvi-conv-vel-latent")
    save_checkpoint(tmp_path / "twin.pt", twin)
    args = argparse.Namespace(model=PLAN_MODEL, seed=0, init=None, init_twin=tmp_path / "twin.pt", lr=1e-3,
                              weight_decay=0.0, epochs=2)
    model = train.new_run(args, torch.device("cpu")).model.eval()
    b, n, m = 1, 3, 2
    ped_obs, veh_obs = torch.randn(b, n, 8, 2), torch.randn(b, m, 8, 2)
    ped_mask, veh_mask = torch.ones(b, n), torch.ones(b, m, 8)
    noise = torch.randn(b, 20, n, twin.noise_dim)
    future, future_mask = torch.randn(b, m, PRED_LEN, 2), torch.ones(b, m, PRED_LEN)
    with torch.no_grad():
        want = twin.eval()(ped_obs, ped_mask, veh_obs, veh_mask, noise)
        assert torch.allclose(model(ped_obs, ped_mask, veh_obs, veh_mask, noise), want)
        assert torch.allclose(model(ped_obs, ped_mask, veh_obs, veh_mask, noise, future, future_mask), want)
    save_checkpoint(tmp_path / "stranger.pt", models.build("si-pvi-lstm"))
    with pytest.raises(ValueError, match="is not si-pvi-conv-vel-latent-plan's plan-blind twin"):
        train.new_run(argparse.Namespace(**{**vars(args), "init_twin": tmp_path / "stranger.pt"}), torch.device("cpu"))
