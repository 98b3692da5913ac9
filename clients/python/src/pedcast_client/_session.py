"""The `Session` RPC on the synchronous client: `SessionCore`'s messages (_session_core, which says what a session
retains and how it resumes) over a thread-backed `Channel` call (_transport.Call), whose answers a caller waits for
with a deadline."""

from __future__ import annotations

import queue
import time
from collections.abc import Iterable, Mapping
from typing import Any

from . import _convert as cv
from ._channel import Channel
from ._session_core import SceneAnswer, SessionCore, SessionStats
from ._transport import Backoff, Call


class Session(SessionCore):
    """One simulation's session (Client.session). `tick` sends one SessionTick and returns the answers of the
    scenes that asked a forecast or ended; `send_tick` + `collect` are the same in two halves, so that a simulation
    can step its world while the server forecasts (pipelined ticks). `stats` asks the online scores. A context
    manager: leaving it half-closes the session (the server then ends it OK). The counts and `opened`, `seed`,
    `late` are SessionCore's.

    It runs on the client's `channel`, which a resume reconnects and whose counts it keeps; `client` is the Client
    that opened it, for the caller (nothing here uses it)."""

    def __init__(self, channel: Channel, *, model: str | None, num_samples: int | None, seed: int | None, seed_policy: str,
                 output: cv.OutputLike, online_scoring: bool | None, client: Any = None, compact: bool = True) -> None:
        super().__init__(model=model, num_samples=num_samples, seed=seed, seed_policy=seed_policy, output=output,
                         online_scoring=online_scoring, compact=compact)
        self.channel = channel
        self.client = client
        self._events: queue.Queue[tuple[int, str, Any]] = queue.Queue()
        self._generation = 0
        self._call: Call | None = None
        self._connect(resume=False)

    def _connect(self, *, resume: bool) -> None:
        """Opens a session (after a break: with the base seed, and the retained frames resent), retried on a fresh
        channel until `retry_for` has passed (LostError); returns once the server answered `opened`."""
        give_up = time.monotonic() + self.channel.retry_for
        backoff = Backoff()
        while True:
            self._generation += 1
            call = self.channel.open_call("Session", self._generation, self._events)
            for msg in self.open_messages(resume=resume):
                call.send(msg)
            err = self._await_opened(call, give_up)
            if err is None:
                self._call = call
                if resume:
                    self.resumes += 1
                return
            call.cancel()
            refused = self.refused(err)
            if refused is not None:
                raise refused from None
            if not self.channel.reconnect(backoff, give_up):
                lost = self.lost(self.channel.retry_for, err)
                self.channel.counts["lost"] += len(lost.lost)
                raise lost

    def _await_opened(self, call: Call, give_up: float) -> Any:
        """Waits for this call's `opened`; the failure otherwise (an RpcError, or a text)."""
        while True:
            try:
                gen, kind, payload = self._events.get(timeout=max(0.0, give_up - time.monotonic()))
            except queue.Empty:
                return "no answer to open"
            if gen != call.generation:
                continue
            if kind == "answer" and payload.WhichOneof("kind") == "opened":
                return self.on_opened(payload.opened)
            if kind == "error":
                return payload
            return f"the session answered {kind} before opened"

    def send_tick(self, frames_by_scene: Mapping[str, Any], forecast: bool | Iterable[str] = False,
                  plans: Mapping[str, Iterable[Any]] | None = None, end_scenes: Iterable[str] = (), *,
                  alternatives: Mapping[str, Any] | None = None) -> int:
        """Sends one SessionTick without waiting; returns its ticket for `collect`.

        `frames_by_scene` maps a scene id to a REST frame {"t", "agents": [...]} (or a list of them, or pb.Frame).
        `forecast` True asks a forecast of every scene of the tick, a set of ids of those scenes (an id without
        frames in this tick asks on the frames already held). `plans` are vehicles' plans per scene for its
        forecast (REST shape). `end_scenes` stops holding those scenes (each is answered `ended`)."""
        ticket, msg = self.tick_message(frames_by_scene, forecast, plans, end_scenes, live=self._call is not None,
                                       alternatives=alternatives)
        if self._call is not None:
            self._call.send(msg)
        # (no call: the last one broke and is resumed at the next collect, these frames with it)
        return ticket

    def collect(self, ticket: int, timeout: float | None = None) -> dict[str, SceneAnswer]:
        """The answers of the tick `ticket` (from send_tick), by scene id, once all are in: its forecasts
        (forecast, warming_up or error) and its ended scenes, plus errors of earlier updates that asked no forecast,
        which arrive in their order. Resumes the session after a break; raises LostError when it cannot within
        `retry_for`, PedcastError when the session ends with a code that is final, TimeoutError after `timeout`."""
        self.collecting(ticket)
        give_up = None if timeout is None else time.monotonic() + timeout
        try:
            self._pump(lambda: self.collected(ticket), give_up)
        finally:
            self._collecting = None
        return self.take_results(ticket)

    def tick(self, frames_by_scene: Mapping[str, Any], forecast: bool | Iterable[str] = False,
             plans: Mapping[str, Iterable[Any]] | None = None, end_scenes: Iterable[str] = (), *,
             alternatives: Mapping[str, Any] | None = None) -> dict[str, SceneAnswer]:
        """send_tick then collect: one tick, its answers."""
        return self.collect(self.send_tick(frames_by_scene, forecast, plans, end_scenes, alternatives=alternatives))

    def stats(self, timeout: float | None = None) -> SessionStats:
        """The session's online scores (a StatsRequest, answered in line with the answers before it: those are
        read and kept for their ticks' collect)."""
        msg = self.stats_message()
        if self._call is not None:
            self._call.send(msg)
        give_up = None if timeout is None else time.monotonic() + timeout
        self._pump(self.has_stats, give_up)
        return self.take_stats()

    def _pump(self, done: Any, give_up: float | None) -> None:
        """Reads answers (resuming after a break) until done()."""
        while not done():
            if self._call is None:
                self._connect(resume=True)
                continue
            try:
                left = None if give_up is None else max(0.0, give_up - time.monotonic())
                gen, kind, payload = self._events.get(timeout=left)
            except queue.Empty:
                raise TimeoutError("the session's answers did not come in time") from None
            if gen != self._call.generation:
                continue
            if kind == "answer":
                self.on_response(payload)
                continue
            # the call ended: OK without our half-close, or failed
            self._call.cancel()
            self._call = None
            refused = self.refused(payload) if kind == "error" else None
            if refused is not None:
                raise refused from None

    def close(self) -> None:
        """Half-closes the session: the server answers what it was sent, then ends it OK; the answers not
        collected are dropped."""
        if self._closed:
            return
        self._closed = True
        call, self._call = self._call, None
        if call is None:
            return
        call.end()
        give_up = time.monotonic() + 5.0
        while time.monotonic() < give_up:
            try:
                gen, kind, _ = self._events.get(timeout=max(0.0, give_up - time.monotonic()))
            except queue.Empty:
                break
            if gen == call.generation and kind != "answer":
                break
        call.cancel()

    def __enter__(self) -> Session:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
