"""The `Session` RPC on `grpc.aio`: `SessionCore`'s messages (_session_core, which says what a session retains and
how it resumes) over an `AsyncCall` on the client's `AsyncChannel`, with no thread and no lock. Its sessions, and the
client's other calls, are in flight side by side on the one connection; within a session, ticks pipeline
(`send_tick` now, `collect` later), and the calls of one session are meant for one task at a time."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterable, Mapping
from typing import Any

from . import _convert as cv
from ._aio_channel import AsyncBackoff, AsyncCall, AsyncChannel
from ._session_core import SceneAnswer, SessionCore, SessionStats


class AsyncSession(SessionCore):
    """`Session` as coroutines (AsyncClient.session), opened when entered (`async with`) or at `open()`; the same
    calls, counts and resumes. A call cancelled mid-way (`asyncio.wait_for`) leaves the session as a timeout does:
    what arrived is kept for its tick."""

    def __init__(self, channel: AsyncChannel, *, model: str | None, num_samples: int | None, seed: int | None,
                 seed_policy: str, output: cv.OutputLike, online_scoring: bool | None, compact: bool = True) -> None:
        super().__init__(model=model, num_samples=num_samples, seed=seed, seed_policy=seed_policy, output=output,
                         online_scoring=online_scoring, compact=compact)
        self.channel = channel
        self._events: asyncio.Queue[tuple[int, str, Any]] = asyncio.Queue()
        self._generation = 0
        self._call: AsyncCall | None = None

    def _live(self) -> AsyncCall | None:
        if self.opened is None and not self._closed:
            raise RuntimeError("the session is not open: `async with client.session(...)` or `await session.open()`")
        return self._call

    async def open(self) -> AsyncSession:
        if self.opened is None:
            await self._connect(resume=False)
        return self

    async def _connect(self, *, resume: bool) -> None:
        """`Session._connect` on the loop: a session (after a break: the base seed, the retained frames resent),
        retried on a fresh channel until `retry_for` has passed (LostError)."""
        give_up = time.monotonic() + self.channel.retry_for
        backoff = AsyncBackoff()
        while True:
            self._generation += 1
            call = AsyncCall(self.channel, "Session", self._generation, self._events)
            for msg in self.open_messages(resume=resume):
                await call.send(msg)
            err = await self._await_opened(call, give_up)
            if err is None:
                self._call = call
                if resume:
                    self.resumes += 1
                return
            call.cancel()
            refused = self.refused(err)
            if refused is not None:
                raise refused from None
            if not await self.channel.reconnect(backoff, give_up, seen=call.channel_generation):
                lost = self.lost(self.channel.retry_for, err)
                self.channel.counts["lost"] += len(lost.lost)
                raise lost

    async def _await_opened(self, call: AsyncCall, give_up: float) -> Any:
        while True:
            try:
                gen, kind, payload = await asyncio.wait_for(self._events.get(), timeout=max(0.0, give_up - time.monotonic()))
            except asyncio.TimeoutError:
                return "no answer to open"
            if gen != call.generation:
                continue
            if kind == "answer" and payload.WhichOneof("kind") == "opened":
                return self.on_opened(payload.opened)
            if kind == "error":
                return payload
            return f"the session answered {kind} before opened"

    async def send_tick(self, frames_by_scene: Mapping[str, Any], forecast: bool | Iterable[str] = False,
                        plans: Mapping[str, Iterable[Any]] | None = None, end_scenes: Iterable[str] = (), *,
                        alternatives: Mapping[str, Any] | None = None) -> int:
        """`Session.send_tick`: sends one tick without waiting for its answers; its ticket for `collect`."""
        call = self._live()
        ticket, msg = self.tick_message(frames_by_scene, forecast, plans, end_scenes, live=call is not None, alternatives=alternatives)
        if call is not None:
            await call.send(msg)
        return ticket

    async def collect(self, ticket: int, timeout: float | None = None) -> dict[str, SceneAnswer]:
        """`Session.collect`: the answers of the tick `ticket`, once all are in."""
        self._live()
        self.collecting(ticket)
        give_up = None if timeout is None else time.monotonic() + timeout
        try:
            await self._pump(lambda: self.collected(ticket), give_up)
        finally:
            self._collecting = None
        return self.take_results(ticket)

    async def tick(self, frames_by_scene: Mapping[str, Any], forecast: bool | Iterable[str] = False,
                   plans: Mapping[str, Iterable[Any]] | None = None, end_scenes: Iterable[str] = (), *,
                   alternatives: Mapping[str, Any] | None = None) -> dict[str, SceneAnswer]:
        return await self.collect(await self.send_tick(frames_by_scene, forecast, plans, end_scenes, alternatives=alternatives))

    async def stats(self, timeout: float | None = None) -> SessionStats:
        """`Session.stats`: the session's online scores."""
        call = self._live()
        msg = self.stats_message()
        if call is not None:
            await call.send(msg)
        give_up = None if timeout is None else time.monotonic() + timeout
        await self._pump(self.has_stats, give_up)
        return self.take_stats()

    async def _pump(self, done: Any, give_up: float | None) -> None:
        while not done():
            if self._call is None:
                await self._connect(resume=True)
                continue
            try:
                left = None if give_up is None else max(0.0, give_up - time.monotonic())
                gen, kind, payload = await asyncio.wait_for(self._events.get(), timeout=left)
            except asyncio.TimeoutError:
                raise TimeoutError("the session's answers did not come in time") from None
            if gen != self._call.generation:
                continue
            if kind == "answer":
                self.on_response(payload)
                continue
            call, self._call = self._call, None
            call.cancel()
            refused = self.refused(payload) if kind == "error" else None
            if refused is not None:
                raise refused from None

    async def close(self) -> None:
        """Half-closes the session, waits (up to 5 s) for the server to end it, and cancels it."""
        if self._closed:
            return
        self._closed = True
        call, self._call = self._call, None
        if call is None:
            return
        await call.finish(self._events)

    async def __aenter__(self) -> AsyncSession:
        return await self.open()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()
