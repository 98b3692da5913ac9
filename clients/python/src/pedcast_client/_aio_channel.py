"""The asyncio connection of `pedcast_client.aio`: `Channel`'s dial options, TLS, metadata, reconnects, unary retry
loop and counts, on `grpc.aio`, with no thread and no lock, so that any number of calls of one client are in flight
at once on its one connection (HTTP/2 streams side by side).

The rules are those of `_channel` and `_transport` (docs/deploy.md, "Clients that survive a replica loss"): a call
that fails UNAVAILABLE, or on a broken transport (`retryable`), is sent again on a fresh channel after a backoff of
50 ms doubling to 1 s, until `retry_for` seconds from its first send (then LostError); every other code is the
server's answer, raised at once as PedcastError. Concurrent calls that fail together share one reconnect: a call
whose channel was already replaced by another call's reconnect sends again at once on the new one.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterable
from typing import Any

import grpc
import grpc.aio

from ._errors import LostError, PedcastError
from ._transport import BACKOFF_FIRST_S, BACKOFF_MAX_S, retryable
from .proto import predictor_pb2_grpc as rpc

OLD_CHANNEL_GRACE_S = 60.0
# What grpc.aio (not the server) says when a call's batch failed in grpc-core, as a write on a stream whose
# connection was just reset: a broken transport, beside _transport.TRANSPORT_HINTS.
AIO_TRANSPORT_HINTS = ("internal error from core",)


def retryable_aio(err: grpc.RpcError) -> bool:
    """`_transport.retryable`, and grpc.aio's own words for a broken transport."""
    if retryable(err):
        return True
    details = ((err.details() if hasattr(err, "details") else "") or "").lower()
    return err.code() == grpc.StatusCode.INTERNAL and any(h in details for h in AIO_TRANSPORT_HINTS)


class AsyncBackoff:
    """`_transport.Backoff` with asyncio sleeps: 50 ms, 100 ms, ... 1 s, 1 s, ..."""

    def __init__(self) -> None:
        self.next = BACKOFF_FIRST_S

    async def wait(self, give_up: float) -> bool:
        """Sleeps the next wait, cut short at give_up (time.monotonic()); False once give_up has passed."""
        left = give_up - time.monotonic()
        if left <= 0:
            return False
        await asyncio.sleep(min(self.next, left))
        self.next = min(self.next * 2, BACKOFF_MAX_S)
        return time.monotonic() < give_up


