"""pedcast_client.aio against the real server: the coroutines answer what the synchronous client answers, the event
loop goes on while a call waits, two calls on one client are in flight at once and overlap, a stream keeps its
order, native calls and streams survive a replica loss, and a pipelined session gets its forecasts and scores."""

from __future__ import annotations

import asyncio
import json
import math
import os
import re
import subprocess
import threading
import time
import urllib.request
from typing import Any

import grpc
import pytest
from conftest import ROOT, free_port, reserved_addrs, serve, typical, walkers, window
from test_compact import BAD_TICK, churn

import pedcast_client as pc
from pedcast_client.aio import AsyncClient


def test_predict_and_models_are_the_sync_clients(target: str, client: pc.Client) -> None:
    async def main() -> tuple[Any, list[str], str]:
        async with AsyncClient(target) as c:
            forecast = await c.predict(typical(), model="linear", seed=7)
            return forecast, [m.name for m in await c.models()], await c.default_model()

    forecast, names, default = asyncio.run(main())
    alone = client.predict(typical(), model="linear", seed=7)
    assert forecast.raw.SerializeToString() == alone.raw.SerializeToString()
    assert names == [m.name for m in client.models()] and default == client.default_model


def test_the_loop_runs_while_the_calls_wait(target: str) -> None:
    """Two predicts of the crowded scene (150 pedestrians) gathered on one client, and a ticker beside them that
    sleeps 1 ms a tick: it ticks while they wait (a call that blocked the loop would leave it a tick or two)."""

    with open(os.path.join(ROOT, "examples/crowded.json")) as f:
        crowded = json.load(f)

    async def main() -> tuple[list[Any], int]:
        ticks = 0
        done = asyncio.Event()

        async def ticker() -> None:
            nonlocal ticks
            while not done.is_set():
                ticks += 1
                await asyncio.sleep(0.001)

        async with AsyncClient(target) as c:
            beside = asyncio.create_task(ticker())
            forecasts = await asyncio.gather(*(c.predict(crowded, model="si-pvi-conv", seed=s) for s in (1, 2)))
            done.set()
            await beside
        return forecasts, ticks

    forecasts, ticks = asyncio.run(main())
    assert [f.seed for f in forecasts] == [1, 2] and forecasts[0].samples.shape == forecasts[1].samples.shape
    assert forecasts[0].samples.shape[0] > 100, "the crowd's pedestrians are forecast"
    assert ticks >= 5, f"{ticks} ticks: the event loop was blocked while the calls waited"


def test_a_stream_keeps_its_order_and_answers_errors_in_place(target: str) -> None:
    scenes: list[Any] = [{**typical(), "seed": s} for s in range(6)]
    scenes[3]["frames"][-1]["agents"][0]["type"] = "bicycle"  # refused in its place

    async def main() -> list[Any]:
        async with AsyncClient(target) as c:
            return [r async for r in c.predict_stream(scenes, model="linear", raise_errors=False)]

    results = asyncio.run(main())
    assert len(results) == 6 and isinstance(results[3], pc.PedcastError) and results[3].reason == "unknown_agent_type"
    assert [r.seed for i, r in enumerate(results) if i != 3] == [0, 1, 2, 4, 5]


def test_a_pipelined_session_gets_its_forecasts_and_scores(target: str) -> None:
    """~9 s of walkers at 10 Hz, a forecast every 0.4 s, each tick collected one tick later."""
    frames = walkers(2, 0.0, 9.0)

    async def main() -> tuple[list[pc.SceneAnswer], pc.SessionStats, int]:
        async with AsyncClient(target) as c, c.session(model="linear", seed=5) as s:
            answers: list[pc.SceneAnswer] = []
            waiting: int | None = None
            for k, frame in enumerate(frames):
                ticket = await s.send_tick({"w": frame}, forecast=(k % 4 == 3))
                if waiting is not None:
                    answers += list((await s.collect(waiting)).values())
                waiting = ticket
            answers += list((await s.collect(waiting)).values())
            return answers, await s.stats(), s.seed

    answers, stats, seed = asyncio.run(main())
    forecasts = [a for a in answers if a.forecast is not None]
    assert len(forecasts) >= 15 and all(a.forecast.seed == pc.seed_for(seed, "w", a.t) for a in forecasts)
    scores = stats.models["linear"]
    assert scores.scored >= 1 and math.isfinite(scores.min_ade) and scores.min_ade < 0.5, stats


