"""The synchronous client: unary calls and PredictStream, each surviving the loss of the server behind `target`."""

from __future__ import annotations

import itertools
import queue
import secrets
import time
from collections import OrderedDict, deque
from collections.abc import Iterable, Iterator, Mapping
from typing import Any

import grpc

from . import _convert as cv
from ._errors import LostError, PedcastError
from ._transport import Backoff, Call, retryable
from .proto import predictor_pb2 as pb
from .proto import predictor_pb2_grpc as rpc

Scene = Mapping[str, Any]


class Client:
    """A connection to pedcast's gRPC listener at `target` (host:port; behind a load balancer, the balancer's).

    Every call survives a replica loss: on UNAVAILABLE or a broken connection the client opens a fresh channel
    (50 ms backoff, doubling to 1 s) and sends again what had no answer, for up to `retry_for` seconds from a
    request's first send; then it raises LostError. Other codes raise PedcastError at once. `timeout` bounds each
    unary attempt (None: none). `api_key` is sent as `authorization: Bearer <key>` (`--api-keys-file`);
    `root_certificates` (PEM) turns TLS on (`--tls-cert`).

    A Client and what it returns are meant for one thread: use one Client per thread."""

    def __init__(self, target: str, *, retry_for: float = 30.0, timeout: float | None = 60.0, api_key: str | None = None,
                 root_certificates: bytes | None = None, options: Iterable[tuple[str, Any]] = ()) -> None:
        self.target = target
        self.retry_for = retry_for
        self.timeout = timeout
        self.metadata: tuple[tuple[str, str], ...] = (("authorization", f"Bearer {api_key}"),) if api_key else ()
        self._root_certificates = root_certificates
        self._options = list(options)
        # What surviving failures cost, as examples/fleet_sim.py reports it.
        self.counts = {"retries": 0, "reconnects": 0, "lost": 0, "duplicates": 0}
        self._default_model: str | None = None
        self._default_joint_model: str | None = None
        self._channel = self._dial()
        self.stub = rpc.PredictorStub(self._channel)

    # ------------------------------------------------------------------------------------------- connection

    def _dial(self) -> grpc.Channel:
        # Keep-alive pings end a connection whose peer vanished without a reset, so a call on it fails (and is
        # retried) instead of waiting forever; answers of 512 pedestrians x 100 samples need ~5 MB.
        options = [("grpc.max_receive_message_length", 64 << 20), ("grpc.keepalive_time_ms", 10000),
                   ("grpc.keepalive_timeout_ms", 5000), *self._options]
        if self._root_certificates is not None:
            creds = grpc.ssl_channel_credentials(root_certificates=self._root_certificates)
            return grpc.secure_channel(self.target, creds, options=options)
        return grpc.insecure_channel(self.target, options=options)

    def _reconnect(self, backoff: Backoff, give_up: float) -> bool:
        """A fresh channel, connected, after the backoff; tried until give_up (False: none came in time). A new
        channel rather than the old one's own reconnection, whose backoff grows to minutes."""
        while backoff.wait(give_up):
            channel = self._dial()
            try:
                grpc.channel_ready_future(channel).result(timeout=max(0.05, min(1.0, give_up - time.monotonic())))
            except grpc.FutureTimeoutError:
                channel.close()
                continue
            self._channel.close()
            self._channel, self.stub = channel, rpc.PredictorStub(channel)
            self.counts["reconnects"] += 1
            return True
        return False

    def _unary(self, method: str, request: Any) -> Any:
        """A unary call, sent again on a fresh channel after each retryable failure, until answered or `retry_for`
        has passed since the first try (LostError)."""
        give_up = time.monotonic() + self.retry_for
        backoff = Backoff()
        while True:
            try:
                return getattr(self.stub, method)(request, timeout=self.timeout, metadata=self.metadata or None)
            except grpc.RpcError as e:
                if not retryable(e):
                    raise PedcastError.from_rpc_error(e, request_id=getattr(request, "request_id", None) or None) from None
                if not self._reconnect(backoff, give_up):
                    self.counts["lost"] += 1
                    raise LostError(f"{method} unanswered after retrying for {self.retry_for} s: {e.code()}: {e.details()}") from e
                self.counts["retries"] += 1

    def close(self) -> None:
        """Closes the channel; calls still open on it fail."""
        self._channel.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------- unary calls

    def models(self) -> list[cv.ModelInfo]:
        """The loaded models, sorted by name (ListModels); also refreshes `default_model` and `default_joint_model`."""
        resp = self._unary("ListModels", pb.ListModelsRequest())
        self._default_model, self._default_joint_model = resp.default_model, resp.default_joint_model
        return [cv.ModelInfo.from_pb(m) for m in resp.models]

    @property
    def default_model(self) -> str:
        """The model a request that names none runs on (asked of the server once, then remembered)."""
        if self._default_model is None:
            self.models()
        return self._default_model or ""

    @property
    def default_joint_model(self) -> str:
        """The model a session that names none runs on: a joint one, where one is loaded (empty: none is)."""
        if self._default_joint_model is None:
            self.models()
        return self._default_joint_model or ""

    def predict(self, scene: Scene | pb.PredictRequest, *, model: str | None = None, num_samples: int | None = None,
                seed: int | None = None, output: cv.OutputLike = None, request_id: str = "") -> cv.Forecast:
        """One scene's forecast (Predict). `scene` is a REST body ({"frames": [...]}, optionally "model",
        "num_samples", "seed", "output", "plans"); the keyword arguments win over its keys. The same scene, model,
        seed and num_samples get REST's numbers (README, "Same numbers as REST"). Without a seed the server
        draws one, echoed in `Forecast.seed`."""
        req = cv.predict_request(scene, request_id=request_id, model=model, num_samples=num_samples, seed=seed, output=output)
        return cv.Forecast.from_pb(self._unary("Predict", req))

    # ------------------------------------------------------------------------------------------- streams

    def stream(self, *, model: str | None = None, num_samples: int | None = None, seed: int | None = None,
               output: cv.OutputLike = None) -> ForecastStream:
        """A PredictStream to send scenes on and read their forecasts from at one's own pace (a simulation sends a
        tick's scenes, then reads their answers); the keyword arguments are every request's defaults."""
        return ForecastStream(self, model=model, num_samples=num_samples, seed=seed, output=output)

    def predict_stream(self, scenes: Iterable[Scene | pb.PredictRequest], *, model: str | None = None,
                       num_samples: int | None = None, seed: int | None = None, output: cv.OutputLike = None,
                       window: int = 64, raise_errors: bool = True) -> Iterator[cv.Forecast | PedcastError]:
        """The forecasts of `scenes`, in their order, over one PredictStream (replaced after a break, with the
        unanswered requests sent again). At most `window` requests are unanswered at once, so `scenes` may be a
        long or endless generator. A request the server refuses raises its PedcastError, or with
        raise_errors=False is yielded in its place; one unanswered `retry_for` s after its first send raises
        LostError. Without `seed` (and no "seed" in a scene), each request gets a seed drawn here, so that a
        resent request gets the same forecast."""
        stream = self.stream(model=model, num_samples=num_samples, seed=seed, output=output)
        it = iter(scenes)
        exhausted = False
        try:
            while True:
                while not exhausted and stream.pending < window:
                    try:
                        stream.send(next(it))
                    except StopIteration:
                        exhausted = True
                if stream.pending == 0:
                    return
                _, result = stream.receive()
                if raise_errors and isinstance(result, PedcastError):
                    raise result
                yield result
        finally:
            stream.close()

    def session(self, *, model: str | None = None, num_samples: int | None = None, seed: int | None = None,
                seed_policy: str = "per_forecast", output: cv.OutputLike = None, online_scoring: bool | None = None) -> Any:
        """A Session (the `Session` RPC): the server keeps each scene's history and the client sends one frame per
        scene per tick. See pedcast_client.Session."""
        from ._session import Session

        return Session(self, model=model, num_samples=num_samples, seed=seed, seed_policy=seed_policy, output=output,
                       online_scoring=online_scoring)


