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

`AsyncSession` (pedcast_client._aio_session) is native too: the synchronous Session's state and messages
(`SessionCore`: retained frames, compact frames and rosters, resumes with the base seed) on an `AsyncCall` of the
same connection, so a client's sessions and its other calls run side by side. Within a session, concurrency comes
from pipelining (`send_tick` now, `collect` later); one session's calls are for one task at a time.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterable, AsyncIterator, Iterable
from typing import Any

from . import _convert as cv
from ._aio_channel import AsyncChannel
from ._aio_session import AsyncSession
from ._aio_stream import predict_stream
from ._convert import Forecast, ModelInfo, OutputLike
from ._errors import PedcastError
from .proto import predictor_pb2 as pb


class AsyncClient:
    """`Client`'s calls as coroutines; the same arguments (target, retry_for, timeout, api_key, root_certificates,
    options). `channel` is its AsyncChannel (made in the running loop when first used), `counts` what surviving
    failures cost, its calls' and its sessions' together."""

    def __init__(self, target: str, **options: Any) -> None:
        self.target = target
        self._options = options
        self._channel: AsyncChannel | None = None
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
    def counts(self) -> dict[str, int]:
        return self.channel.counts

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
                seed_policy: str = "per_forecast", output: OutputLike = None, online_scoring: bool | None = None,
                compact: bool = True) -> AsyncSession:
        """`Client.session` as an AsyncSession, opened when entered (`async with`) or at `await session.open()`."""
        return AsyncSession(self.channel, model=model, num_samples=num_samples, seed=seed, seed_policy=seed_policy,
                            output=output, online_scoring=online_scoring, compact=compact)

    async def close(self) -> None:
        if self._channel is not None:
            await self._channel.close()

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()
