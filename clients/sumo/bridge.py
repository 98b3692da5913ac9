"""SUMO as a pedcast client (issue 29, part 2): a signalised four-arm crossing simulated by SUMO through libsumo,
streamed into one pedcast Session.

The network is built at run time by netconvert, into a temporary folder, from the sources kept beside this file
(crossing.nod.xml, crossing.edg.xml: a centre node with a traffic light, four arms 100 m long, one lane each way;
`--sidewalks.guess --crossings.guess` adds the sidewalks and the zebra crossings); crossing.rou.xml holds the person
and vehicle flows (every arm to every other arm, Poisson arrivals: about 100 pedestrians and 25 vehicles at once).
SUMO steps at 0.1 s. After `--warmup-s` simulated seconds (not streamed: the crossing fills up), every step's
pedestrians and vehicles go to pedcast as one frame of one scene in one Session tick, and every 4th step (0.4 s)
asks a forecast. At the end the session's online scores (SessionStats: each pedestrian's forecast scored against
where SUMO then walked it) are asked and printed with ticks/s (wall), the latency from a forecast's tick being
sent to its answer (p50, p99), the pedestrians and vehicles present, and the request bytes sent per tick (every
SessionRequest's encoded size, the open and the stats request included, over the ticks). Frames go as the client
sends them by default, each a CompactFrame against the scene's roster where that is smaller; `--full-frames` sends
them in full, for a comparison (the forecasts' bytes are the same: `forecasts_sha256` in the JSON line).

    make venv-sumo     # .venv-sumo: Debian's python3 (it sees libsumo), pedcast_client, grpcio
    .venv-sumo/bin/python clients/sumo/bridge.py --target 127.0.0.1:50051 --seconds 60

`--json` prints one JSON line instead. Exit status: 0, or 1 when a forecast was answered with an error or the
session broke, 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import deque
from pathlib import Path

HERE = Path(__file__).resolve().parent
STEP_S = 0.1
FORECAST_EVERY = 4  # steps: a forecast every 0.4 s, the models' step
SCENE = "sumo-crossing"
# The flows of crossing.rou.xml end at 3600 s: personFlows are expanded when loaded, so an endless flow would load
# every future person at the start.
FLOWS_END_S = 3600.0

# Debian's sumo puts its data (the XML schemas, the type maps) in /usr/share/sumo; netconvert and libsumo look for
# them through SUMO_HOME.
os.environ.setdefault("SUMO_HOME", "/usr/share/sumo")


def build_net(workdir: Path) -> Path:
    """crossing.net.xml in workdir, by netconvert from the committed node and edge files."""
    netconvert = shutil.which("netconvert") or str(Path(os.environ["SUMO_HOME"]) / "bin" / "netconvert")
    net = workdir / "crossing.net.xml"
    cmd = [
        netconvert,
        "--node-files", str(HERE / "crossing.nod.xml"),
        "--edge-files", str(HERE / "crossing.edg.xml"),
        "--sidewalks.guess", "true",
        "--crossings.guess", "true",
        # The centre stays at (0, 0): positions read as metres from the crossing's middle.
        "--offset.disable-normalization", "true",
        "--no-warnings", "true",
        "--output-file", str(net),
    ]
    proc = subprocess.run(cmd, check=False, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"netconvert failed ({proc.returncode}): {proc.stderr.strip() or proc.stdout.strip()}")
    return net


class Crossing:
    """The SUMO simulation, stepped by hand. Pedestrians come from a context subscription around the centre
    junction (person.getIDList also walks every person loaded but not yet departed: milliseconds a step);
    vehicles from vehicle.getIDList."""

    def __init__(self, net: Path, seed: int):
        try:
            import libsumo
            from traci import constants as tc
        except ImportError as e:
            raise SystemExit(
                f"{e}: libsumo comes with Debian's sumo package for Debian's /usr/bin/python3; run this with "
                ".venv-sumo/bin/python (make venv-sumo)"
            ) from e
        self.sumo = libsumo
        libsumo.start([
            "sumo",
            "--net-file", str(net),
            "--route-files", str(HERE / "crossing.rou.xml"),
            "--step-length", str(STEP_S),
            "--seed", str(seed),
            "--no-step-log", "true",
            "--no-warnings", "true",
        ])
        libsumo.junction.subscribeContext("C", tc.CMD_GET_PERSON_VARIABLE, 1000.0, [tc.VAR_POSITION])
        self.var_position = tc.VAR_POSITION

    def step(self) -> None:
        self.sumo.simulationStep()

    def time(self) -> float:
        return self.sumo.simulation.getTime()

    def agents(self) -> tuple[list[tuple[str, float, float]], list[tuple[str, float, float]]]:
        persons = self.sumo.junction.getContextSubscriptionResults("C") or {}
        peds = [(pid, v[self.var_position][0], v[self.var_position][1]) for pid, v in persons.items()]
        vehicle = self.sumo.vehicle
        vehs = [(vid, *vehicle.getPosition(vid)) for vid in vehicle.getIDList()]
        return peds, vehs

    def close(self) -> None:
        self.sumo.close()


def frame(t: float, peds, vehs) -> dict:
    """One frame in the REST JSON shape the client library takes."""
    agents = [{"id": i, "type": "pedestrian", "x": x, "y": y} for i, x, y in peds]
    agents += [{"id": i, "type": "vehicle", "x": x, "y": y} for i, x, y in vehs]
    return {"t": round(t, 6), "agents": agents}


def percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    s = sorted(values)
    return s[min(len(s) - 1, max(0, math.ceil(q / 100.0 * len(s)) - 1))]


def mean(values) -> float | None:
    values = list(values)
    return sum(values) / len(values) if values else None


def scores_of(stats) -> list[dict]:
    """pedcast_client.SessionStats as plain data, one entry per model."""
    return [{
        "model": m.model,
        "scored": int(m.scored),
        "unscored": {k: int(v) for k, v in sorted(m.unscored.items())},
        "min_ade": float(m.min_ade),
        "min_fde": float(m.min_fde),
        "mean_ade": float(m.mean_ade),
        "miss_rate": float(m.miss_rate),
        "coverage_90": float(m.coverage_90),
    } for m in stats.models.values()]


def run(args) -> dict:
    total_s = args.warmup_s + args.seconds
    if total_s > FLOWS_END_S:
        raise SystemExit(f"--warmup-s + --seconds is {total_s:g} s: the flows of crossing.rou.xml end at {FLOWS_END_S:g} s")
    steps = round(args.seconds / STEP_S)
    with tempfile.TemporaryDirectory(prefix="pedcast-sumo-") as tmp:
        net = build_net(Path(tmp))
        sim = Crossing(net, args.seed)
        try:
            for _ in range(round(args.warmup_s / STEP_S)):
                sim.step()
            return stream(args, sim, steps)
        finally:
            sim.close()


def stream(args, sim: Crossing, steps: int) -> dict:
    """Steps the simulation and streams it. Ticks are pipelined (Session.send_tick, collect): the simulation steps
    on while the server forecasts, with at most --max-outstanding forecasts unanswered; each step polls the oldest
    (collect with timeout 0), so a forecast's latency is the time from its tick being sent to the step that found
    it answered (a resolution of one step's wall time, a few ms)."""
    from pedcast_client import Client

    counts = {"forecast": 0, "warming_up": 0, "error": 0, "ended": 0, "none": 0}
    errors: list[str] = []
    latencies_ms: list[float] = []
    n_peds: list[int] = []
    n_vehs: list[int] = []
    sim_s0 = sim.time()
    outstanding: deque[tuple[int, float]] = deque()  # (ticket, sent at)
    digest = hashlib.sha256()  # of the forecasts' bytes, in tick order: the same with --full-frames

    def take(answers: dict, sent: float) -> None:
        for a in answers.values():
            counts[a.kind] += 1
            if a.kind == "forecast":
                latencies_ms.append((time.perf_counter() - sent) * 1000.0)
                digest.update(a.forecast.raw.SerializeToString())
            elif a.kind == "error":
                errors.append(f"{a.scene_id} t={a.t}: {a.error}")

    def poll(block: bool) -> None:
        while outstanding:
            ticket, sent = outstanding[0]
            try:
                answers = session.collect(ticket, timeout=None if block else 0.0)
            except TimeoutError:
                return
            outstanding.popleft()
            take(answers, sent)
            block = block and len(outstanding) >= args.max_outstanding

    with (Client(args.target, retry_for=args.retry_for) as client,
          client.session(model=args.model, num_samples=args.num_samples, seed=args.seed, compact=not args.full_frames) as session):
        started = time.perf_counter()
        for k in range(steps):
            sim.step()
            peds, vehs = sim.agents()
            n_peds.append(len(peds))
            n_vehs.append(len(vehs))
            ask = (k + 1) % FORECAST_EVERY == 0
            ticket = session.send_tick({SCENE: frame(sim.time(), peds, vehs)}, forecast=ask)
            if ask:
                outstanding.append((ticket, time.perf_counter()))
            else:
                take(session.collect(ticket), time.perf_counter())  # nothing due but a broken frame's error
            poll(block=len(outstanding) >= args.max_outstanding)
        while outstanding:
            poll(block=True)
        wall_s = time.perf_counter() - started
        stats = session.stats()
        model = session.model
        resumes = session.resumes
        sent = (session.bytes_sent, session.compact_frames, session.full_frames, session.roster_resets)
    scores = scores_of(stats)
    return {
        "model": model,
        "seed": args.seed,
        "simulated_s": round(sim.time() - sim_s0, 3),
        "warmup_s": args.warmup_s,
        "ticks": steps,
        "wall_s": round(wall_s, 3),
        "ticks_per_s": round(steps / wall_s, 1) if wall_s > 0 else None,
        "forecasts_asked": steps // FORECAST_EVERY,
        "forecasts": counts["forecast"],
        "warming_up": counts["warming_up"],
        "errors": counts["error"],
        "error_messages": errors[:5],
        "resumes": resumes,
        "frames": "full" if args.full_frames else "compact",
        "bytes_sent": sent[0],
        "bytes_per_tick": round(sent[0] / steps, 1) if steps else None,
        "compact_frames": sent[1],
        "full_frames": sent[2],
        "roster_resets": sent[3],
        "forecasts_sha256": digest.hexdigest(),
        "latency_ms_p50": round(percentile(latencies_ms, 50), 2) if latencies_ms else None,
        "latency_ms_p99": round(percentile(latencies_ms, 99), 2) if latencies_ms else None,
        "pedestrians_mean": round(mean(n_peds), 1) if n_peds else 0.0,
        "pedestrians_max": max(n_peds, default=0),
        "vehicles_mean": round(mean(n_vehs), 1) if n_vehs else 0.0,
        "vehicles_max": max(n_vehs, default=0),
        "pending": int(stats.pending),
        "scores": scores,
    }


def print_human(s: dict) -> None:
    print(f"SUMO crossing -> pedcast session, model {s['model']}, seed {s['seed']}")
    print(f"simulated {s['simulated_s']:g} s (after {s['warmup_s']:g} s warm-up) in {s['wall_s']:.2f} s: "
          f"{s['ticks']} ticks, {s['ticks_per_s']:g} ticks/s")
    print(f"present: pedestrians mean {s['pedestrians_mean']:g}, max {s['pedestrians_max']}; "
          f"vehicles mean {s['vehicles_mean']:g}, max {s['vehicles_max']}")
    print(f"forecasts: {s['forecasts']} answered of {s['forecasts_asked']} asked, {s['warming_up']} warming up, "
          f"{s['errors']} errors; latency p50 {s['latency_ms_p50']} ms, p99 {s['latency_ms_p99']} ms")
    print(f"sent: {s['bytes_sent']} request bytes, {s['bytes_per_tick']:g} a tick ({s['frames']} frames: "
          f"{s['compact_frames']} compact, {s['full_frames']} full, {s['roster_resets']} roster resets)")
    for e in s["error_messages"]:
        print(f"  error: {e}")
    for m in s["scores"]:
        unscored = ", ".join(f"{k} {v}" for k, v in sorted(m["unscored"].items())) or "none"
        print(f"online scores ({m['model']}): {m['scored']} pedestrian forecasts scored, unscored: {unscored}; "
              f"{s['pending']} pending")
        print(f"  min_ade {m['min_ade']:.3f} m, min_fde {m['min_fde']:.3f} m, mean_ade {m['mean_ade']:.3f} m, "
              f"miss_rate {m['miss_rate']:.3f}, coverage_90 {m['coverage_90']:.3f}")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--target", default="127.0.0.1:50051", help="pedcast's gRPC address, host:port")
    p.add_argument("--seconds", type=float, default=60.0, help="simulated seconds streamed (default 60)")
    p.add_argument("--warmup-s", type=float, default=120.0, help="simulated seconds before streaming (default 120)")
    p.add_argument("--model", default=None, help="the session's model (default: the server's default for joint use)")
    p.add_argument("--num-samples", type=int, default=None, help="samples per pedestrian (default: the server's, 20)")
    p.add_argument("--seed", type=int, default=1, help="SUMO's seed and the session's base seed (default 1)")
    p.add_argument("--max-outstanding", type=int, default=2,
                   help="forecasts unanswered before the simulation waits (default 2; 1: one forecast at a time)")
    p.add_argument("--retry-for", type=float, default=30.0, help="seconds to wait for the server to answer")
    p.add_argument("--full-frames", action="store_true",
                   help="send every frame in full (default: a CompactFrame against the scene's roster where smaller)")
    p.add_argument("--json", action="store_true", help="print one JSON line")
    args = p.parse_args(argv)
    if args.seconds <= 0 or args.warmup_s < 0 or args.max_outstanding < 1:
        p.error("--seconds must be > 0, --warmup-s >= 0 and --max-outstanding >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    summary = run(args)
    if args.json:
        print(json.dumps(summary, sort_keys=True))
    else:
        print_human(summary)
    return 1 if summary["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
