"""What survives a replica loss: which failures are worth a retry, the backoff before a fresh channel (which
_channel dials), and a reader thread per streaming call so that a caller can wait for an answer with a deadline.

The rules are those of examples/fleet_sim.py and examples/support/retry.rs (docs/deploy.md, "Clients that survive a replica
loss"): UNAVAILABLE, or a broken transport, is retried on a fresh channel after 50 ms, doubling to 1 s; every other
code is the server's answer and final.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Iterator
from typing import Any

import grpc

BACKOFF_FIRST_S, BACKOFF_MAX_S = 0.05, 1.0
# What grpc-core says when the transport, not the server, ended a call with INTERNAL, UNKNOWN or CANCELLED (a load
# balancer resets the client's stream with RST_STREAM CANCEL when the replica behind it dies).
TRANSPORT_HINTS = ("rst_stream", "goaway", "socket closed", "connection reset", "stream removed", "broken pipe",
                   "connection refused", "missing grpc-status")


def retryable(err: grpc.RpcError) -> bool:
    """Whether a failed call may be sent again on a fresh channel: UNAVAILABLE (models loading, draining, no
    replica, connection refused), or INTERNAL/UNKNOWN/CANCELLED from a broken transport (this client cancels its
    own calls only when it gives them up). Other codes are the server's answer."""
    code = err.code() if hasattr(err, "code") else None
    if code == grpc.StatusCode.UNAVAILABLE:
        return True
    details = ((err.details() if hasattr(err, "details") else "") or "").lower()
    broken = (grpc.StatusCode.INTERNAL, grpc.StatusCode.UNKNOWN, grpc.StatusCode.CANCELLED)
    return code in broken and any(h in details for h in TRANSPORT_HINTS)


class Backoff:
    """Doubling waits before reconnect tries: 50 ms, 100 ms, ... 1 s, 1 s, ..."""

    def __init__(self) -> None:
        self.next = BACKOFF_FIRST_S

    def wait(self, give_up: float) -> bool:
        """Sleeps the next wait, cut short at give_up (time.monotonic()); False once give_up has passed."""
        left = give_up - time.monotonic()
        if left <= 0:
            return False
        time.sleep(min(self.next, left))
        self.next = min(self.next * 2, BACKOFF_MAX_S)
        return time.monotonic() < give_up


class Call:
    """One streaming call: requests go in through `send` (grpc's own thread reads them from a queue; `end`
    half-closes), and a thread of ours reads the answers into `events` as (generation, kind, payload), kind
    "answer", "end" (the server closed the stream OK) or "error" (an RpcError). The generation tells a caller's
    current call from one it has given up on, whose last events may still arrive."""

    def __init__(self, method: Any, generation: int, events: queue.Queue[tuple[int, str, Any]], metadata: tuple[tuple[str, str], ...]) -> None:
        self.generation = generation
        self._outbox: queue.Queue[Any] = queue.Queue()
        self._responses = method(self._requests(), metadata=metadata or None)
        self._events = events
        self._reader = threading.Thread(target=self._read, name=f"pedcast-call-{generation}", daemon=True)
        self._reader.start()

    def _requests(self) -> Iterator[Any]:
        while True:
            msg = self._outbox.get()
            if msg is None:
                return
            yield msg

    def _read(self) -> None:
        try:
            for resp in self._responses:
                self._events.put((self.generation, "answer", resp))
            self._events.put((self.generation, "end", None))
        except grpc.RpcError as e:
            self._events.put((self.generation, "error", e))

    def send(self, msg: Any) -> None:
        self._outbox.put(msg)

    def end(self) -> None:
        """Half-close: no more requests; the server answers what it has and ends the call."""
        self._outbox.put(None)

    def cancel(self) -> None:
        """Gives the call up (after a break, or on close): its reader ends with a CANCELLED event, ignored."""
        self._outbox.put(None)
        self._responses.cancel()
