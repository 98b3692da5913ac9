"""asyncio client on `grpc.aio`: `AsyncClient` and `AsyncSession` await what `Client` and `Session` do.

    from pedcast_client.aio import AsyncClient
    async with AsyncClient("127.0.0.1:50051") as client:
        forecasts = await asyncio.gather(*(client.predict(s, model="linear", seed=7) for s in scenes))
        async with client.session(model="linear") as session:
            ticket = await session.send_tick({"a": frame}, forecast=True)
            ...  # step the simulation while the server forecasts
            answers = await session.collect(ticket)

`predict`, `models`, `default_model`, `default_joint_model` and `predict_stream` are native: they run on the
event loop over one `grpc.aio` connection (pedcast_client._aio_channel, `AsyncChannel`: the dial options, TLS,
api key and counts of the synchronous `Channel`, and its retry policy, with asyncio sleeps), with no thread and no
lock, so the calls of one AsyncClient overlap: tasks that `gather` N predicts have N requests in flight at once,
as N clients would. A unary call is sent again on a fresh channel after UNAVAILABLE or a broken transport until
`retry_for` s from its first send (LostError); a `predict_stream` is the synchronous one's logical stream
(replaced after a break, the unanswered requests sent again, duplicates ignored), reading `scenes`, an iterable or
an async iterable, on the loop.

`AsyncSession` is still the synchronous `Session` (its compact frames, resumes and seeds) run in a worker thread
(`asyncio.to_thread`) on a synchronous `Client` of the same target and options (`AsyncClient.sync`, dialed when
first used): a Session is meant for one thread at a time, so the calls on one AsyncSession take turns under its
lock, and sessions open one at a time; the sessions of one client, and its native calls, run side by side.
Concurrency within a session comes from pipelining (`send_tick` now, `collect` later).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterable, AsyncIterator, Callable, Iterable, Mapping
from typing import Any, TypeVar

from . import _convert as cv
from ._aio_channel import AsyncChannel
from ._aio_stream import predict_stream
from ._client import Client
from ._convert import Forecast, ModelInfo, OutputLike
from ._errors import PedcastError
from ._session import SceneAnswer, Session, SessionStats
from .proto import predictor_pb2 as pb

T = TypeVar("T")


class _Turns:
    """One synchronous object's calls, one at a time, each in a worker thread."""

    def __init__(self) -> None:
        self._lock = asyncio.Lock()

    async def run(self, call: Callable[..., T], *args: Any, **kwargs: Any) -> T:
        async with self._lock:
            return await asyncio.to_thread(call, *args, **kwargs)


class AsyncClient:
    """`Client`'s calls as coroutines; the same arguments (target, retry_for, timeout, api_key, root_certificates,
    options). `channel` is its AsyncChannel (made in the running loop when first used), `counts` what surviving
    failures cost, its native calls' and its sessions' together."""

    def __init__(self, target: str, **options: Any) -> None:
        self.target = target
        self._options = options
        self._channel: AsyncChannel | None = None
        self._sync: Client | None = None
        self._sync_turns = _Turns()
        self._default_model: str | None = None
        self._default_joint_model: str | None = None
        try:
            asyncio.get_running_loop()
        except RuntimeError:
            return  # made outside a loop: dialed in the loop of the first call
        self._channel = AsyncChannel(target, **options)

    @property
    def channel(self) -> AsyncChannel:
        if self._channel is None:
            self._channel = AsyncChannel(self.target, **self._options)
        return self._channel

    @property
    def sync(self) -> Client:
        """The synchronous Client the sessions run on (dialed when first used; its own connection)."""
        if self._sync is None:
            self._sync = Client(self.target, **self._options)
        return self._sync

    @property
    def counts(self) -> dict[str, int]:
        mine = self.channel.counts
        theirs = self._sync.counts if self._sync is not None else {}
        return {k: v + theirs.get(k, 0) for k, v in mine.items()}

    async def models(self) -> list[ModelInfo]:
        """`Client.models`: the loaded models, sorted by name; refreshes the default models."""
        resp = await self.channel.unary("ListModels", pb.ListModelsRequest())
        self._default_model, self._default_joint_model = resp.default_model, resp.default_joint_model
        return [cv.ModelInfo.from_pb(m) for m in resp.models]

    async def default_model(self) -> str:
        if self._default_model is None:
            await self.models()
        return self._default_model or ""

    async def default_joint_model(self) -> str:
        if self._default_joint_model is None:
            await self.models()
        return self._default_joint_model or ""

    async def predict(self, scene: Any, *, model: str | None = None, num_samples: int | None = None, seed: int | None = None,
                      output: OutputLike = None, request_id: str = "") -> Forecast:
        """`Client.predict`: one scene's forecast (the same arguments); calls in flight at once overlap."""
        req = cv.predict_request(scene, request_id=request_id, model=model, num_samples=num_samples, seed=seed, output=output)
        return cv.Forecast.from_pb(await self.channel.unary("Predict", req))

    async def predict_stream(self, scenes: Iterable[Any] | AsyncIterable[Any], *, model: str | None = None,
                             num_samples: int | None = None, seed: int | None = None, output: OutputLike = None,
                             window: int = 64, raise_errors: bool = True) -> AsyncIterator[Forecast | PedcastError]:
        """`Client.predict_stream`: the forecasts of `scenes` (an iterable or an async iterable, read on the loop),
        in their order, over one PredictStream on the client's connection, beside its other calls."""
        async for item in predict_stream(self.channel, scenes, model=model, num_samples=num_samples, seed=seed,
                                         output=output, window=window, raise_errors=raise_errors):
            yield item

    def session(self, *, model: str | None = None, num_samples: int | None = None, seed: int | None = None,
                seed_policy: str = "per_forecast", output: OutputLike = None, online_scoring: bool | None = None) -> AsyncSession:
        """A Session, opened when entered (`async with`) or at `open()`."""
        options = dict(model=model, num_samples=num_samples, seed=seed, seed_policy=seed_policy, output=output, online_scoring=online_scoring)
        return AsyncSession(self, options)

    async def close(self) -> None:
        if self._channel is not None:
            await self._channel.close()
        if self._sync is not None:
            await self._sync_turns.run(self._sync.close)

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
        # Opening uses the synchronous client's channel: sessions open one at a time.
        client = self._client
        self.sync = await client._sync_turns.run(lambda: client.sync.session(**self._options))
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
