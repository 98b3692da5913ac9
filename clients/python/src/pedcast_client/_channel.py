"""The connection every call of a client shares: dialing `target`, a fresh channel after a failure, the unary
retry loop, and the counts of what surviving failures cost.

`Client`, its `ForecastStream`s and its `Session`s each hold the same `Channel` (and nothing of each other): a
stream or a session that breaks reconnects it, and so moves every later call of the client to the new channel,
as one connection would. The rules are those of `_transport` (docs/deploy.md, "Clients that survive a replica loss").
"""

from __future__ import annotations

import queue
import time
from collections.abc import Iterable
from typing import Any

import grpc

from ._errors import LostError, PedcastError
from ._transport import Backoff, Call, retryable
from .proto import predictor_pb2_grpc as rpc


class Channel:
    """A gRPC channel to `target` that is replaced, not waited on, when it fails.

    `stub` is the current channel's PredictorStub (it changes at each reconnect), `metadata` what every call sends
    (`authorization: Bearer <api_key>`), `counts` what surviving failures cost: requests sent again (`retries`),
    fresh channels (`reconnects`), requests given up (`lost`) and answers had twice (`duplicates`), as
    examples/fleet_sim.py reports them. `retry_for` bounds the retries of a request from its first send, `timeout`
    each unary attempt (None: none); `root_certificates` (PEM) turns TLS on; `options` are grpc channel options,
    after (and so over) the defaults."""

    def __init__(self, target: str, *, retry_for: float = 30.0, timeout: float | None = 60.0, api_key: str | None = None,
                 root_certificates: bytes | None = None, options: Iterable[tuple[str, Any]] = ()) -> None:
        self.target = target
        self.retry_for = retry_for
        self.timeout = timeout
        self.metadata: tuple[tuple[str, str], ...] = (("authorization", f"Bearer {api_key}"),) if api_key else ()
        self._root_certificates = root_certificates
        self._options = list(options)
        self.counts = {"retries": 0, "reconnects": 0, "lost": 0, "duplicates": 0}
        self._grpc = self._dial()
        self.stub = rpc.PredictorStub(self._grpc)

    def _dial(self) -> grpc.Channel:
        # Keep-alive pings end a connection whose peer vanished without a reset, so a call on it fails (and is
        # retried) instead of waiting forever; answers of 512 pedestrians x 100 samples need ~5 MB.
        options = [("grpc.max_receive_message_length", 64 << 20), ("grpc.keepalive_time_ms", 10000),
                   ("grpc.keepalive_timeout_ms", 5000), *self._options]
        if self._root_certificates is not None:
            creds = grpc.ssl_channel_credentials(root_certificates=self._root_certificates)
            return grpc.secure_channel(self.target, creds, options=options)
        return grpc.insecure_channel(self.target, options=options)

    def reconnect(self, backoff: Backoff, give_up: float) -> bool:
        """A fresh channel, connected, after the backoff; tried until give_up (time.monotonic(); False: none came in
        time). A new channel rather than the old one's own reconnection, whose backoff grows to minutes."""
        while backoff.wait(give_up):
            channel = self._dial()
            try:
                grpc.channel_ready_future(channel).result(timeout=max(0.05, min(1.0, give_up - time.monotonic())))
            except grpc.FutureTimeoutError:
                channel.close()
                continue
            self._grpc.close()
            self._grpc, self.stub = channel, rpc.PredictorStub(channel)
            self.counts["reconnects"] += 1
            return True
        return False

    def unary(self, method: str, request: Any) -> Any:
        """A unary call, sent again on a fresh channel after each retryable failure, until answered or `retry_for`
        has passed since the first try (LostError); other failures raise PedcastError at once."""
        give_up = time.monotonic() + self.retry_for
        backoff = Backoff()
        while True:
            try:
                return getattr(self.stub, method)(request, timeout=self.timeout, metadata=self.metadata or None)
            except grpc.RpcError as e:
                if not retryable(e):
                    raise PedcastError.from_rpc_error(e, request_id=getattr(request, "request_id", None) or None) from None
                if not self.reconnect(backoff, give_up):
                    self.counts["lost"] += 1
                    raise LostError(f"{method} unanswered after retrying for {self.retry_for} s: {e.code()}: {e.details()}") from e
                self.counts["retries"] += 1

    def open_call(self, method: str, generation: int, events: queue.Queue[tuple[int, str, Any]]) -> Call:
        """A streaming call (`PredictStream`, `Session`) on the current channel, with the metadata; its events go to
        `events` tagged with `generation` (see _transport.Call). What to resend after a break is the caller's."""
        return Call(getattr(self.stub, method), generation, events, self.metadata)

    def close(self) -> None:
        """Closes the channel; calls still open on it fail."""
        self._grpc.close()
