#!/usr/bin/env python3
"""A fleet simulation calling pedcast over gRPC: it lists the models, predicts one scene with Predict, then keeps one
PredictStream open; every tick, N synthetic scenes advance by one 0.4 s step and each sends its last 2.8 s of
history; the tick ends when all N forecasts are back.
Prints ticks/s and the p50/p99 latency of a scene (request first sent -> its forecast back) and of a tick.

--target is host:port of pedcast's gRPC listener; when pedcast is deployed behind its load balancer, it is the load
balancer's address.

Surviving a replica loss: on UNAVAILABLE (a call's status, or a stream answer's error) or a broken stream (a
transport error: connection reset, GOAWAY, RST_STREAM; or the stream ending with requests unanswered), it opens a
fresh channel (after 50 ms, doubling to 1 s), a new PredictStream on it, and sends again every request of the tick
that had no answer; ListModels and the warm-up Predict are retried the same way. Other codes are final. Every
request carries its own request_id (t<tick>-s<scene>) and an explicit seed derived from --seed, the tick and the
scene, so a resent request gets the same forecast; answers are matched by request_id, and an answer for a request
already answered is counted (duplicates) and ignored. A request without an answer --retry-for seconds (default 30)
after its first send is lost. The summary adds retries (resends), reconnects, lost and duplicates.

Exit status: 0 after a run, errors or not, unless a request was lost (1); 1 also when the stream fails with a code
that is not retried, or nothing answers at --target at the start (after 30 s); 2 for bad arguments.

The Python stubs are generated at start, from proto/ alone, into a temporary folder (nothing generated is kept).

    python3 -m venv .venv-examples && .venv-examples/bin/pip install -r examples/requirements.txt
    .venv-examples/bin/python examples/fleet_sim.py --target 127.0.0.1:50051 --scenes 16 --ticks 50
"""

import argparse
import atexit
import importlib
import json
import math
import os
import queue
import random
import shutil
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
DT = 0.4
OBS = 8


def load_stubs(proto_dir):
    """Compiles proto/pedcast/v1/predictor.proto (and google/rpc/status.proto) into a temp dir and imports it."""
    from grpc_tools import protoc
    import grpc_tools

    out = tempfile.mkdtemp(prefix="pedcast-stubs-")
    atexit.register(shutil.rmtree, out, True)
    wkt = os.path.join(os.path.dirname(grpc_tools.__file__), "_proto")
    args = ["protoc", f"-I{proto_dir}", f"-I{wkt}", f"--python_out={out}", f"--grpc_python_out={out}",
            "pedcast/v1/predictor.proto", "google/rpc/status.proto"]
    if protoc.main(args) != 0:
        sys.exit(f"fleet_sim: cannot compile the protos of {proto_dir}")
    sys.path.insert(0, out)
    pb = importlib.import_module("pedcast.v1.predictor_pb2")
    rpc = importlib.import_module("pedcast.v1.predictor_pb2_grpc")
    return pb, rpc


class Scene:
    """Pedestrians walking at ~1.3 m/s with a little noise, vehicles driving through at ~8 m/s."""

    def __init__(self, rng, pedestrians, vehicles):
        self.rng = rng
        self.t = 1000.0
        self.agents = []
        for i in range(pedestrians):
            a = rng.uniform(0, 2 * math.pi)
            speed = rng.uniform(1.0, 1.6)
            self.agents.append(["ped-%d" % i, "ped", rng.uniform(-15, 15), rng.uniform(-15, 15), speed * math.cos(a), speed * math.sin(a)])
        for j in range(vehicles):
            self.agents.append(["veh-%d" % j, "veh", rng.uniform(-40, -20), rng.uniform(-8, 8), rng.uniform(6, 10), 0.0])
        self.history = []
        for _ in range(OBS):
            self.step()

    def step(self):
        self.t = round(self.t + DT, 6)
        frame = []
        for a in self.agents:
            a[2] += a[4] * DT + (self.rng.gauss(0, 0.03) if a[1] == "ped" else 0.0)
            a[3] += a[5] * DT + (self.rng.gauss(0, 0.03) if a[1] == "ped" else 0.0)
            if a[1] == "veh" and a[2] > 40:
                a[2] = -40.0
            frame.append((a[0], a[1], round(a[2], 3), round(a[3], 3)))
        self.history = (self.history + [(self.t, frame)])[-OBS:]

    def request(self, pb, request_id, seed, model, samples, bad=False):
        kinds = {"ped": pb.AGENT_TYPE_PEDESTRIAN, "veh": pb.AGENT_TYPE_VEHICLE}
        frames = []
        for t, agents in self.history:
            frames.append(pb.Frame(t=t, agents=[pb.Agent(id=i, type=kinds[k], x=x, y=y) for i, k, x, y in agents]))
        if bad:  # a broken tracker: an agent at 1e6 m
            frames[-1].agents[0].x = 1e6
        return pb.PredictRequest(request_id=request_id, model=model, num_samples=samples, seed=seed, frames=frames)