def test_an_async_session_answers_what_the_sync_one_answers_with_no_thread(target: str, client: pc.Client) -> None:
    """test_compact's churning scene (walkers come and go, one plan refused), pipelined one tick deep, on an
    AsyncClient and on a Client with the same seed: the same answers byte for byte, the same request bytes and
    roster resets, and no reader thread of the client's meanwhile (the synchronous Session reads on one per call)."""
    frames = churn()
    bad_plan = {"id": "car", "path": [[math.nan, 0.0]] * 12}
    plans = lambda k: {"x": [bad_plan]} if k == BAD_TICK else None  # noqa: E731

    def said(a: pc.SceneAnswer) -> tuple[str, float, bytes]:
        return a.kind, a.t, a.forecast.raw.SerializeToString() if a.forecast is not None else (a.error.reason.encode() if a.error else b"")

    async def main() -> tuple[list[Any], tuple[int, int, int], set[str]]:
        threads: set[str] = set()
        async with AsyncClient(target) as c, c.session(model="linear", num_samples=4, seed=7) as s:
            answers, waiting = [], None
            for k, f in enumerate(frames):
                ticket = await s.send_tick({"x": f}, forecast=(k % 4 == 3), plans=plans(k))
                if waiting is not None:
                    answers += [said(a) for a in (await s.collect(waiting)).values()]
                waiting = ticket
                threads |= {t.name for t in threading.enumerate()}
            answers += [said(a) for a in (await s.collect(waiting)).values()]
            return answers, (s.bytes_sent, s.compact_frames, s.roster_resets), threads

    answers, counts, threads = asyncio.run(main())
    with client.session(model="linear", num_samples=4, seed=7) as s:
        want, waiting = [], None
        for k, f in enumerate(frames):
            ticket = s.send_tick({"x": f}, forecast=(k % 4 == 3), plans=plans(k))
            if waiting is not None:
                want += [said(a) for a in s.collect(waiting).values()]
            waiting = ticket
        want += [said(a) for a in s.collect(waiting).values()]
        want_counts = (s.bytes_sent, s.compact_frames, s.roster_resets)
    assert sum(k == "forecast" for k, _, _ in answers) > 20 and answers == want
    assert counts == want_counts and counts[2] >= 2, (counts, want_counts)
    assert not [t for t in threads if t.startswith("pedcast-call")], threads


def test_an_async_session_resumes_after_a_replica_loss(replicas: Any) -> None:
    """test_session's replica loss, on the event loop: SIGKILL the server under a pipelined AsyncSession and start
    another on the same port; the session opens again with its base seed and resends the retained frames, and every
    forecast is answered as Predict answers it."""
    addr = f"127.0.0.1:{free_port()}"
    first = replicas(addr)
    scenes = {f"s{i}": walkers(2, 0.0, 8.0, seed=i) for i in range(3)}
    ticks = len(scenes["s0"])

    async def main() -> tuple[list[pc.SceneAnswer], int, int]:
        answers: list[pc.SceneAnswer] = []
        async with AsyncClient(addr, retry_for=30.0) as c, c.session(model="linear", num_samples=4) as s:
            pending = []
            for k in range(ticks):
                pending.append(await s.send_tick({sid: fs[k] for sid, fs in scenes.items()}, forecast=(k % 4 == 3)))
                if k == 45:
                    await asyncio.to_thread(first.kill)
                    await asyncio.sleep(1.0)
                    await asyncio.to_thread(replicas, addr)
                if len(pending) > 3:
                    answers += (await s.collect(pending.pop(0))).values()
                await asyncio.sleep(0.01)
            for t in pending:
                answers += (await s.collect(t)).values()
            return answers, s.seed, s.resumes

    answers, base, resumes = asyncio.run(main())
    assert resumes >= 1
    assert all(a.kind in ("forecast", "warming_up") for a in answers), [a for a in answers if a.error]
    forecasts = [a for a in answers if a.kind == "forecast"]
    assert len(forecasts) == 3 * sum(1 for k in range(ticks) if k % 4 == 3 and scenes["s0"][k]["t"] >= 2.8 - 1e-9)
    with pc.Client(addr) as client:
        for a in forecasts:
            assert a.forecast is not None and a.forecast.seed == pc.seed_for(base, a.scene_id, a.t)
            alone = client.predict({"frames": window(scenes[a.scene_id], a.t)}, model="linear", num_samples=4, seed=a.forecast.seed)
            assert a.forecast.raw.SerializeToString() == alone.raw.SerializeToString(), (a.scene_id, a.t)


