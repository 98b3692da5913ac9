#!/usr/bin/env python3
"""RSS of a pedcast server while one scene is sent to every loaded model in turn (docs/operations.md, "Memory").

    python3 scripts/memory-probe.py SCENE.json [--bin target/release/pedcast] [-- SERVE FLAGS...]

Starts `pedcast serve` on free loopback ports with the given flags, sends SCENE (seed 1) to each model of
GET /v1/models one after the other, and prints the server's RSS after each answer and 3 s after the last.
"""

import argparse
import json
import re
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("--bin", default="target/release/pedcast")
    argv = sys.argv[1:]
    flags = argv[argv.index("--") + 1 :] if "--" in argv else []
    a = ap.parse_args(argv[: argv.index("--")] if "--" in argv else argv)
    http, grpc = free_port(), free_port()
    server = subprocess.Popen(
        [a.bin, "serve", "--http-addr", f"127.0.0.1:{http}", "--grpc-addr", f"127.0.0.1:{grpc}", *flags],
        stderr=subprocess.PIPE,
        text=True,
    )
    assert server.stderr is not None
    for line in server.stderr:
        if "listening on http://" in line:
            break
    base = f"http://127.0.0.1:{http}"

    def rss_mb() -> int:
        status = open(f"/proc/{server.pid}/status").read()
        return int(re.search(r"VmRSS:\s+(\d+)", status).group(1)) // 1024

    scene = json.load(open(a.scene))
    models = [m["name"] for m in json.load(urllib.request.urlopen(f"{base}/v1/models"))["models"]]
    print(f"idle: {rss_mb()} MB", flush=True)
    for model in models:
        scene["model"], scene["seed"] = model, 1
        req = urllib.request.Request(f"{base}/v1/predict", data=json.dumps(scene).encode(), headers={"content-type": "application/json"})
        started = time.time()
        try:
            with urllib.request.urlopen(req, timeout=600) as r:
                status = r.status
                r.read()
        except urllib.error.HTTPError as e:
            status = e.code
        print(f"{model:18s} {status} {time.time() - started:6.2f} s  RSS {rss_mb()} MB", flush=True)
    time.sleep(3)
    print(f"3 s later: {rss_mb()} MB")
    server.terminate()
    server.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