BACKOFF_FIRST_S, BACKOFF_MAX_S = 0.05, 1.0
# What grpc-core says when the transport, not the server, ended a call with INTERNAL, UNKNOWN or CANCELLED (a load
# balancer resets the client's stream with RST_STREAM CANCEL when the replica behind it dies).
TRANSPORT_HINTS = ("rst_stream", "goaway", "socket closed", "connection reset", "stream removed", "broken pipe", "connection refused")


def retryable(grpc, err):
    """Whether a failed call may be sent again on a fresh channel: UNAVAILABLE (models loading, draining, no
    replica, connection refused), or INTERNAL/UNKNOWN/CANCELLED from a broken transport (this client never cancels
    its own calls). Other codes are the server's answer."""
    code = err.code()
    if code == grpc.StatusCode.UNAVAILABLE:
        return True
    details = (err.details() or "").lower()
    broken = (grpc.StatusCode.INTERNAL, grpc.StatusCode.UNKNOWN, grpc.StatusCode.CANCELLED)
    return code in broken and any(h in details for h in TRANSPORT_HINTS)


def seed_of(base, tick, scene):
    """The explicit seed of a request: a resent copy must be answered with the same forecast."""
    return ((base & 0xFFFF) << 48) | ((tick & 0xFFFFFFFF) << 16) | (scene & 0xFFFF)


class Lost(Exception):
    """A call retried until its deadline without an answer."""


class Backoff:
    """Doubling waits before reconnect tries: 50 ms, 100 ms, ... 1 s, 1 s, ..."""

    def __init__(self):
        self.next = BACKOFF_FIRST_S

    def wait(self, give_up):
        """Sleeps the next wait, cut short at give_up; False once give_up has passed."""
        left = give_up - time.monotonic()
        if left <= 0:
            return False
        time.sleep(min(self.next, left))
        self.next = min(self.next * 2, BACKOFF_MAX_S)
        return time.monotonic() < give_up


class Conn:
    """A channel to the target, replaced by a fresh one after a failure, and what the retries cost."""

    def __init__(self, grpc, rpc, target, retry_for):
        self.grpc, self.rpc, self.target, self.retry_for = grpc, rpc, target, retry_for
        self.counts = {"retries": 0, "reconnects": 0, "lost": 0, "duplicates": 0}
        self.channel = self.dial()
        grpc.channel_ready_future(self.channel).result(timeout=30)
        self.stub = rpc.PredictorStub(self.channel)

    def dial(self):
        # Keep-alive pings end a connection whose peer vanished without a reset, so a stream on it fails (and is
        # retried) instead of waiting forever.
        options = [("grpc.max_receive_message_length", 64 << 20), ("grpc.keepalive_time_ms", 10000), ("grpc.keepalive_timeout_ms", 5000)]
        return self.grpc.insecure_channel(self.target, options=options)

    def reconnect(self, backoff, give_up):
        """A fresh channel, connected, after the backoff; tried until give_up (False: none came in time). A new
        channel rather than the old one's own reconnection, whose backoff starts at 1 s."""
        while backoff.wait(give_up):
            channel = self.dial()
            try:
                self.grpc.channel_ready_future(channel).result(timeout=max(0.05, min(1.0, give_up - time.monotonic())))
            except self.grpc.FutureTimeoutError:
                channel.close()
                continue
            self.channel.close()
            self.channel, self.stub = channel, self.rpc.PredictorStub(channel)
            self.counts["reconnects"] += 1
            return True
        return False

    def call(self, method, request):
        """A unary call, sent again on a fresh channel after each retryable failure, until answered or
        --retry-for has passed since the first try (then Lost)."""
        give_up = time.monotonic() + self.retry_for
        backoff = Backoff()
        while True:
            try:
                return getattr(self.stub, method)(request)
            except self.grpc.RpcError as e:
                if not retryable(self.grpc, e):
                    raise
                if not self.reconnect(backoff, give_up):
                    self.counts["lost"] += 1
                    raise Lost(f"{method}: {e.code()}: {e.details()}") from e
                self.counts["retries"] += 1


