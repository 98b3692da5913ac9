"""Client.models, predict and predict_stream against the real server: the numbers are REST's, errors carry the
server's codes, a stream keeps its order and survives the server's SIGKILL and replacement."""

from __future__ import annotations

import copy
import threading
import time
from typing import Any

import grpc
import numpy as np
import pytest
from conftest import free_port, rest, shipped_models, typical, wait_until, walkers

import pedcast_client as pc


def test_models_lists_the_shipped_models(client: pc.Client, http: str) -> None:
    models = client.models()
    assert [m.name for m in models] == shipped_models()
    status, body = rest(http, "/v1/models")
    assert status == 200
    assert client.default_model == body["default"]
    assert client.default_joint_model == body["default_joint"]
    by_name = {m["name"]: m for m in body["models"]}
    for m in models:
        r = by_name[m.name]
        assert (m.version, m.description, m.stochastic, m.joint, m.uses_social, m.uses_vehicles, m.trained_on) == (
            r["version"], r["description"], r["stochastic"], r["joint"], r["uses_social"], r["uses_vehicles"], r["trained_on"])
        assert m.raw.noise_dim == r["noise_dim"]


def f32(values: Any) -> np.ndarray:
    """REST numbers as the server's gRPC floats: the nearest float32, widened back."""
    return np.asarray(values, dtype=np.float32).astype(np.float64)


def assert_same_as_rest(f: pc.Forecast, r: dict[str, Any]) -> None:
    peds = r["pedestrians"]
    assert f.ids == [str(p["id"]) for p in peds]
    assert (f.model, f.model_version, f.seed, f.num_samples, f.t0) == (r["model"], r["model_version"], r["seed"], r["num_samples"], r["t0"])
    np.testing.assert_array_equal(f.horizon, r["horizon"])
    np.testing.assert_array_equal(f.mean, f32([p["mean"] for p in peds]))
    assert f.samples.shape == (len(peds), r["num_samples"], 12, 2)
    assert f.samples.dtype == np.float64
    np.testing.assert_array_equal(f.samples, f32([p["samples"] for p in peds]))
    np.testing.assert_array_equal(f.observed_steps, [p["observed_steps"] for p in peds])
    assert f.skipped == [(str(s["id"]), s["type"], s["reason"]) for s in r["skipped"]]


@pytest.mark.parametrize("model", ["linear", "si-pvi-conv-vel-joint", None])
def test_predict_gives_the_rest_numbers(client: pc.Client, http: str, model: str | None) -> None:
    scene = typical()
    scene["frames"][-1]["agents"].append({"id": 99, "type": "cyclist", "x": 1.0, "y": 2.0})  # skipped, an integer id
    out = {"modes": 3, "gaussian": True}
    f = client.predict(scene, model=model, seed=11, num_samples=16, output=out)
    body = dict(copy.deepcopy(scene), seed=11, num_samples=16, output=out, **({"model": model} if model else {}))
    status, r = rest(http, "/v1/predict", body)
    assert status == 200, r
    assert_same_as_rest(f, r)
    assert f.model == (model or client.default_model)
    assert f.skipped == [("99", "cyclist", "unsupported_type")]
    peds = r["pedestrians"]
    k = max(len(p["modes"]) for p in peds)
    assert f.modes is not None and f.modes.trajectories.shape == (len(peds), k, 12, 2)
    for i, p in enumerate(peds):
        n = len(p["modes"])
        assert f.modes.count[i] == n
        np.testing.assert_array_equal(f.modes.probabilities[i, :n], [m["probability"] for m in p["modes"]])
        np.testing.assert_array_equal(f.modes.trajectories[i, :n], f32([m["trajectory"] for m in p["modes"]]))
        assert np.isnan(f.modes.trajectories[i, n:]).all() and (f.modes.probabilities[i, n:] == 0).all()
        assert f.modes.samples[i] == [m["samples"] for m in p["modes"]]
    assert f.gaussians is not None and f.gaussians.cov.shape == (len(peds), 12, 2, 2)
    np.testing.assert_array_equal(f.gaussians.mean, [[g["mean"] for g in p["gaussian"]] for p in peds])
    np.testing.assert_array_equal(f.gaussians.cov, [[g["cov"] for g in p["gaussian"]] for p in peds])
    np.testing.assert_array_equal(f.gaussians.semi_major, [[g["ellipse_90"]["semi_major"] for g in p["gaussian"]] for p in peds])
    # the raw answer is there for what the wrapper leaves out
    assert isinstance(f.raw, pc.pb.PredictResponse) and f.raw.stochastic == r["stochastic"]


def test_the_scene_keys_are_rest_s_and_keywords_win(client: pc.Client, http: str) -> None:
    scene = typical()  # carries "seed": 1 and "num_samples": 20
    status, r = rest(http, "/v1/predict", dict(scene, model="linear"))
    assert status == 200
    f = client.predict(scene, model="linear")
    assert f.seed == 1
    assert_same_as_rest(f, r)
    assert client.predict(scene, model="linear", seed=5, num_samples=3).samples.shape[1] == 3
    without = client.predict(scene, output={"samples": False}, model="linear")
    assert without.samples.shape == (12, 0, 12, 2)