class AsyncChannel:
    """A `grpc.aio` channel to `target` that is replaced, not waited on, when it fails: `Channel` for coroutines.

    The same arguments and attributes as `Channel`: `stub` (the current channel's PredictorStub, changed at each
    reconnect), `metadata` (`authorization: Bearer <api_key>`), `counts` (retries, reconnects, lost, duplicates),
    `retry_for`, `timeout` (each unary attempt; None: none), `root_certificates` (PEM: TLS), `options` (grpc channel
    options, after the defaults). `generation` counts the channels dialed, so that a failed call can tell whether
    another call has reconnected meanwhile. Made inside a running event loop (grpc.aio binds the channel to it)."""

    def __init__(self, target: str, *, retry_for: float = 30.0, timeout: float | None = 60.0, api_key: str | None = None,
                 root_certificates: bytes | None = None, options: Iterable[tuple[str, Any]] = ()) -> None:
        self.target = target
        self.retry_for = retry_for
        self.timeout = timeout
        self.metadata: tuple[tuple[str, str], ...] = (("authorization", f"Bearer {api_key}"),) if api_key else ()
        self._root_certificates = root_certificates
        self._options = list(options)
        self.counts = {"retries": 0, "reconnects": 0, "lost": 0, "duplicates": 0}
        self.generation = 0
        self._grpc = self._dial()
        self.stub = rpc.PredictorStub(self._grpc)
        self._reconnecting: asyncio.Lock | None = None
        self._closing: dict[asyncio.Task[None], grpc.aio.Channel] = {}  # replaced channels, closing

    def _dial(self) -> grpc.aio.Channel:
        # As Channel._dial: keep-alive pings end a connection whose peer vanished; answers need ~5 MB.
        options = [("grpc.max_receive_message_length", 64 << 20), ("grpc.keepalive_time_ms", 10000),
                   ("grpc.keepalive_timeout_ms", 5000), *self._options]
        if self._root_certificates is not None:
            creds = grpc.ssl_channel_credentials(root_certificates=self._root_certificates)
            return grpc.aio.secure_channel(self.target, creds, options=options)
        return grpc.aio.insecure_channel(self.target, options=options)

    async def reconnect(self, backoff: AsyncBackoff, give_up: float, seen: int | None = None) -> bool:
        """A fresh channel, connected, after the backoff; tried until give_up (time.monotonic(); False: none came in
        time). `seen` is the generation the caller's failed call ran on: when another call has reconnected since,
        its channel is taken as is (True at once). One reconnect at a time; the calls that failed meanwhile wait
        for it."""
        if self._reconnecting is None:
            self._reconnecting = asyncio.Lock()
        async with self._reconnecting:
            if seen is not None and seen != self.generation:
                return True
            while await backoff.wait(give_up):
                channel = self._dial()
                try:
                    await asyncio.wait_for(channel.channel_ready(), timeout=max(0.05, min(1.0, give_up - time.monotonic())))
                except asyncio.TimeoutError:
                    await channel.close()
                    continue
                old, self._grpc, self.stub = self._grpc, channel, rpc.PredictorStub(channel)
                self.generation += 1
                self.counts["reconnects"] += 1
                # The old channel closes once the calls still on it have ended (within OLD_CHANNEL_GRACE_S): a call
                # that was going well there finishes; one on a dead connection fails and is sent again here.
                closing = asyncio.get_running_loop().create_task(old.close(grace=OLD_CHANNEL_GRACE_S))
                self._closing[closing] = old
                closing.add_done_callback(lambda t: self._closing.pop(t, None))
                return True
            return False

    async def unary(self, method: str, request: Any) -> Any:
        """A unary call, sent again on a fresh channel after each retryable failure, until answered or `retry_for`
        has passed since the first try (LostError); other failures raise PedcastError at once."""
        give_up = time.monotonic() + self.retry_for
        backoff = AsyncBackoff()
        while True:
            generation = self.generation
            try:
                return await getattr(self.stub, method)(request, timeout=self.timeout, metadata=self.metadata or None)
            except grpc.RpcError as e:
                # CANCELLED on a channel another call has replaced: that channel's close, not the server's answer.
                replaced = e.code() == grpc.StatusCode.CANCELLED and generation != self.generation
                if not (retryable_aio(e) or replaced):
                    raise PedcastError.from_rpc_error(e, request_id=getattr(request, "request_id", None) or None) from None
                if not await self.reconnect(backoff, give_up, seen=generation):
                    self.counts["lost"] += 1
                    raise LostError(f"{method} unanswered after retrying for {self.retry_for} s: {e.code()}: {e.details()}") from e
                self.counts["retries"] += 1

    async def close(self) -> None:
        """Closes the channel (and any replaced one still closing); calls still open on it fail."""
        await self._grpc.close()
        for closing, old in list(self._closing.items()):
            closing.cancel()
            await old.close()


class AsyncCall:
    """One streaming call (`PredictStream`, `Session`) on the channel's current stub, `_transport.Call` on the event
    loop: its reader task puts (generation, kind, payload) on `events`, kind "answer", "end" (the server closed the
    stream OK) or "error" (an RpcError). `channel_generation` is the channel it runs on (AsyncChannel.generation)."""

    def __init__(self, channel: AsyncChannel, method: str, generation: int, events: asyncio.Queue[tuple[int, str, Any]]) -> None:
        self.generation = generation
        self.channel_generation = channel.generation
        self._call = getattr(channel.stub, method)(metadata=channel.metadata or None)
        self._events = events
        self._reader = asyncio.get_running_loop().create_task(self._read())

    async def _read(self) -> None:
        try:
            while (resp := await self._call.read()) is not grpc.aio.EOF:
                self._events.put_nowait((self.generation, "answer", resp))
            self._events.put_nowait((self.generation, "end", None))
        except grpc.RpcError as e:
            self._events.put_nowait((self.generation, "error", e))

    async def send(self, msg: Any) -> None:
        try:
            await self._call.write(msg)
        except (grpc.RpcError, asyncio.InvalidStateError):
            pass  # the call has ended: its reader reports how

    async def end(self) -> None:
        """Half-close: the server answers what it has and ends the call."""
        try:
            await self._call.done_writing()
        except (grpc.RpcError, asyncio.InvalidStateError):
            pass

    def cancel(self) -> None:
        self._call.cancel()
        self._reader.cancel()

    async def finish(self, events: asyncio.Queue[tuple[int, str, Any]], grace_s: float = 5.0) -> None:
        """Half-closes the call, waits (up to `grace_s`) for the server to end it, its answers read from `events`
        and dropped, and cancels it."""
        await self.end()
        give_up = time.monotonic() + grace_s
        try:
            while (left := give_up - time.monotonic()) > 0:
                gen, kind, _ = await asyncio.wait_for(events.get(), timeout=left)
                if gen == self.generation and kind != "answer":
                    break
        except asyncio.TimeoutError:
            pass
        finally:
            self.cancel()