class Stream:
    """One PredictStream on the connection's current channel; grpc's sending thread reads the requests from a
    queue, which None ends."""

    def __init__(self, conn):
        self.outbox = queue.Queue()
        self.responses = conn.stub.PredictStream(self._requests())

    def _requests(self):
        while True:
            req = self.outbox.get()
            if req is None:
                return
            yield req

    def send(self, req):
        self.outbox.put(req)

    def close(self):
        self.outbox.put(None)


class Tick:
    """The requests of one tick not answered yet (request_id -> (request, first sent), in send order)."""

    def __init__(self):
        self.outstanding = {}

    def send(self, stream, req):
        self.outstanding[req.request_id] = (req, time.perf_counter())
        stream.send(req)

    def expire(self, retry_for, counts):
        """Drops (as lost) the requests first sent more than retry_for ago; returns the last one's deadline."""
        now = time.perf_counter()
        for rid, (_, sent) in list(self.outstanding.items()):
            if now - sent >= retry_for:
                del self.outstanding[rid]
                counts["lost"] += 1
        return max((sent + retry_for for _, sent in self.outstanding.values()), default=now) - now


def next_answer(grpc, stream):
    """The stream's next answer; None when the stream is broken (ended with requests unanswered, or a retryable
    failure); exits on a failure that is not retried."""
    try:
        return next(stream.responses)
    except StopIteration:
        return None
    except grpc.RpcError as e:
        if retryable(grpc, e):
            return None
        sys.exit(f"fleet_sim: the stream failed: {e.code()}: {e.details()}")


def reopen(conn, stream, tick, backoff):
    """After a broken stream: a fresh channel and stream with the tick's unanswered requests sent again, in order.
    Requests whose deadline passes meanwhile are lost; returns None when none is left to send."""
    stream.close()
    while True:
        left = tick.expire(conn.retry_for, conn.counts)
        if not tick.outstanding:
            return None
        if not conn.reconnect(backoff, time.monotonic() + left):
            continue  # the next pass counts them lost
        stream = Stream(conn)
        for req, _ in tick.outstanding.values():
            stream.send(req)
            conn.counts["retries"] += 1
        return stream


def percentile(values, p):
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, max(0, math.ceil(p / 100 * len(s)) - 1))]


class Stats:
    """What the ticks measured."""

    def __init__(self):
        self.scene_ms, self.tick_ms = [], []
        self.errors = self.pedestrians = 0
        # the request_ids answered so far: another answer for one of them is a duplicate
        self.answered = set()


def run_tick(grpc, conn, stream, tick, requests, stats):
    """Sends one tick's requests and collects their answers, matched by request_id, across as many broken streams
    as it takes; returns the stream to go on with (None: open a new one at the next tick)."""
    t_tick = time.perf_counter()
    pending = Tick()
    if stream is None:
        stream = Stream(conn)
    for req in requests:
        pending.send(stream, req)
    backoff = Backoff()
    while pending.outstanding:
        resp = next_answer(grpc, stream)
        if resp is not None and resp.request_id in stats.answered:
            conn.counts["duplicates"] += 1
            continue
        if resp is not None and resp.request_id not in pending.outstanding:
            sys.exit(f"fleet_sim: an answer for {resp.request_id!r}, which tick {tick} did not send")
        if resp is None or resp.error.code == grpc.StatusCode.UNAVAILABLE.value[0]:
            stream = reopen(conn, stream, pending, backoff)
            if stream is None:
                break
            continue
        backoff = Backoff()  # an answer: the next failure starts the backoff over
        _, sent = pending.outstanding.pop(resp.request_id)
        stats.answered.add(resp.request_id)
        stats.scene_ms.append((time.perf_counter() - sent) * 1e3)
        if resp.HasField("error"):
            stats.errors += 1
        else:
            stats.pedestrians += len(resp.pedestrians)
    stats.tick_ms.append((time.perf_counter() - t_tick) * 1e3)
    return stream