def test_alternatives_are_the_forecasts_of_their_plans(client: pc.Client) -> None:
    """`alternatives` in the scene: alternative k is the forecast with path k as the vehicle's plan and the same
    seed; the model that reads plans says so, and its forecasts differ from path to path."""
    scene = typical()
    vehicle = next(a for a in scene["frames"][-1]["agents"] if a["type"] == "vehicle")
    paths = [[[vehicle["x"] + dx * k, vehicle["y"]] for k in range(1, 13)] for dx in (2.0, 0.0)]
    scene = dict(scene, alternatives={"vehicle": str(vehicle["id"]), "paths": paths})
    f = client.predict(scene, model="si-pvi-conv-vel-latent-plan", seed=5)
    assert f.uses_plans is True and len(f.alternatives) == 2
    for k, path in enumerate(paths):
        alone = client.predict(dict(scene, alternatives=None, plans=[{"id": str(vehicle["id"]), "path": path}]),
                               model="si-pvi-conv-vel-latent-plan", seed=5)
        assert np.array_equal(f.alternatives[k].samples, alone.samples) and f.alternatives[k].ids == alone.ids
    assert not np.array_equal(f.alternatives[0].samples, f.alternatives[1].samples)
    assert client.predict(scene, model="linear", seed=5).uses_plans is False


def test_bad_input_raises_the_server_s_code(client: pc.Client) -> None:
    scene = typical()
    scene["frames"][3]["agents"][2]["x"] = 1e6
    with pytest.raises(pc.PedcastError) as e:
        client.predict(scene)
    assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert e.value.reason == "coordinate_out_of_range"
    assert [v.field for v in e.value.violations] == ["frames[3].agents[2].x"]
    assert "coordinate_out_of_range" in str(e.value) and "frames[3].agents[2].x" in str(e.value)

    scene = typical()
    scene["frames"][0]["agents"][0]["type"] = "bicycle"
    with pytest.raises(pc.PedcastError) as e:
        client.predict(scene)
    assert (e.value.code, e.value.reason) == (grpc.StatusCode.INVALID_ARGUMENT, "unknown_agent_type")

    with pytest.raises(pc.PedcastError) as e:
        client.predict(typical(), model="no-such-model")
    assert e.value.code == grpc.StatusCode.NOT_FOUND
    assert e.value.reason == "unknown_model", e.value

    with pytest.raises(ValueError, match="unknown output option"):
        client.predict(typical(), output={"mode": 3})


def shifted(k: int) -> dict[str, Any]:
    """typical.json moved by k metres: each scene of a stream its own answer."""
    s = typical()
    for f in s["frames"]:
        for a in f["agents"]:
            a["x"] += k
    return s


def test_predict_stream_keeps_the_order_and_answers_errors_in_place(client: pc.Client) -> None:
    scenes = [shifted(k) for k in range(40)]
    got = list(client.predict_stream(scenes, model="linear", num_samples=4))
    assert len(got) == 40
    for k, f in enumerate(got):
        assert isinstance(f, pc.Forecast)
        assert f.seed == 1  # each scene's own "seed"
        np.testing.assert_allclose(f.mean, client.predict(scenes[k], model="linear", num_samples=4).mean)

    bad = copy.deepcopy(scenes[:6])
    for k in (1, 4):
        bad[k]["frames"][-1]["agents"][0]["y"] = float("nan")
    got = list(client.predict_stream(bad, model="linear", window=3, raise_errors=False))
    assert [type(g).__name__ for g in got] == ["Forecast", "PedcastError", "Forecast", "Forecast", "PedcastError", "Forecast"]
    assert got[1].reason == "non_finite_number" and got[1].request_id
    with pytest.raises(pc.PedcastError, match="non_finite_number"):
        list(client.predict_stream(bad, model="linear"))

    # without a seed anywhere, each request gets its own, drawn by the client and sent (so a resend is the same)
    plain = [{"frames": shifted(0)["frames"]} for _ in range(3)]
    seeds = [f.seed for f in client.predict_stream(plain, model="linear")]
    assert len(set(seeds)) == 3


def test_predict_stream_survives_a_replica_loss(replicas: Any) -> None:
    """SIGKILL the server mid-stream and start another on the same port 1 s later: every scene answered, in order,
    with the forecast an undisturbed stream gives (explicit seeds)."""
    addr = f"127.0.0.1:{free_port()}"
    first = replicas(addr)
    n = 80
    answered: list[pc.Forecast] = []

    def paced() -> Any:
        for k in range(n):
            time.sleep(0.03)
            yield dict(shifted(k % 10), seed=1000 + k)

    with pc.Client(addr, retry_for=30.0) as client:
        failure: list[BaseException] = []

        def run() -> None:
            try:
                for f in client.predict_stream(paced(), model="linear", num_samples=5, window=8):
                    answered.append(f)
            except BaseException as e:  # noqa: BLE001 - reported by the test below
                failure.append(e)

        worker = threading.Thread(target=run)
        worker.start()
        wait_until("the first answers", 60, lambda: len(answered) >= 10)
        first.kill()
        time.sleep(1.0)
        replicas(addr)
        worker.join(90)
        assert not worker.is_alive(), "the stream did not finish after the replica loss"
        assert not failure, failure
        assert len(answered) == n
        assert client.counts["reconnects"] >= 1 and client.counts["retries"] >= 1, client.counts
        assert client.counts["lost"] == 0
        for k, f in enumerate(answered):
            assert f.seed == 1000 + k
            again = client.predict(dict(shifted(k % 10), seed=1000 + k), model="linear", num_samples=5)
            raw = pc.pb.PredictResponse()
            raw.CopyFrom(f.raw)
            assert raw.request_id
            raw.request_id = ""  # the stream's own tag; the rest is the same bytes
            assert raw.SerializeToString() == again.raw.SerializeToString(), k
        print("replica loss:", client.counts)


def test_predict_retries_until_retry_for_then_raises_lost() -> None:
    addr = f"127.0.0.1:{free_port()}"  # nothing listens
    with pc.Client(addr, retry_for=0.5) as client:
        started = time.monotonic()
        with pytest.raises(pc.LostError):
            client.predict({"frames": walkers(1, 0.0, 2.8)})
        assert 0.4 < time.monotonic() - started < 5.0
