#!/usr/bin/env python3
"""A fleet simulation calling pedcast over gRPC: it lists the models, predicts one scene with Predict, then keeps one
PredictStream open; every tick, N synthetic scenes advance by one 0.4 s step and each sends its last 2.8 s of
history; the tick ends when all N forecasts are back.
Prints ticks/s and the p50/p99 latency of a scene (request sent -> its forecast back) and of a tick.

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
import threading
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

    def request(self, pb, request_id, model, samples, bad=False):
        kinds = {"ped": pb.AGENT_TYPE_PEDESTRIAN, "veh": pb.AGENT_TYPE_VEHICLE}
        frames = []
        for t, agents in self.history:
            frames.append(pb.Frame(t=t, agents=[pb.Agent(id=i, type=kinds[k], x=x, y=y) for i, k, x, y in agents]))
        if bad:  # a broken tracker: an agent at 1e6 m
            frames[-1].agents[0].x = 1e6
        return pb.PredictRequest(request_id=request_id, model=model, num_samples=samples, frames=frames)


def percentile(values, p):
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, max(0, math.ceil(p / 100 * len(s)) - 1))]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--target", default="127.0.0.1:50051", help="host:port of pedcast's gRPC listener")
    ap.add_argument("--scenes", type=int, default=16, help="scenes advanced per tick (N)")
    ap.add_argument("--ticks", type=int, default=50)
    ap.add_argument("--pedestrians", type=int, default=12)
    ap.add_argument("--vehicles", type=int, default=6)
    ap.add_argument("--model", default="", help="empty: the server's default model")
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--bad-every", type=int, default=0, help="make every K-th request invalid (0: none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--proto-dir", default=os.path.join(HERE, "..", "proto"))
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    args = ap.parse_args()

    import grpc

    pb, rpc = load_stubs(os.path.abspath(args.proto_dir))
    rng = random.Random(args.seed)
    scenes = [Scene(rng, args.pedestrians, args.vehicles) for _ in range(args.scenes)]
    channel = grpc.insecure_channel(args.target, options=[("grpc.max_receive_message_length", 64 << 20)])
    grpc.channel_ready_future(channel).result(timeout=30)
    stub = rpc.PredictorStub(channel)
    models = stub.ListModels(pb.ListModelsRequest())
    # one unary Predict before the stream: the same scene format, and a warm-up
    first = stub.Predict(scenes[0].request(pb, "warm-up", args.model, args.samples))

    outbox = queue.Queue()
    sent_at = {}

    def requests():
        while True:
            req = outbox.get()
            if req is None:
                return
            sent_at[req.request_id] = time.perf_counter()
            yield req

    responses = stub.PredictStream(requests())
    scene_ms, tick_ms = [], []
    errors, pedestrians, n = 0, 0, 0
    started = time.perf_counter()
    try:
        for tick in range(args.ticks):
            t_tick = time.perf_counter()
            ids = []
            for k, scene in enumerate(scenes):
                scene.step()
                rid = "t%d-s%d" % (tick, k)
                n += 1
                outbox.put(scene.request(pb, rid, args.model, args.samples, bad=args.bad_every > 0 and n % args.bad_every == 0))
                ids.append(rid)
            for rid in ids:
                resp = next(responses)
                if resp.request_id != rid:
                    sys.exit(f"fleet_sim: answer {resp.request_id} arrived where {rid} was due")
                scene_ms.append((time.perf_counter() - sent_at.pop(rid)) * 1e3)
                if resp.HasField("error"):
                    errors += 1
                else:
                    pedestrians += len(resp.pedestrians)
            tick_ms.append((time.perf_counter() - t_tick) * 1e3)
    finally:
        outbox.put(None)
    elapsed = time.perf_counter() - started
    # the server closes the stream once the requests end
    rest = list(responses)
    summary = {
        "target": args.target,
        "models": [m.name for m in models.models],
        "default_model": models.default_model,
        "warm_up": {"model": first.model, "pedestrians": len(first.pedestrians), "samples": len(first.pedestrians[0].samples) // 24 if first.pedestrians else 0},
        "scenes_per_tick": args.scenes,
        "ticks": args.ticks,
        "responses": len(scene_ms),
        "errors": errors,
        "pedestrians_predicted": pedestrians,
        "extra_responses": len(rest),
        "seconds": round(elapsed, 3),
        "ticks_per_s": round(args.ticks / elapsed, 2),
        "scenes_per_s": round(len(scene_ms) / elapsed, 1),
        "scene_ms_p50": round(percentile(scene_ms, 50), 2),
        "scene_ms_p99": round(percentile(scene_ms, 99), 2),
        "tick_ms_p50": round(percentile(tick_ms, 50), 2),
        "tick_ms_p99": round(percentile(tick_ms, 99), 2),
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print("models: %s (default %s); warm-up Predict: %s, %d pedestrians"
              % (", ".join(summary["models"]), models.default_model, first.model, len(first.pedestrians)))
        print("fleet_sim: %d scenes x %d ticks (%d pedestrians, %d vehicles each) against %s in %.2f s"
              % (args.scenes, args.ticks, args.pedestrians, args.vehicles, args.target, elapsed))
        print("  %.2f ticks/s, %.1f scenes/s, %d errors" % (summary["ticks_per_s"], summary["scenes_per_s"], errors))
        print("  scene latency p50 %.2f ms, p99 %.2f ms" % (summary["scene_ms_p50"], summary["scene_ms_p99"]))
        print("  tick latency  p50 %.2f ms, p99 %.2f ms" % (summary["tick_ms_p50"], summary["tick_ms_p99"]))
    channel.close()


if __name__ == "__main__":
    main()