def finish(grpc, stream):
    """Ends the last stream; returns the answers that came after the last tick's (none are due: the server
    closes the stream once the requests end)."""
    if stream is None:
        return []
    stream.close()
    try:
        return list(stream.responses)
    except grpc.RpcError:
        return []


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--target", default="127.0.0.1:50051", help="host:port of pedcast's gRPC listener, or of the load balancer in front of it")
    ap.add_argument("--scenes", type=int, default=16, help="scenes advanced per tick (N)")
    ap.add_argument("--ticks", type=int, default=50)
    ap.add_argument("--tick-every", type=float, default=0.0, help="start a tick every this many seconds (0: each as soon as the last is done)")
    ap.add_argument("--pedestrians", type=int, default=12)
    ap.add_argument("--vehicles", type=int, default=6)
    ap.add_argument("--model", default="", help="empty: the server's default model")
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--bad-every", type=int, default=0, help="make every K-th request invalid (0: none)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the scenes, and of the requests' seeds")
    ap.add_argument("--retry-for", type=float, default=30.0, help="seconds a request is retried from its first send before it is lost")
    ap.add_argument("--proto-dir", default=os.path.join(HERE, "..", "proto"))
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    args = ap.parse_args()

    import grpc

    pb, rpc = load_stubs(os.path.abspath(args.proto_dir))
    rng = random.Random(args.seed)
    scenes = [Scene(rng, args.pedestrians, args.vehicles) for _ in range(args.scenes)]
    conn = Conn(grpc, rpc, args.target, args.retry_for)
    try:
        models = conn.call("ListModels", pb.ListModelsRequest())
        # one unary Predict before the stream: the same scene format, and a warm-up
        first = conn.call("Predict", scenes[0].request(pb, "warm-up", seed_of(args.seed, 0xFFFFFFFF, 0), args.model, args.samples))
    except Lost as e:
        sys.exit(f"fleet_sim: lost after retrying for {args.retry_for} s: {e}")

    stats = Stats()
    n = 0
    stream = None
    started = time.perf_counter()
    for tick in range(args.ticks):
        if args.tick_every > 0:
            time.sleep(max(0.0, started + tick * args.tick_every - time.perf_counter()))
        requests = []
        for k, scene in enumerate(scenes):
            scene.step()
            n += 1
            bad = args.bad_every > 0 and n % args.bad_every == 0
            requests.append(scene.request(pb, "t%d-s%d" % (tick, k), seed_of(args.seed, tick, k), args.model, args.samples, bad=bad))
        stream = run_tick(grpc, conn, stream, tick, requests, stats)
    elapsed = time.perf_counter() - started
    rest = finish(grpc, stream)
    c = conn.counts
    summary = {
        "target": args.target,
        "models": [m.name for m in models.models],
        "default_model": models.default_model,
        "warm_up": {"model": first.model, "pedestrians": len(first.pedestrians), "samples": len(first.pedestrians[0].samples) // 24 if first.pedestrians else 0},
        "scenes_per_tick": args.scenes,
        "ticks": args.ticks,
        "responses": len(stats.scene_ms),
        "errors": stats.errors,
        "pedestrians_predicted": stats.pedestrians,
        "extra_responses": len(rest),
        "retries": c["retries"],
        "reconnects": c["reconnects"],
        "lost": c["lost"],
        "duplicates": c["duplicates"],
        "seconds": round(elapsed, 3),
        "ticks_per_s": round(args.ticks / elapsed, 2),
        "scenes_per_s": round(len(stats.scene_ms) / elapsed, 1),
        "scene_ms_p50": round(percentile(stats.scene_ms, 50), 2),
        "scene_ms_p99": round(percentile(stats.scene_ms, 99), 2),
        "tick_ms_p50": round(percentile(stats.tick_ms, 50), 2),
        "tick_ms_p99": round(percentile(stats.tick_ms, 99), 2),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print("models: %s (default %s); warm-up Predict: %s, %d pedestrians"
              % (", ".join(summary["models"]), models.default_model, first.model, len(first.pedestrians)))
        print("fleet_sim: %d scenes x %d ticks (%d pedestrians, %d vehicles each) against %s in %.2f s"
              % (args.scenes, args.ticks, args.pedestrians, args.vehicles, args.target, elapsed))
        print("  %.2f ticks/s, %.1f scenes/s, %d errors" % (summary["ticks_per_s"], summary["scenes_per_s"], stats.errors))
        print("  scene latency p50 %.2f ms, p99 %.2f ms" % (summary["scene_ms_p50"], summary["scene_ms_p99"]))
        print("  tick latency  p50 %.2f ms, p99 %.2f ms" % (summary["tick_ms_p50"], summary["tick_ms_p99"]))
        print("  %d retries, %d reconnects, %d lost, %d duplicate answers" % (c["retries"], c["reconnects"], c["lost"], c["duplicates"]))
    conn.channel.close()
    sys.exit(1 if c["lost"] else 0)


if __name__ == "__main__":
    main()
