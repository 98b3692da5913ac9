"""Client.session against the real server: warming-up answers, then forecasts equal to Predict of the same window
with seed_for(base, scene, t0); online scores (stats); a resume after the server's SIGKILL; scene errors."""

from __future__ import annotations

import math
import time
from typing import Any

import grpc
import pytest
from conftest import free_port, walkers, window

import pedcast_client as pc


def test_seed_for_is_the_server_s() -> None:
    # splitmix64 of the value src/predict/session.rs's unit test names for seed_for(0, "a", 0.0)
    assert pc.seed_for(0, "a", 0.0) == pc._seed._splitmix64(0xAF63DC4C8601EC8C)
    assert pc.seed_for(1, "a", 2.8) != pc.seed_for(1, "b", 2.8) != pc.seed_for(1, "a", 3.2)
    assert 0 <= pc.seed_for(2**64 - 1, "é", -1.5) < 2**64


def run_ticks(session: pc.Session, scenes: dict[str, list[dict[str, Any]]], every: int) -> list[pc.SceneAnswer]:
    """One frame per scene per tick, a forecast every `every`th tick; the answers, in order."""
    answers = []
    ticks = len(next(iter(scenes.values())))
    for k in range(ticks):
        got = session.tick({sid: fs[k] for sid, fs in scenes.items()}, forecast=(k % every == every - 1))
        answers += [got[sid] for sid in sorted(got)]
    return answers


def test_session_warms_up_then_answers_what_predict_answers(client: pc.Client) -> None:
    scenes = {"a": walkers(3, 1000.0, 1005.0), "b": walkers(2, 1000.0, 1005.0, seed=3)}
    with client.session(model="linear", num_samples=6, seed=11) as s:
        assert (s.model, s.seed) == ("linear", 11)
        answers = run_ticks(s, scenes, every=4)
    kinds = [a.kind for a in answers]
    assert "warming_up" in kinds and "forecast" in kinds
    first_forecast = kinds.index("forecast")
    assert set(kinds[:first_forecast]) == {"warming_up"} and set(kinds[first_forecast:]) == {"forecast"}, kinds
    for a in answers:
        if a.warming_up is not None:
            assert a.warming_up.history_s < a.warming_up.needed_s == pytest.approx(2.8)
            continue
        f = a.forecast
        assert f is not None and f.t0 == a.t
        assert f.seed == pc.seed_for(11, a.scene_id, a.t), "the session's seed is seed_for(base, scene, t0)"
        alone = client.predict({"frames": window(scenes[a.scene_id], a.t)}, model="linear", num_samples=6, seed=f.seed)
        assert f.raw.SerializeToString() == alone.raw.SerializeToString(), (a.scene_id, a.t)


def test_a_forecasts_alternatives_are_predict_s(client: pc.Client) -> None:
    """A tick's forecast with `alternatives` for the planner's own vehicle answers what Predict answers on the held
    frames with them, one forecast per path, from the model that reads plans."""
    frames = walkers(2, 0.0, 3.0)
    paths = [[[-10.0 + 1.5 * k, y] for k in range(1, 13)] for y in (0.5, 4.0)]
    model = "si-pvi-conv-vel-latent-plan"
    with client.session(model=model, num_samples=5, seed=2) as s:
        for f in frames[:-1]:
            s.tick({"w": f})
        got = s.tick({"w": frames[-1]}, forecast=True, alternatives={"w": {"vehicle": "ego", "paths": paths}})["w"]
    assert got.forecast is not None and len(got.forecast.alternatives) == 2 and got.forecast.uses_plans is True
    scene = {"frames": window(frames, got.t), "alternatives": {"vehicle": "ego", "paths": paths}}
    alone = client.predict(scene, model=model, num_samples=5, seed=got.forecast.seed)
    assert got.forecast.raw.SerializeToString() == alone.raw.SerializeToString()


def test_a_drawn_base_seed_is_echoed_and_fixed_policy_uses_it(client: pc.Client) -> None:
    frames = walkers(1, 0.0, 3.2)
    with client.session(model="linear", seed_policy="fixed") as s:
        base = s.seed
        answers = [s.tick({"x": f}, forecast=True)["x"] for f in frames]
    last = answers[-1].forecast
    assert last is not None and last.seed == base
    with pytest.raises(ValueError):
        client.session(seed_policy="sometimes")


def test_send_now_collect_later(client: pc.Client) -> None:
    frames = walkers(2, 0.0, 4.0)
    with client.session(model="linear", seed=5) as s:
        tickets = [s.send_tick({"p": f}, forecast=True) for f in frames]  # all sent before any answer is read
        got = [s.collect(t)["p"] for t in reversed(tickets)]
    assert [a.t for a in got] == [f["t"] for f in reversed(frames)]
    assert got[0].forecast is not None and got[-1].warming_up is not None