def test_a_closed_session_refuses_ticks(target: str) -> None:
    async def main() -> None:
        async with AsyncClient(target) as c:
            s = c.session(model="linear")
            with pytest.raises(RuntimeError, match="not open"):
                await s.send_tick({"a": walkers(1, 0.0, 0.0)[0]})

    asyncio.run(main())


class _Served:
    """`pedcast serve` started here with one model (linked into `tmp`) and `flags`. By default `--pool-size 2` (two
    ONNX Runtime sessions: two inferences of the model run at once, one a core), `--parallel-min-cost 0` (a scene
    alone never takes both cores, which would make one call alone as fast as two side by side), `--batch-max-scenes
    1` (two scenes never run as one batch) and a running-cost budget that never holds the second scene back."""

    FLAGS = ("--pool-size", "2", "--parallel-min-cost", "0", "--batch-max-scenes", "1", "--max-running-cost", "100000000")

    def __init__(self, tmp: str, model: str, flags: tuple[str, ...] = FLAGS) -> None:
        os.symlink(os.path.join(ROOT, "models", f"{model}.onnx"), os.path.join(tmp, f"{model}.onnx"))
        # Port 0 for both, the ports the server chose read from its log: two free_port() calls may name one port.
        self.proc, self.lines = serve(["--http-addr", "127.0.0.1:0", "--grpc-addr", "127.0.0.1:0", "--models-dir", tmp, *flags])
        http, self.grpc = reserved_addrs(self.lines)
        self.http = f"http://{http}"

    def grpc_in_flight(self) -> int:
        with urllib.request.urlopen(self.http + "/metrics", timeout=10) as r:
            text = r.read().decode()
        m = re.search(r'^pedcast_requests_in_flight\{transport="grpc"\} (\d+)', text, re.M)
        assert m, "no gRPC in-flight gauge in /metrics"
        return int(m.group(1))

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)


class _Peak:
    """The highest value `read()` gives, polled every 10 ms in a thread of its own until `stop()` or until it
    reaches `enough` (each /metrics scrape costs the server CPU that the calls being timed need)."""

    def __init__(self, read: Any, enough: int) -> None:
        self.peak = 0
        self.enough = enough
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, args=(read,), daemon=True)
        self._thread.start()

    def _poll(self, read: Any) -> None:
        while not self._stop.is_set() and self.peak < self.enough:
            self.peak = max(self.peak, read())
            self._stop.wait(0.01)

    def stop(self) -> int:
        self._stop.set()
        self._thread.join()
        return self.peak


