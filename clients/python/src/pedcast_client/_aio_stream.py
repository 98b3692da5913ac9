"""PredictStream on `grpc.aio`: `ForecastStream`'s rules (_stream) as coroutines, for `AsyncClient.predict_stream`.

One logical stream that survives the loss of the server behind the address: when the stream breaks (UNAVAILABLE, a
transport failure, the stream ending with requests unanswered) a new one is opened on a fresh channel (the client's
`AsyncChannel`) and every unanswered request is sent again with its own request_id and explicit seed, so that its
answer is the same; an answer already had is counted as a duplicate and ignored. Each call is an `AsyncCall`,
whose reader task tags its answers with the call's generation.
"""

from __future__ import annotations

import asyncio
import itertools
import secrets
import time
from collections import OrderedDict, deque
from collections.abc import AsyncIterable, AsyncIterator, Iterable
from typing import Any

import grpc
import grpc.aio

from . import _convert as cv
from ._aio_channel import AsyncBackoff, AsyncCall, AsyncChannel, retryable_aio
from ._errors import LostError, PedcastError
from .proto import predictor_pb2 as pb

Scenes = Iterable[Any] | AsyncIterable[Any]


class AsyncForecastStream:
    """`ForecastStream` on an AsyncChannel: `send` scenes, `receive` their answers in send order (see there)."""

    _ids = itertools.count()

    def __init__(self, channel: AsyncChannel, *, model: str | None, num_samples: int | None, seed: int | None,
                 output: cv.OutputLike) -> None:
        self.channel = channel
        self._defaults: dict[str, Any] = {"model": model, "num_samples": num_samples, "seed": seed, "output": output}
        self._prefix = f"a{next(self._ids)}-{secrets.token_hex(3)}"
        self._n = 0
        self._events: asyncio.Queue[tuple[int, str, Any]] = asyncio.Queue()
        self._generation = 0
        self._call: AsyncCall | None = None
        self._outstanding: OrderedDict[str, tuple[pb.PredictRequest, float]] = OrderedDict()
        self._order: deque[str] = deque()
        self._ready: dict[str, cv.Forecast | PedcastError] = {}
        self._done: OrderedDict[str, None] = OrderedDict()

    @property
    def pending(self) -> int:
        return len(self._order)

    def _open(self) -> AsyncCall:
        self._generation += 1
        self._call = AsyncCall(self.channel, "PredictStream", self._generation, self._events)
        return self._call

    async def send(self, scene: Any) -> str:
        d = self._defaults
        req = cv.predict_request(scene, model=d["model"], num_samples=d["num_samples"], seed=d["seed"], output=d["output"])
        request_id = req.request_id or f"{self._prefix}-{self._n}"
        self._n += 1
        req.request_id = request_id
        if not req.HasField("seed"):
            req.seed = secrets.randbits(64)
        if request_id in self._outstanding:
            raise ValueError(f"request_id {request_id!r} is already waiting for its answer on this stream")
        self._outstanding[request_id] = (req, time.monotonic())
        self._order.append(request_id)
        await (self._call or self._open()).send(req)
        return request_id

    async def receive(self) -> tuple[str, cv.Forecast | PedcastError]:
        """The next answer in send order, as ForecastStream.receive (LostError, PedcastError, LookupError)."""
        backoff = AsyncBackoff()
        while True:
            if not self._order:
                raise LookupError("receive: no request is waiting for an answer")
            head = self._order[0]
            if head in self._ready:
                self._order.popleft()
                return head, self._ready.pop(head)
            if self._call is None:
                await self._reopen(backoff)
                continue
            due = min(sent for _, sent in self._outstanding.values()) + self.channel.retry_for
            try:
                gen, kind, payload = await asyncio.wait_for(self._events.get(), timeout=max(0.0, due - time.monotonic()))
            except asyncio.TimeoutError:
                self._expire()
                continue
            if gen != self._generation:
                continue
            if kind == "answer":
                rid = payload.request_id
                if rid in self._done:
                    self.channel.counts["duplicates"] += 1
                    continue
                if rid not in self._outstanding:
                    raise PedcastError(grpc.StatusCode.INTERNAL, f"an answer for {rid!r}, which this stream did not send")
                if payload.HasField("error") and payload.error.code == grpc.StatusCode.UNAVAILABLE.value[0]:
                    await self._reopen(backoff)
                    continue
                backoff = AsyncBackoff()
                del self._outstanding[rid]
                self._remember(rid)
                self._ready[rid] = (PedcastError.from_status(payload.error, request_id=rid) if payload.HasField("error")
                                    else cv.Forecast.from_pb(payload))
            elif kind == "end" or retryable_aio(payload) or self._replaced(payload):
                await self._reopen(backoff)
            else:
                self._give_up_call()
                raise PedcastError.from_rpc_error(payload)

    def _replaced(self, err: Any) -> bool:
        """CANCELLED on a channel another call has replaced: that channel's close, not the server's answer."""
        call = self._call
        return call is not None and err.code() == grpc.StatusCode.CANCELLED and call.channel_generation != self.channel.generation

    def _remember(self, rid: str) -> None:
        self._done[rid] = None
        while len(self._done) > 65536:
            self._done.popitem(last=False)

    def _expire(self) -> None:
        now = time.monotonic()
        lost = [rid for rid, (_, sent) in self._outstanding.items() if now - sent >= self.channel.retry_for]
        if not lost:
            return
        for rid in lost:
            del self._outstanding[rid]
            self._order.remove(rid)
            self._remember(rid)
        self.channel.counts["lost"] += len(lost)
        raise LostError(f"{len(lost)} request(s) unanswered {self.channel.retry_for} s after their first send: {', '.join(lost[:5])}", lost)

    def _give_up_call(self) -> None:
        if self._call is not None:
            self._call.cancel()
            self._call = None

    async def _reopen(self, backoff: AsyncBackoff) -> None:
        seen = self._call.channel_generation if self._call is not None else None
        self._give_up_call()
        self._generation += 1
        while self._outstanding:
            due = min(sent for _, sent in self._outstanding.values()) + self.channel.retry_for
            if not await self.channel.reconnect(backoff, due, seen=seen):
                self._expire()
                continue
            seen = None
            call = self._open()
            for req, _ in list(self._outstanding.values()):
                await call.send(req)
                self.channel.counts["retries"] += 1
            return

    async def close(self) -> None:
        """Half-closes the stream, waits (up to 5 s) for the server to end it, and cancels it."""
        call, self._call = self._call, None
        if call is None:
            return
        await call.finish(self._events)


async def predict_stream(channel: AsyncChannel, scenes: Scenes, *, model: str | None, num_samples: int | None,
                         seed: int | None, output: cv.OutputLike, window: int, raise_errors: bool) -> AsyncIterator[cv.Forecast | PedcastError]:
    """`Client.predict_stream` on an AsyncChannel; `scenes` an iterable or an async iterable."""
    stream = AsyncForecastStream(channel, model=model, num_samples=num_samples, seed=seed, output=output)
    if isinstance(scenes, AsyncIterable):
        it: AsyncIterator[Any] = aiter(scenes)
    else:
        it = _aiter(scenes)
    exhausted = False
    try:
        while True:
            while not exhausted and stream.pending < window:
                try:
                    await stream.send(await anext(it))
                except StopAsyncIteration:
                    exhausted = True
            if stream.pending == 0:
                return
            _, result = await stream.receive()
            if raise_errors and isinstance(result, PedcastError):
                raise result
            yield result
    finally:
        await stream.close()


async def _aiter(items: Iterable[Any]) -> AsyncIterator[Any]:
    for item in items:
        yield item