def test_scene_errors_and_ends(client: pc.Client) -> None:
    frames = walkers(1, 0.0, 3.0)
    with client.session(model="linear") as s:
        for f in frames[:-1]:
            s.tick({"ok": f, "other": f})
        bad = dict(frames[-1], agents=[dict(frames[-1]["agents"][0], x=1e6)])
        got = s.tick({"ok": frames[-1], "other": bad}, forecast=True, end_scenes=["gone"])
        assert got["ok"].forecast is not None
        err = got["other"].error
        assert err is not None and err.code == grpc.StatusCode.INVALID_ARGUMENT and err.reason == "coordinate_out_of_range"
        assert err.scene_id == "other" and err.violations[0].field.startswith("frames[0]")
        assert got["gone"].ended == "ended"
        # the scene goes on with the frames it held before the bad one
        got = s.tick({}, forecast={"other"}, end_scenes=["ok"])
        assert got["other"].forecast is not None and got["other"].t == frames[-2]["t"]
        assert got["ok"].ended == "ended"


def test_a_session_the_server_refuses_raises(client: pc.Client) -> None:
    with pytest.raises(pc.PedcastError) as e:
        client.session(model="no-such-model")
    assert e.value.code == grpc.StatusCode.NOT_FOUND


def test_stats_scores_the_forecasts_against_the_frames_that_followed(client: pc.Client) -> None:
    """~9 s at 10 Hz of pedestrians walking straight, a forecast every 0.4 s: those at t0 <= 4.2 s are scored."""
    scenes = {"w": walkers(3, 0.0, 9.0)}
    with client.session(model="linear", num_samples=5, seed=3) as s:
        answers = run_ticks(s, scenes, every=4)
        stats = s.stats()
    assert sum(a.kind == "forecast" for a in answers) >= 10
    scores = stats.models["linear"]
    assert scores.scored >= 1, stats
    assert math.isfinite(scores.min_ade) and scores.min_ade < 0.5, stats  # linear on straight lines: nearly exact
    assert math.isfinite(scores.min_fde) and 0 <= scores.miss_rate <= 1 and 0 <= scores.coverage_90 <= 1
    assert stats.pending >= 1 and stats.pending_bytes > 0, stats
    assert scores.conflicts is None, "no conflicts asked"
    # with conflicts asked, each against the vehicle driving by, as its later frames show it
    with client.session(model="linear", num_samples=5, seed=3, output={"conflicts": {}}) as s:
        run_ticks(s, scenes, every=4)
        conflicts = s.stats().models["linear"].conflicts
    assert conflicts is not None and conflicts.scored >= 1, conflicts
    assert 0 <= conflicts.brier <= 1 and 0 <= conflicts.observed_rate <= 1 and 0 <= conflicts.mean_predicted <= 1


def test_a_session_resumes_after_a_replica_loss(replicas: Any) -> None:
    """SIGKILL the server under a session and start another on the same port: the client opens a new session with
    the same base seed and resends the retained frames; every forecast is answered, as Predict answers it."""
    addr = f"127.0.0.1:{free_port()}"
    first = replicas(addr)
    scenes = {f"s{i}": walkers(2, 0.0, 8.0, seed=i) for i in range(3)}
    with pc.Client(addr, retry_for=30.0) as client:
        answers: list[pc.SceneAnswer] = []
        with client.session(model="linear", num_samples=4) as s:
            base = s.seed
            ticks = len(scenes["s0"])
            pending = []
            for k in range(ticks):
                pending.append(s.send_tick({sid: fs[k] for sid, fs in scenes.items()}, forecast=(k % 4 == 3)))
                if k == 45:
                    first.kill()
                    time.sleep(1.0)
                    replicas(addr)
                if len(pending) > 3:  # pipelined: a few ticks in flight
                    got = s.collect(pending.pop(0))
                    answers += got.values()
                time.sleep(0.01)
            for t in pending:
                answers += s.collect(t).values()
            assert s.resumes >= 1
            assert s.seed == base
            assert s.compact_frames > 0, "compact frames before and after the resume (whose resent frames are full)"
        forecasts = [a for a in answers if a.kind == "forecast"]
        assert all(a.kind in ("forecast", "warming_up") for a in answers), [a for a in answers if a.error]
        assert len(forecasts) == 3 * sum(1 for k in range(ticks) if k % 4 == 3 and scenes["s0"][k]["t"] >= 2.8 - 1e-9)
        for a in forecasts:
            assert a.forecast is not None and a.forecast.seed == pc.seed_for(base, a.scene_id, a.t)
            alone = client.predict({"frames": window(scenes[a.scene_id], a.t)}, model="linear", num_samples=4, seed=a.forecast.seed)
            assert a.forecast.raw.SerializeToString() == alone.raw.SerializeToString(), (a.scene_id, a.t)
