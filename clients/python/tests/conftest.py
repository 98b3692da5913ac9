"""Fixtures of the pedcast_client tests: the real server that tests/it/python_client.rs started, and a way to start
more (the replica-loss tests SIGKILL one and start another on the same port).

Run through `cargo test --test it python_client::` (it builds the server and sets the variables below); by hand, against
a server of your own:

    PEDCAST_GRPC_TARGET=127.0.0.1:50051 PEDCAST_HTTP_URL=http://127.0.0.1:8080 \
    PEDCAST_BIN=target/release/pedcast PEDCAST_ORT_LIB=.ort/libonnxruntime.so.X PEDCAST_LINEAR_MODELS=DIR-with-linear.onnx \
    .venv-client/bin/python -m pytest clients/python/tests -q

A variable missing fails the tests that need it, with this message: nothing is skipped.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from typing import Any

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
RUN_IT = "run these tests through `cargo test --test it python_client::` (tests/it/python_client.rs), which starts the server and sets it"


def env(name: str) -> str:
    value = os.environ.get(name)
    if not value:
        pytest.fail(f"{name} is not set: {RUN_IT}", pytrace=False)
    return value


@pytest.fixture(scope="session")
def target() -> str:
    """host:port of the gRPC listener of the server tests/it/python_client.rs started."""
    return env("PEDCAST_GRPC_TARGET")


@pytest.fixture(scope="session")
def http() -> str:
    """http://host:port of the same server's REST listener."""
    return env("PEDCAST_HTTP_URL").rstrip("/")


@pytest.fixture
def client(target: str) -> Iterator[Any]:
    from pedcast_client import Client

    with Client(target, retry_for=30.0) as c:
        yield c


def rest(http_url: str, path: str, body: Any | None = None) -> tuple[int, Any]:
    """A REST call on the same server: (status, parsed JSON)."""
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(http_url + path, data=data, headers={"content-type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=120) as r:
            return r.status, json.load(r)
    except urllib.error.HTTPError as e:
        return e.code, json.load(e)


def typical() -> dict[str, Any]:
    with open(os.path.join(ROOT, "examples/typical.json")) as f:
        return json.load(f)


def shipped_models() -> list[str]:
    return sorted(n[:-5] for n in os.listdir(os.path.join(ROOT, "models")) if n.endswith(".onnx"))


def walkers(n: int, t_from: float, t_to: float, hz: float = 10.0, seed: int = 0) -> list[dict[str, Any]]:
    """Frames of `n` pedestrians walking straight at 1.1 to 1.5 m/s, at `hz`, from t_from to t_to (inclusive),
    with a vehicle driving by: an easy scene whose truth is known."""
    frames = []
    k = 0
    while True:
        t = round(t_from + k / hz, 6)
        if t > t_to + 1e-9:
            return frames
        agents = []
        for i in range(n):
            a = 0.7 * i + 0.1 * seed
            v = 1.1 + 0.4 * ((i * 7 + seed) % 5) / 4
            agents.append({"id": f"p{i}", "type": "pedestrian", "x": round(3 * i + v * math.cos(a) * (t - t_from), 4),
                           "y": round(-2 * i + v * math.sin(a) * (t - t_from), 4)})
        agents.append({"id": "car", "type": "vehicle", "x": round(-30 + 8 * (t - t_from), 4), "y": 12.0})
        frames.append({"t": t, "agents": agents})
        k += 1


def window(frames: list[dict[str, Any]], t0: float) -> list[dict[str, Any]]:
    """What a session forecast at t0 reads, as the server holds it: the frames from the last one at or before
    t0 − 2.8 s, up to t0."""
    upto = [f for f in frames if f["t"] <= t0 + 1e-9]
    start = max((i for i, f in enumerate(upto) if f["t"] <= t0 - 2.8 + 1e-4), default=0)
    return upto[start:]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def serve(args: list[str]) -> tuple[subprocess.Popen[str], list[str]]:
    """`pedcast serve ARGS` (the binary and ONNX Runtime of the test run), once it listens: the process and the log
    lines it writes, kept by a thread of their own as they come."""
    cmd = [env("PEDCAST_BIN"), "serve", *args, "--ort-lib", env("PEDCAST_ORT_LIB")]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines: list[str] = []
    ready = threading.Event()

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)
            if "listening on http" in line:
                ready.set()

    threading.Thread(target=read, daemon=True).start()
    if not ready.wait(60):
        proc.kill()
        proc.wait(10)
        raise AssertionError("pedcast did not start listening:\n" + "".join(lines))
    return proc, lines


def reserved_addrs(lines: list[str]) -> tuple[str, str]:
    """The (http, grpc) host:port a server started by `serve` logged as reserved: the ports it chose for `:0`."""
    for line in lines:
        m = re.search(r"ports reserved.* http=(\S+) grpc=(\S+)", line)
        if m:
            return m.group(1), m.group(2)
    raise AssertionError("no 'ports reserved' line:\n" + "".join(lines))


class Replica:
    """`pedcast serve` started here with its gRPC listener on a fixed address, with the linear model only (ready in
    well under a second), so that one SIGKILLed can be replaced on the same port, as a replica behind a balancer."""

    def __init__(self, grpc_addr: str) -> None:
        self.grpc_addr = grpc_addr
        self.proc, self.lines = serve(["--http-addr", "127.0.0.1:0", "--grpc-addr", grpc_addr, "--models-dir", env("PEDCAST_LINEAR_MODELS")])

    def kill(self) -> None:
        """SIGKILL: no drain, its connections reset."""
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


@pytest.fixture
def replicas() -> Iterator[Any]:
    """start(addr) -> Replica; every replica started is stopped at the end."""
    started: list[Replica] = []

    def start(addr: str) -> Replica:
        r = Replica(addr)
        started.append(r)
        return r

    yield start
    for r in started:
        r.stop()


def wait_until(what: str, limit_s: float, ok: Any) -> None:
    end = time.monotonic() + limit_s
    while not ok():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)
