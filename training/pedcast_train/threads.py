"""Where a large scene's time goes on one thread and on several (issue 10, part 5: a lone crowded request).

    python -m pedcast_train.threads ../models/si-pvi-conv.onnx --scene crowded --threads 2

Times one scene (B = 1) under four sessions, interleaved round-robin so that a shared machine's load falls on all
alike: one thread (how the service runs every scene under load), `--threads` intra-op threads with spinning off
(how the service's parallel session runs a large scene when the cores are idle), the same with spinning on (ONNX
Runtime's default), and `--threads` inter-op threads (independent nodes at once, e.g. the column blocks of
chunking.py) with one intra-op thread. Then, from ONNX Runtime's own profile of `--profile-runs` runs per
session, the time per operator type, so that the operators that do not get faster with threads can be named (a
node's time includes its subgraphs': an If's includes the blocks inside it). Run it on idle cores: with other work
on them, the threaded sessions measure the contention, not the graph.
"""
from __future__ import annotations

import argparse
import json
import tempfile
from collections import defaultdict
from pathlib import Path

import onnxruntime as ort

from .rawcost import feeds_for, median_us, noise_dim, scene_feeds, session


def op_times(sess: ort.InferenceSession, feeds: dict, runs: int) -> dict[str, float]:
    """µs per run by operator type, from ONNX Runtime's profile of `runs` runs (after one warm-up run)."""
    feeds = feeds_for(sess, feeds)
    sess.run(["pred"], feeds)
    for _ in range(runs):
        sess.run(["pred"], feeds)
    events = json.loads(Path(sess.end_profiling()).read_text())
    totals: dict[str, float] = defaultdict(float)
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            totals[e["args"]["op_name"]] += e["dur"] / (runs + 1)
    return dict(totals)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path)
    p.add_argument("--scene", default="crowded", help="typical, crowded, or a request file")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=40)
    p.add_argument("--budget", type=float, default=20.0, help="seconds per session for the timing, at most (about)")
    p.add_argument("--profile-runs", type=int, default=5)
    args = p.parse_args(argv)
    variants = {"1 thread": (1, False, False), f"{args.threads} threads, spinning off": (args.threads, False, False),
                f"{args.threads} threads, spinning on": (args.threads, True, False),
                f"{args.threads} inter-op threads, spinning off": (args.threads, False, True)}
    sessions = {label: session(args.file, threads=t, spinning=s, inter_op=i) for label, (t, s, i) in variants.items()}
    feeds = scene_feeds(args.scene, noise_dim(next(iter(sessions.values()))))
    times = median_us({label: (sess, feeds) for label, sess in sessions.items()}, args.repeats, args.budget)
    one = times["1 thread"]
    print(f"{args.file.name}, scene {args.scene}: median µs per run (ratio to one thread)")
    print("| session | µs | ratio |\n|---|---|---|")
    for label, us in times.items():
        print(f"| {label} | {us:.0f} | {us / one:.2f} |")
    with tempfile.TemporaryDirectory() as tmp:
        profiles = {label: op_times(session(args.file, threads=t, spinning=s, inter_op=i,
                                            profile_prefix=f"{tmp}/t{t}-spin{int(s)}-inter{int(i)}"),
                                    feeds, args.profile_runs)
                    for label, (t, s, i) in variants.items()}
    ops = sorted(profiles["1 thread"], key=lambda op: -profiles["1 thread"][op])
    labels = list(variants)
    print("\nONNX Runtime's profile: µs per run in each operator type (kernel time; ratio to one thread)")
    print("| operator | " + " | ".join(labels) + " |\n|---|" + "---|" * len(labels))
    for op in ops + ["all"]:
        cells = []
        for label in labels:
            us = sum(profiles[label].values()) if op == "all" else profiles[label].get(op, 0.0)
            base = sum(profiles["1 thread"].values()) if op == "all" else profiles["1 thread"][op]
            cells.append(f"{us:.0f} ({us / base:.2f})" if base else f"{us:.0f}")
        print(f"| {op} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