class _Latency:
    """A TCP proxy to `upstream` (host:port) that delivers every byte `delay` s after it came, both ways: a network
    with that one-way latency, on a thread and event loop of its own. `addr` is where to dial."""

    def __init__(self, upstream: str, delay: float) -> None:
        self._upstream = upstream.rsplit(":", 1)
        self._delay = delay
        self._loop = asyncio.new_event_loop()
        self._tasks: set[asyncio.Task[None]] = set()
        listening = threading.Event()
        self.addr = ""

        async def serve() -> None:
            self._server = await asyncio.start_server(self._connection, "127.0.0.1", 0)
            self.addr = f"127.0.0.1:{self._server.sockets[0].getsockname()[1]}"
            listening.set()

        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self._thread.start()
        asyncio.run_coroutine_threadsafe(serve(), self._loop)
        assert listening.wait(10), "the proxy did not listen"

    async def _connection(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        host, port = self._upstream
        up_reader, up_writer = await asyncio.open_connection(host, int(port))
        task = asyncio.current_task()
        assert task is not None
        self._tasks.add(task)
        try:
            await asyncio.gather(self._pipe(reader, up_writer), self._pipe(up_reader, writer), return_exceptions=True)
        finally:
            self._tasks.discard(task)

    async def _pipe(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        loop = asyncio.get_running_loop()
        chunks: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

        async def deliver() -> None:
            while True:
                due, data = await chunks.get()
                await asyncio.sleep(max(0.0, due - loop.time()))
                if not data:
                    writer.close()
                    return
                writer.write(data)
                await writer.drain()

        delivering = loop.create_task(deliver())
        try:
            while data := await reader.read(1 << 16):
                chunks.put_nowait((loop.time() + self._delay, data))
        finally:
            chunks.put_nowait((loop.time() + self._delay, b""))
            await delivering

    def stop(self) -> None:
        async def shut() -> None:
            self._server.close()
            for task in list(self._tasks):
                task.cancel()

        asyncio.run_coroutine_threadsafe(shut(), self._loop).result(10)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(10)


def test_two_calls_on_one_client_are_in_flight_at_once(tmp_path: Any) -> None:
    """Two predicts of the crowded scene (150 pedestrians, 40 vehicles) with si-pvi-conv, gathered on ONE
    AsyncClient, over a network of 0.25 s one-way latency (_Latency, a proxy: a client across a WAN), against a
    server that runs two inferences of the model at once (_Served's flags). One call alone takes about 0.6 s, most
    of it on the wire, so what is timed is the client's overlap, not how much CPU the busy 2-core machine has left
    (inference alone is CPU-bound there: the pair's time would be the other tests'). While the pair runs, a thread
    polls the server's `pedcast_requests_in_flight{transport="grpc"}`: it reaches 2, so both requests were in the
    server at once (a client whose calls took turns never gets past 1); and the pair takes under 1.5x the time of
    one call alone (same scene and model on the same client: the quicker of one call just before and one just
    after the pair, so that a slow baseline cannot pass a pair that took turns, which takes 2x). A burst of load
    can still spoil a round: up to eight rounds, within 60 s, one must show both.
    """
    with open(os.path.join(ROOT, "examples/crowded.json")) as f:
        crowded = json.load(f)
    model = "si-pvi-conv"
    server = _Served(str(tmp_path), model)
    network = _Latency(server.grpc, 0.25)
    try:
        async def main() -> list[tuple[float, float, int]]:
            rounds: list[tuple[float, float, int]] = []
            async with AsyncClient(network.addr) as c:
                await c.predict(crowded, model=model, seed=1)  # the connection, and each session's first run
                await asyncio.gather(c.predict(crowded, model=model, seed=1), c.predict(crowded, model=model, seed=1))

                async def alone() -> float:
                    started = time.monotonic()
                    await c.predict(crowded, model=model, seed=1)
                    return time.monotonic() - started

                give_up = time.monotonic() + 60.0
                while len(rounds) < 8 and time.monotonic() < give_up:
                    before = await alone()
                    poller = _Peak(server.grpc_in_flight, enough=2)
                    started = time.monotonic()
                    pair = await asyncio.gather(c.predict(crowded, model=model, seed=2), c.predict(crowded, model=model, seed=3))
                    both = time.monotonic() - started
                    peak = await asyncio.to_thread(poller.stop)
                    assert [p.seed for p in pair] == [2, 3] and pair[0].samples.shape[0] > 100
                    one = min(before, await alone())
                    rounds.append((one, both, peak))
                    if peak >= 2 and both < 1.5 * one:
                        break
            return rounds

        rounds = asyncio.run(main())
    finally:
        network.stop()
        server.stop()
    report = ", ".join(f"one {one:.3f} s, pair {both:.3f} s ({both / one:.2f}x), in flight {peak}" for one, both, peak in rounds)
    print("overlap:", report)
    assert all(one >= 0.5 for one, _, _ in rounds), f"a call quicker than the network's round trip: {report}"
    assert any(peak >= 2 for _, _, peak in rounds), f"the two calls were never in the server at once: {report}"
    assert any(peak >= 2 and both < 1.5 * one for one, both, peak in rounds), f"the pair did not overlap: {report}"


def _shifted(k: int) -> dict[str, Any]:
    """typical.json moved by k metres: each scene its own answer."""
    s = typical()
    for f in s["frames"]:
        for a in f["agents"]:
            a["x"] += k
    return s


def test_native_calls_survive_a_replica_loss(replicas: Any) -> None:
    """SIGKILL the server while an AsyncClient has unary calls and a stream going, and start another on the same
    port 1 s later: the calls gathered across the loss are answered (sent again on a fresh channel, one reconnect
    shared), the stream's scenes all come back in order with the forecast an undisturbed call gives (explicit
    seeds), and the counts say what it cost."""
    addr = f"127.0.0.1:{free_port()}"
    first = replicas(addr)
    n = 60

    async def paced() -> Any:
        for k in range(n):
            await asyncio.sleep(0.03)
            yield dict(_shifted(k % 10), seed=1000 + k)

    async def main() -> tuple[list[pc.Forecast], list[pc.Forecast], list[pc.Forecast], dict[str, int]]:
        async with AsyncClient(addr, retry_for=30.0) as c:
            streamed: list[pc.Forecast] = []

            async def stream() -> None:
                async for f in c.predict_stream(paced(), model="linear", num_samples=5, window=8):
                    streamed.append(f)

            streaming = asyncio.create_task(stream())
            while len(streamed) < 10:
                await asyncio.sleep(0.01)
            await asyncio.to_thread(first.kill)
            unary = asyncio.gather(*(c.predict(_shifted(k), model="linear", num_samples=5, seed=k) for k in range(4)))
            await asyncio.sleep(1.0)
            await asyncio.to_thread(replicas, addr)
            gathered = await asyncio.wait_for(unary, 60)
            await asyncio.wait_for(streaming, 60)
            again = [await c.predict(dict(_shifted(k % 10), seed=1000 + k), model="linear", num_samples=5) for k in range(n)]
            return streamed, gathered, again, c.counts

    streamed, gathered, again, counts = asyncio.run(main())
    assert [f.seed for f in gathered] == [0, 1, 2, 3]
    assert len(streamed) == n and [f.seed for f in streamed] == [1000 + k for k in range(n)]
    for k, (f, alone) in enumerate(zip(streamed, again, strict=True)):
        raw = pc.pb.PredictResponse()
        raw.CopyFrom(f.raw)
        assert raw.request_id
        raw.request_id = ""  # the stream's own tag; the rest is the same bytes
        assert raw.SerializeToString() == alone.raw.SerializeToString(), k
    assert counts["reconnects"] >= 1 and counts["retries"] >= 5 and counts["lost"] == 0, counts


def test_a_native_call_retries_until_retry_for_then_raises_lost() -> None:
    async def main() -> tuple[float, dict[str, int]]:
        async with AsyncClient(f"127.0.0.1:{free_port()}", retry_for=0.5) as c:  # nothing listens
            started = time.monotonic()
            with pytest.raises(pc.LostError):
                await c.predict({"frames": walkers(1, 0.0, 2.8)})
            return time.monotonic() - started, c.counts

    took, counts = asyncio.run(main())
    assert 0.4 < took < 5.0 and counts["lost"] == 1, (took, counts)


def test_native_calls_send_the_api_key(tmp_path: Any) -> None:
    """A server with `--api-keys-file`: the AsyncClient's unary calls and stream carry `authorization: Bearer <key>`;
    without the key the server's UNAUTHENTICATED is raised at once (not retried)."""
    keys = tmp_path / "keys"
    keys.write_text("# test\nsecret-key-1\n")
    models = tmp_path / "models"
    models.mkdir()
    server = _Served(str(models), "linear", ("--pool-size", "1", "--api-keys-file", str(keys)))
    try:
        async def main() -> tuple[list[str], list[int], Any, dict[str, int]]:
            async with AsyncClient(server.grpc, api_key="secret-key-1") as c, AsyncClient(server.grpc, retry_for=5.0) as anon:
                names = [m.name for m in await c.models()]
                seeds = [f.seed async for f in c.predict_stream([{**typical(), "seed": s} for s in range(3)], model="linear")]
                seeds.append((await c.predict(typical(), model="linear", seed=9)).seed)
                with pytest.raises(pc.PedcastError) as refused:
                    await anon.predict(typical(), model="linear")
                return names, seeds, refused.value, anon.counts

        names, seeds, refused, counts = asyncio.run(main())
    finally:
        server.stop()
    assert names == ["linear"] and seeds == [0, 1, 2, 9]
    assert refused.code == grpc.StatusCode.UNAUTHENTICATED and counts["retries"] == 0, (refused, counts)


def test_native_calls_over_tls(tmp_path: Any) -> None:
    """A server with `--tls-cert` (a self-signed certificate for 127.0.0.1, made with the openssl command): an
    AsyncClient given it as `root_certificates` gets answers over TLS, unary and streamed."""
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
                    "-keyout", str(key), "-out", str(cert), "-days", "2", "-subj", "/CN=127.0.0.1",
                    "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost"], check=True, capture_output=True, timeout=60)
    models = tmp_path / "models"
    models.mkdir()
    server = _Served(str(models), "linear", ("--pool-size", "1", "--tls-cert", str(cert), "--tls-key", str(key)))
    try:
        async def main() -> tuple[int, list[int]]:
            async with AsyncClient(server.grpc, root_certificates=cert.read_bytes()) as c:
                one = (await c.predict(typical(), model="linear", seed=4)).seed
                return one, [f.seed async for f in c.predict_stream([{**typical(), "seed": s} for s in range(2)], model="linear")]

        one, streamed = asyncio.run(main())
    finally:
        server.stop()
    assert one == 4 and streamed == [0, 1]