class ForecastStream:
    """One logical PredictStream: `send` scenes, `receive` their answers in send order. When the stream breaks
    (UNAVAILABLE, a transport failure, the stream ending with requests unanswered) a new one is opened on a fresh
    channel and every unanswered request is sent again, with its own request_id and explicit seed: the answer is
    the same, and an answer already had is counted as a duplicate and ignored."""

    _ids = itertools.count()

    def __init__(self, client: Client, *, model: str | None, num_samples: int | None, seed: int | None, output: cv.OutputLike) -> None:
        self.client = client
        self._defaults = {"model": model, "num_samples": num_samples, "seed": seed, "output": output}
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
        self._call = Call(self.client.stub.PredictStream, self._generation, self._events, self.client.metadata)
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
            due = min(sent for _, sent in self._outstanding.values()) + self.client.retry_for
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
                    self.client.counts["duplicates"] += 1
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
        lost = [rid for rid, (_, sent) in self._outstanding.items() if now - sent >= self.client.retry_for]
        if not lost:
            return
        for rid in lost:
            del self._outstanding[rid]
            self._order.remove(rid)
            self._remember(rid)
        self.client.counts["lost"] += len(lost)
        raise LostError(f"{len(lost)} request(s) unanswered {self.client.retry_for} s after their first send: {', '.join(lost[:5])}", lost)

    def _give_up_call(self) -> None:
        if self._call is not None:
            self._call.cancel()
            self._call = None

    def _reopen(self, backoff: Backoff) -> None:
        """After a broken stream: a fresh channel and stream, with the unanswered requests sent again in order."""
        self._give_up_call()
        self._generation += 1  # events of the old call are ignored from now on
        while self._outstanding:
            due = min(sent for _, sent in self._outstanding.values()) + self.client.retry_for
            if not self.client._reconnect(backoff, due):
                self._expire()
                continue
            call = self._open()
            for req, _ in self._outstanding.values():
                call.send(req)
                self.client.counts["retries"] += 1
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
