"""pedcast_client.aio against the real server: the coroutines answer what the synchronous client answers, the event
loop goes on while a call waits, a stream keeps its order, and a pipelined session gets its forecasts and scores."""

from __future__ import annotations

import asyncio
import json
import math
import os
from typing import Any

import pytest
from conftest import ROOT, typical, walkers

import pedcast_client as pc
from pedcast_client.aio import AsyncClient


def test_predict_and_models_are_the_sync_clients(target: str, client: pc.Client) -> None:
    async def main() -> tuple[Any, list[str], str]:
        async with AsyncClient(target) as c:
            forecast = await c.predict(typical(), model="linear", seed=7)
            return forecast, [m.name for m in await c.models()], await c.default_model()

    forecast, names, default = asyncio.run(main())
    alone = client.predict(typical(), model="linear", seed=7)
    assert forecast.raw.SerializeToString() == alone.raw.SerializeToString()
    assert names == [m.name for m in client.models()] and default == client.default_model


def test_the_loop_runs_while_a_call_waits_and_calls_take_turns(target: str) -> None:
    """Two predicts of the crowded scene (150 pedestrians) gathered on one client, and a ticker beside them that
    sleeps 1 ms a tick: it ticks while they wait (a call that blocked the loop would leave it a tick or two)."""

    with open(os.path.join(ROOT, "examples/crowded.json")) as f:
        crowded = json.load(f)

    async def main() -> tuple[list[Any], int]:
        ticks = 0
        done = asyncio.Event()

        async def ticker() -> None:
            nonlocal ticks
            while not done.is_set():
                ticks += 1
                await asyncio.sleep(0.001)

        async with AsyncClient(target) as c:
            beside = asyncio.create_task(ticker())
            forecasts = await asyncio.gather(*(c.predict(crowded, model="si-pvi-conv", seed=s) for s in (1, 2)))
            done.set()
            await beside
        return forecasts, ticks

    forecasts, ticks = asyncio.run(main())
    assert [f.seed for f in forecasts] == [1, 2] and forecasts[0].samples.shape == forecasts[1].samples.shape
    assert forecasts[0].samples.shape[0] > 100, "the crowd's pedestrians are forecast"
    assert ticks >= 5, f"{ticks} ticks: the event loop was blocked while the calls waited"


def test_a_stream_keeps_its_order_and_answers_errors_in_place(target: str) -> None:
    scenes: list[Any] = [{**typical(), "seed": s} for s in range(6)]
    scenes[3]["frames"][-1]["agents"][0]["type"] = "bicycle"  # refused in its place

    async def main() -> list[Any]:
        async with AsyncClient(target) as c:
            return [r async for r in c.predict_stream(scenes, model="linear", raise_errors=False)]

    results = asyncio.run(main())
    assert len(results) == 6 and isinstance(results[3], pc.PedcastError) and results[3].reason == "unknown_agent_type"
    assert [r.seed for i, r in enumerate(results) if i != 3] == [0, 1, 2, 4, 5]


def test_a_pipelined_session_gets_its_forecasts_and_scores(target: str) -> None:
    """~9 s of walkers at 10 Hz, a forecast every 0.4 s, each tick collected one tick later."""
    frames = walkers(2, 0.0, 9.0)

    async def main() -> tuple[list[pc.SceneAnswer], pc.SessionStats, int]:
        async with AsyncClient(target) as c, c.session(model="linear", seed=5) as s:
            answers: list[pc.SceneAnswer] = []
            waiting: int | None = None
            for k, frame in enumerate(frames):
                ticket = await s.send_tick({"w": frame}, forecast=(k % 4 == 3))
                if waiting is not None:
                    answers += list((await s.collect(waiting)).values())
                waiting = ticket
            answers += list((await s.collect(waiting)).values())
            assert s.sync is not None
            return answers, await s.stats(), s.sync.seed

    answers, stats, seed = asyncio.run(main())
    forecasts = [a for a in answers if a.forecast is not None]
    assert len(forecasts) >= 15 and all(a.forecast.seed == pc.seed_for(seed, "w", a.t) for a in forecasts)
    scores = stats.models["linear"]
    assert scores.scored >= 1 and math.isfinite(scores.min_ade) and scores.min_ade < 0.5, stats


def test_a_closed_session_refuses_ticks(target: str) -> None:
    async def main() -> None:
        async with AsyncClient(target) as c:
            s = c.session(model="linear")
            with pytest.raises(RuntimeError, match="not open"):
                await s.send_tick({"a": walkers(1, 0.0, 0.0)[0]})

    asyncio.run(main())
