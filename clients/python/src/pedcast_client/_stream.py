"""PredictStream as one logical stream that survives the loss of the server behind the client's address: a broken
stream is replaced on a fresh channel (the client's `Channel`) and what had no answer is sent again."""

from __future__ import annotations

import itertools
import queue
import secrets
import time
from collections import OrderedDict, deque
from collections.abc import Mapping
from typing import Any

import grpc

from . import _convert as cv
from ._channel import Channel
from ._errors import LostError, PedcastError
from ._transport import Backoff, Call, retryable
from .proto import predictor_pb2 as pb

Scene = Mapping[str, Any]


class ForecastStream:
    """One logical PredictStream: `send` scenes, `receive` their answers in send order. When the stream breaks
    (UNAVAILABLE, a transport failure, the stream ending with requests unanswered) a new one is opened on a fresh
    channel and every unanswered request is sent again, with its own request_id and explicit seed: the answer is
    the same, and an answer already had is counted as a duplicate and ignored.

    Opened by `Client.stream` on the client's `channel`, which it reconnects and whose counts it keeps; `client`
    is the Client that opened it, for the caller (nothing here uses it)."""

    _ids = itertools.count()

    def __init__(self, channel: Channel, *, model: str | None, num_samples: int | None, seed: int | None, output: cv.OutputLike,
                 client: Any = None) -> None:
        self.channel = channel
        self.client = client
        self._defaults: dict[str, Any] = {"model": model, "num_samples": num_samples, "seed": seed, "output": output}
        self._prefix = f"s{next(self._ids)}-{secrets.token_hex(3)}"
        self._n = 0
        self._events: queue.Queue[tuple[int, str, Any]] = queue.Queue()
        self._generation = 0
        self._call: Call | None = None
        # request_id -> (request, first sent): not answered yet, in send order
        self._outstanding: OrderedDict[str, tuple[pb.PredictRequest, float]] = OrderedDict()
        self._order: deque[str] = deque()  # request ids in send order, until received
        self._ready: dict[str, cv.Forecast | PedcastError] = {}
        # ids answered (or given up) lately: another answer for one of them is a duplicate
        self._done: OrderedDict[str, None] = OrderedDict()

    @property
    def pending(self) -> int:
        """Requests sent whose answer `receive` has not returned yet."""
        return len(self._order)

    def _open(self) -> Call:
        self._generation += 1
        self._call = self.channel.open_call("PredictStream", self._generation, self._events)
        return self._call

    def send(self, scene: Scene | pb.PredictRequest, *, request_id: str | None = None, model: str | None = None,
             num_samples: int | None = None, seed: int | None = None, output: cv.OutputLike = None) -> str:
        """Sends one scene (a REST body, or a PredictRequest); returns its request_id (given, or made here: unique
        in this stream). A seed is always sent: the given one, the scene's, the stream's, or one drawn here."""
        d = self._defaults
        req = cv.predict_request(scene, model=model if model is not None else d["model"],
                                 num_samples=num_samples if num_samples is not None else d["num_samples"],
                                 seed=seed if seed is not None else d["seed"], output=output if output is not None else d["output"])
        if request_id is None:
            request_id = req.request_id or f"{self._prefix}-{self._n}"
        self._n += 1
        req.request_id = request_id
        if not req.HasField("seed"):
            req.seed = secrets.randbits(64)
        if request_id in self._outstanding:
            raise ValueError(f"request_id {request_id!r} is already waiting for its answer on this stream")
        self._outstanding[request_id] = (req, time.monotonic())
        self._order.append(request_id)
        (self._call or self._open()).send(req)
        return request_id

    def receive(self, timeout: float | None = None) -> tuple[str, cv.Forecast | PedcastError]:
        """The next answer in send order: (request_id, Forecast), or (request_id, PedcastError) for a request the
        server refused. Raises LostError for requests unanswered `retry_for` s after their first send (they are
        dropped; the stream goes on with the others), PedcastError when the stream fails with a final code,
        TimeoutError after `timeout` s without the answer, LookupError when nothing is pending."""
        give_up = None if timeout is None else time.monotonic() + timeout
        backoff = Backoff()
        while True:
            if not self._order:
                raise LookupError("receive: no request is waiting for an answer")
            head = self._order[0]
            if head in self._ready:
                self._order.popleft()
                return head, self._ready.pop(head)
            if self._call is None:
                self._reopen(backoff)  # a reopen cut short by lost requests: the others still need sending
                continue
            now = time.monotonic()
            due = min(sent for _, sent in self._outstanding.values()) + self.channel.retry_for
            wait = due - now if give_up is None else min(due, give_up) - now
            try:
                gen, kind, payload = self._events.get(timeout=max(0.0, wait))
            except queue.Empty:
                if give_up is not None and time.monotonic() >= give_up and time.monotonic() < due:
                    raise TimeoutError(f"no answer for {head} within {timeout} s") from None
                self._expire()
                continue
            if gen != self._generation:
                continue  # a stream given up on
            if kind == "answer":
                rid = payload.request_id
                if rid in self._done:
                    self.channel.counts["duplicates"] += 1
                    continue
                if rid not in self._outstanding:
                    raise PedcastError(grpc.StatusCode.INTERNAL, f"an answer for {rid!r}, which this stream did not send")
                if payload.HasField("error") and payload.error.code == grpc.StatusCode.UNAVAILABLE.value[0]:
                    self._reopen(backoff)
                    continue
                backoff = Backoff()  # an answer: the next failure starts the backoff over
                del self._outstanding[rid]
                self._remember(rid)
                if payload.HasField("error"):
                    self._ready[rid] = PedcastError.from_status(payload.error, request_id=rid)
                else:
                    self._ready[rid] = cv.Forecast.from_pb(payload)
            elif kind == "end" or retryable(payload):
                self._reopen(backoff)
            else:
                self._give_up_call()
                raise PedcastError.from_rpc_error(payload)

    def _remember(self, rid: str) -> None:
        self._done[rid] = None
        while len(self._done) > 65536:
            self._done.popitem(last=False)

    def _expire(self) -> None:
        """Drops the requests first sent `retry_for` s ago or more, and raises LostError naming them."""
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

    def _reopen(self, backoff: Backoff) -> None:
        """After a broken stream: a fresh channel and stream, with the unanswered requests sent again in order."""
        self._give_up_call()
        self._generation += 1  # events of the old call are ignored from now on
        while self._outstanding:
            due = min(sent for _, sent in self._outstanding.values()) + self.channel.retry_for
            if not self.channel.reconnect(backoff, due):
                self._expire()
                continue
            call = self._open()
            for req, _ in self._outstanding.values():
                call.send(req)
                self.channel.counts["retries"] += 1
            return

    def close(self) -> int:
        """Half-closes the stream and reads what the server still sends (nothing, once every answer was
        received); returns how many answers came after the last receive."""
        call, self._call = self._call, None
        if call is None:
            return 0
        call.end()
        extra, give_up = 0, time.monotonic() + 5.0
        while time.monotonic() < give_up:
            try:
                gen, kind, _ = self._events.get(timeout=max(0.0, give_up - time.monotonic()))
            except queue.Empty:
                break
            if gen != call.generation:
                continue
            if kind != "answer":
                break
            extra += 1
        call.cancel()
        return extra

    def __enter__(self) -> ForecastStream:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
