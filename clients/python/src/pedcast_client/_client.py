"""The synchronous client: unary calls, and the streams (_stream) and sessions (_session) it opens on its `Channel`
(_channel), each surviving the loss of the server behind `target`."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

from . import _convert as cv
from ._channel import Channel
from ._errors import PedcastError
from ._session import Session
from ._stream import ForecastStream, Scene
from .proto import predictor_pb2 as pb
from .proto import predictor_pb2_grpc as rpc


class Client:
    """A connection to pedcast's gRPC listener at `target` (host:port; behind a load balancer, the balancer's).

    Every call survives a replica loss: on UNAVAILABLE or a broken connection the client opens a fresh channel
    (50 ms backoff, doubling to 1 s) and sends again what had no answer, for up to `retry_for` seconds from a
    request's first send; then it raises LostError. Other codes raise PedcastError at once. `timeout` bounds each
    unary attempt (None: none). `api_key` is sent as `authorization: Bearer <key>` (`--api-keys-file`);
    `root_certificates` (PEM) turns TLS on (`--tls-cert`). `channel` is the connection (pedcast_client._channel):
    the client's streams and sessions share it, its reconnects and its `counts`.

    A Client and what it returns are meant for one thread: use one Client per thread."""

    def __init__(self, target: str, *, retry_for: float = 30.0, timeout: float | None = 60.0, api_key: str | None = None,
                 root_certificates: bytes | None = None, options: Iterable[tuple[str, Any]] = ()) -> None:
        # The connection, shared with every stream and session this client opens: dial, reconnect, retry, counts.
        self.channel = Channel(target, retry_for=retry_for, timeout=timeout, api_key=api_key,
                               root_certificates=root_certificates, options=options)
        self._default_model: str | None = None
        self._default_joint_model: str | None = None

    # ------------------------------------------------------------------------------------------- connection
    # The channel's settings and state, under the names a Client has always had.

    @property
    def target(self) -> str:
        return self.channel.target

    @property
    def retry_for(self) -> float:
        return self.channel.retry_for

    @retry_for.setter
    def retry_for(self, value: float) -> None:
        self.channel.retry_for = value

    @property
    def timeout(self) -> float | None:
        return self.channel.timeout

    @timeout.setter
    def timeout(self, value: float | None) -> None:
        self.channel.timeout = value

    @property
    def metadata(self) -> tuple[tuple[str, str], ...]:
        return self.channel.metadata

    @property
    def counts(self) -> dict[str, int]:
        """What surviving failures cost (retries, reconnects, lost, duplicates), as examples/fleet_sim.py reports it:
        the client's, its streams' and its sessions' together."""
        return self.channel.counts

    @property
    def stub(self) -> rpc.PredictorStub:
        """The current channel's PredictorStub, for the calls this wrapper does not cover (not retried)."""
        return self.channel.stub

    def close(self) -> None:
        """Closes the channel; calls still open on it fail."""
        self.channel.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------- unary calls

    def models(self) -> list[cv.ModelInfo]:
        """The loaded models, sorted by name (ListModels); also refreshes `default_model` and `default_joint_model`."""
        resp = self.channel.unary("ListModels", pb.ListModelsRequest())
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
        seed and num_samples get REST's numbers (docs/api.md, "gRPC"). Without a seed the server
        draws one, echoed in `Forecast.seed`."""
        req = cv.predict_request(scene, request_id=request_id, model=model, num_samples=num_samples, seed=seed, output=output)
        return cv.Forecast.from_pb(self.channel.unary("Predict", req))

    # ------------------------------------------------------------------------------------------- streams

    def stream(self, *, model: str | None = None, num_samples: int | None = None, seed: int | None = None,
               output: cv.OutputLike = None) -> ForecastStream:
        """A PredictStream to send scenes on and read their forecasts from at one's own pace (a simulation sends a
        tick's scenes, then reads their answers); the keyword arguments are every request's defaults."""
        return ForecastStream(self.channel, client=self, model=model, num_samples=num_samples, seed=seed, output=output)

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
                seed_policy: str = "per_forecast", output: cv.OutputLike = None, online_scoring: bool | None = None,
                compact: bool = True) -> Session:
        """A Session (the `Session` RPC): the server keeps each scene's history and the client sends one frame per
        scene per tick, as a CompactFrame where that is smaller (`compact=False`: full frames). See
        pedcast_client.Session."""
        return Session(self.channel, client=self, model=model, num_samples=num_samples, seed=seed, seed_policy=seed_policy,
                       output=output, online_scoring=online_scoring, compact=compact)
