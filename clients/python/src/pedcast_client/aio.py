"""asyncio front of the same client: `AsyncClient` and `AsyncSession` await what `Client` and `Session` do.

    from pedcast_client.aio import AsyncClient
    async with AsyncClient("127.0.0.1:50051") as client:
        forecast = await client.predict(scene, model="linear", seed=7)
        async with client.session(model="linear") as session:
            ticket = await session.send_tick({"a": frame}, forecast=True)
            ...  # step the simulation while the server forecasts
            answers = await session.collect(ticket)

Each call runs the synchronous client in a worker thread (`asyncio.to_thread`), so the event loop never waits on
the network, and the retries, resends, session resumes and seeds are exactly the synchronous client's: it is the
one that runs them. A `Client` and a `Session` are meant for one thread at a time, so the calls on one AsyncClient
(and on one AsyncSession) take turns under a lock, and a `predict_stream` holds its client's turn until it ends.
Concurrency comes from pipelining, as with the synchronous client (`send_tick` now, `collect` later; a stream's
window), or from one AsyncClient per concurrent task.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable, Iterable, Mapping
from typing import Any, TypeVar

from ._client import Client
from ._convert import Forecast, ModelInfo, OutputLike
from ._errors import PedcastError
from ._session import SceneAnswer, Session, SessionStats

T = TypeVar("T")
_DONE = object()


class _Turns:
    """One synchronous object's calls, one at a time, each in a worker thread."""

    def __init__(self) -> None:
        self._lock = asyncio.Lock()

    async def run(self, call: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        async with self._lock:
            return await asyncio.to_thread(call, *args, **kwargs)


class AsyncClient:
    """`Client`'s calls as coroutines; the same arguments (target, retry_for, timeout, api_key, ...)."""

    def __init__(self, target: str, **options: Any) -> None:
        self.sync = Client(target, **options)
        self._turns = _Turns()

    async def models(self) -> list[ModelInfo]:
        return await self._turns.run(self.sync.models)

    async def default_model(self) -> str:
        return await self._turns.run(lambda: self.sync.default_model)

    async def default_joint_model(self) -> str:
        return await self._turns.run(lambda: self.sync.default_joint_model)

    async def predict(self, scene: Any, **options: Any) -> Forecast:
        """`Client.predict`: one scene's forecast (the same keyword arguments)."""
        return await self._turns.run(self.sync.predict, scene, **options)

    async def predict_stream(self, scenes: Iterable[Any], **options: Any) -> AsyncIterator[Forecast | PedcastError]:
        """`Client.predict_stream`: the forecasts of `scenes` (an iterable, read in the worker thread), in their
        order, over one PredictStream; the client's turn is held until the stream ends."""
        async with self._turns._lock:
            forecasts = self.sync.predict_stream(scenes, **options)
            try:
                while (item := await asyncio.to_thread(next, forecasts, _DONE)) is not _DONE:
                    yield item  # type: ignore[misc]
            finally:
                await asyncio.to_thread(forecasts.close)

    def session(self, *, model: str | None = None, num_samples: int | None = None, seed: int | None = None,
                seed_policy: str = "per_forecast", output: OutputLike = None, online_scoring: bool | None = None) -> AsyncSession:
        """A Session, opened when entered (`async with`) or at `open()`."""
        options = dict(model=model, num_samples=num_samples, seed=seed, seed_policy=seed_policy, output=output, online_scoring=online_scoring)
        return AsyncSession(self, options)

    async def close(self) -> None:
        await self._turns.run(self.sync.close)

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()


class AsyncSession:
    """`Session`'s calls as coroutines. `sync` is the Session itself once open (its `opened`, `seed`, `resumes`,
    `late`)."""

    def __init__(self, client: AsyncClient, options: dict[str, Any]) -> None:
        self._client = client
        self._options = options
        self._turns = _Turns()
        self.sync: Session | None = None

    async def open(self) -> AsyncSession:
        # Opening uses the client's channel: it takes the client's turn.
        self.sync = await self._client._turns.run(self._client.sync.session, **self._options)
        return self

    def _open(self) -> Session:
        if self.sync is None:
            raise RuntimeError("the session is not open: `async with client.session(...)` or `await session.open()`")
        return self.sync

    async def send_tick(self, frames_by_scene: Mapping[str, Any], forecast: bool | Iterable[str] = False,
                        plans: Mapping[str, Iterable[Any]] | None = None, end_scenes: Iterable[str] = ()) -> int:
        """`Session.send_tick`: sends one tick; its ticket for `collect`."""
        return await self._turns.run(self._open().send_tick, frames_by_scene, forecast, plans, end_scenes)

    async def collect(self, ticket: int, timeout: float | None = None) -> dict[str, SceneAnswer]:
        """`Session.collect`: the answers of the tick `ticket`, once all are in."""
        return await self._turns.run(self._open().collect, ticket, timeout)

    async def tick(self, frames_by_scene: Mapping[str, Any], forecast: bool | Iterable[str] = False,
                   plans: Mapping[str, Iterable[Any]] | None = None, end_scenes: Iterable[str] = ()) -> dict[str, SceneAnswer]:
        return await self._turns.run(self._open().tick, frames_by_scene, forecast, plans, end_scenes)

    async def stats(self, timeout: float | None = None) -> SessionStats:
        """`Session.stats`: the session's online scores."""
        return await self._turns.run(self._open().stats, timeout)

    async def close(self) -> None:
        if self.sync is not None:
            await self._turns.run(self.sync.close)

    async def __aenter__(self) -> AsyncSession:
        return await self.open()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()
