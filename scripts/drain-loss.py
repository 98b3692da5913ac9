#!/usr/bin/env python3
"""Keep-alive clients across a SIGTERM: do requests that were sent get an answer?

Each thread POSTs the same scene again and again on one persistent http.client connection until the server
refuses new connections. Like requests/urllib3, it honours `Connection: close` and does not reuse a connection the
server has already closed (readable while idle means EOF). After
--signal-after-s the script sends SIGTERM to --pid. A request counts as lost when it was sent (the connection was
open and the request written) but no answer came; a refused connection after the listener closed is not a loss.
Prints one JSON object. Standard library only.

    python3 scripts/drain-loss.py --url http://127.0.0.1:8080/v1/predict --pid $(pidof pedcast) --threads 8
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import select
import signal
import sys
import threading
import time
import urllib.parse


def scene() -> bytes:
    here = os.path.dirname(os.path.abspath(__file__))
    with open(os.path.join(here, "..", "examples", "typical.json"), "rb") as f:
        return f.read()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--url", required=True)
    ap.add_argument("--pid", type=int, required=True)
    ap.add_argument("--threads", type=int, default=8)
    ap.add_argument("--signal-after-s", type=float, default=1.0)
    ap.add_argument("--limit-s", type=float, default=60.0, help="give up after this long")
    ap.add_argument("--pause-s", type=float, default=0.0, help="each thread's pause between requests (an idle keep-alive connection)")
    args = ap.parse_args()
    url = urllib.parse.urlsplit(args.url)
    body = scene()
    lock = threading.Lock()
    counts = {"sent": 0, "answered": 0, "answered_after_signal": 0, "lost": 0, "refused": 0, "statuses": {}}
    losses: list[str] = []
    signalled = threading.Event()
    started = time.monotonic()
    signal_at = [0.0]

    def since_signal() -> str:
        return f"{time.monotonic() - signal_at[0]:+.3f} s from SIGTERM" if signalled.is_set() else "before SIGTERM"

    def worker() -> None:
        conn = http.client.HTTPConnection(url.hostname, url.port, timeout=30)
        uses = 0
        while time.monotonic() - started < args.limit_s:
            if conn.sock is not None and select.select([conn.sock], [], [], 0)[0]:
                conn.close()
            try:
                if conn.sock is None:
                    conn.connect()
                    uses = 0
            except ConnectionRefusedError:
                with lock:
                    counts["refused"] += 1
                return
            try:
                conn.request("POST", url.path, body=body, headers={"Content-Type": "application/json"})
            except OSError as e:
                # The connection broke while the request was being written: it may or may not have been read.
                with lock:
                    counts["lost"] += 1
                    losses.append(f"while sending ({since_signal()}, request {uses + 1} on its connection): {e!r}")
                conn.close()
                continue
            uses += 1
            with lock:
                counts["sent"] += 1
            try:
                resp = conn.getresponse()
                resp.read()
            except (OSError, http.client.HTTPException) as e:
                with lock:
                    counts["lost"] += 1
                    losses.append(f"no answer ({since_signal()}, request {uses + 1} on its connection): {e!r}")
                conn.close()
                continue
            with lock:
                counts["answered"] += 1
                counts["answered_after_signal"] += signalled.is_set()
                counts["statuses"][str(resp.status)] = counts["statuses"].get(str(resp.status), 0) + 1
            if resp.will_close:
                conn.close()
            time.sleep(args.pause_s)

    threads = [threading.Thread(target=worker) for _ in range(args.threads)]
    for t in threads:
        t.start()
    time.sleep(args.signal_after_s)
    os.kill(args.pid, signal.SIGTERM)
    signal_at[0] = time.monotonic()
    signalled.set()
    for t in threads:
        t.join()
    counts["losses"] = losses[:10]
    json.dump(counts, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
