#!/usr/bin/env python3
"""A fleet simulation calling pedcast over gRPC: it lists the models, predicts one scene with Predict, then keeps one
PredictStream open; every tick, N synthetic scenes advance by one 0.4 s step and each sends its last 2.8 s of
history; the tick ends when all N forecasts are back.
Prints ticks/s and the p50/p99 latency of a scene (request first sent -> its forecast back) and of a tick.

--target is host:port of pedcast's gRPC listener; when pedcast is deployed behind its load balancer, it is the load
balancer's address.

Surviving a replica loss (done by the client library pedcast_client, clients/python): on UNAVAILABLE (a call's
status, or a stream answer's error) or a broken stream (a transport error: connection reset, GOAWAY, RST_STREAM; or
the stream ending with requests unanswered), it opens a fresh channel (after 50 ms, doubling to 1 s), a new
PredictStream on it, and sends again every request of the tick that had no answer; ListModels and the warm-up
Predict are retried the same way. Other codes are final. Every request carries its own request_id (t<tick>-s<scene>)
and an explicit seed derived from --seed, the tick and the scene, so a resent request gets the same forecast;
answers are matched by request_id, and an answer for a request already answered is counted (duplicates) and
ignored. A request without an answer --retry-for seconds (default 30) after its first send is lost. The summary adds
retries (resends), reconnects, lost and duplicates.

Exit status: 0 after a run, errors or not, unless a request was lost (1); 1 also when the stream fails with a code
that is not retried, or nothing answers at --target at the start (after 30 s); 2 for bad arguments.

The stubs are those of pedcast_client (committed, generated from proto/ by clients/python/generate_stubs.py), which
examples/requirements.txt installs from ./clients/python.

    python3 -m venv .venv-examples && .venv-examples/bin/pip install -r examples/requirements.txt  # from the repo root
    .venv-examples/bin/python examples/fleet_sim.py --target 127.0.0.1:50051 --scenes 16 --ticks 50
"""

import argparse
import json
import math
import os
import random
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
DT = 0.4
OBS = 8


def load_stubs(proto_dir=None):
    """The generated protobuf and gRPC modules (pb, rpc): pedcast_client's, committed and checked against proto/ by
    clients/python/generate_stubs.py. `proto_dir` is not read any more (kept for callers such as
    docker/deploy-test.py)."""
    import pedcast_client

    return pedcast_client.pb, pedcast_client.rpc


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


def seed_of(base, tick, scene):
    """The explicit seed of a request: a resent copy must be answered with the same forecast."""
    return ((base & 0xFFFF) << 48) | ((tick & 0xFFFFFFFF) << 16) | (scene & 0xFFFF)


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


def run_tick(pc, stream, requests, stats):
    """Sends one tick's requests on the stream and collects their answers (in request order, across as many broken
    streams as it takes: the library resends what had no answer); a request lost is counted by the library."""
    t_tick = time.perf_counter()
    sent = {}
    for req in requests:
        sent[stream.send(req)] = time.perf_counter()
    while stream.pending:
        try:
            rid, result = stream.receive()
        except pc.LostError:
            continue  # counted in the client's counts; the tick goes on with the others
        except pc.PedcastError as e:
            sys.exit(f"fleet_sim: the stream failed: {e.code}: {e.message}")
        stats.scene_ms.append((time.perf_counter() - sent[rid]) * 1e3)
        if isinstance(result, pc.PedcastError):
            stats.errors += 1
        else:
            stats.pedestrians += len(result.ids)
    stats.tick_ms.append((time.perf_counter() - t_tick) * 1e3)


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
    ap.add_argument("--proto-dir", default=os.path.join(HERE, "..", "proto"), help="not read: the stubs are pedcast_client's (kept for old command lines)")
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    args = ap.parse_args()

    import pedcast_client as pc

    pb, _ = load_stubs()
    rng = random.Random(args.seed)
    scenes = [Scene(rng, args.pedestrians, args.vehicles) for _ in range(args.scenes)]
    client = pc.Client(args.target, retry_for=args.retry_for, timeout=None)
    try:
        models = client.models()
        # one unary Predict before the stream: the same scene format, and a warm-up
        first = client.predict(scenes[0].request(pb, "warm-up", seed_of(args.seed, 0xFFFFFFFF, 0), args.model, args.samples))
    except pc.LostError as e:
        sys.exit(f"fleet_sim: lost after retrying for {args.retry_for} s: {e}")
    except pc.PedcastError as e:
        sys.exit(f"fleet_sim: {e}")

    stats = Stats()
    n = 0
    stream = client.stream()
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
        run_tick(pc, stream, requests, stats)
    elapsed = time.perf_counter() - started
    rest = stream.close()
    c = client.counts
    summary = {
        "target": args.target,
        "models": [m.name for m in models],
        "default_model": client.default_model,
        "warm_up": {"model": first.model, "pedestrians": len(first.ids), "samples": first.samples.shape[1]},
        "scenes_per_tick": args.scenes,
        "ticks": args.ticks,
        "responses": len(stats.scene_ms),
        "errors": stats.errors,
        "pedestrians_predicted": stats.pedestrians,
        "extra_responses": rest,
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
              % (", ".join(summary["models"]), client.default_model, first.model, len(first.ids)))
        print("fleet_sim: %d scenes x %d ticks (%d pedestrians, %d vehicles each) against %s in %.2f s"
              % (args.scenes, args.ticks, args.pedestrians, args.vehicles, args.target, elapsed))
        print("  %.2f ticks/s, %.1f scenes/s, %d errors" % (summary["ticks_per_s"], summary["scenes_per_s"], stats.errors))
        print("  scene latency p50 %.2f ms, p99 %.2f ms" % (summary["scene_ms_p50"], summary["scene_ms_p99"]))
        print("  tick latency  p50 %.2f ms, p99 %.2f ms" % (summary["tick_ms_p50"], summary["tick_ms_p99"]))
        print("  %d retries, %d reconnects, %d lost, %d duplicate answers" % (c["retries"], c["reconnects"], c["lost"], c["duplicates"]))
    client.close()
    sys.exit(1 if c["lost"] else 0)


if __name__ == "__main__":
    main()
