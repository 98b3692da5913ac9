#!/usr/bin/env python3
"""`make deploy-test`: the shipped image and compose stack, run for real on loopback ports.

1. One container of pedcast:latest (read-only root filesystem, no capabilities): it becomes ready; its REST and
   gRPC answers equal, byte for byte, those of the host's release binary for the same scene, model and seed (every
   shipped model); it runs as uid 10001 with no effective capabilities and cannot write its root filesystem; its
   HEALTHCHECK reports healthy; the image is at most 200 MB; `stop` exits it 0 within the drain timeout. wrk
   measures its REST throughput directly.
2. docker/compose.yaml (3 replicas behind HAProxy, and nginx beside it): REST load (wrk) and gRPC load
   (examples/grpc_load, unary, and examples/fleet_sim.py, streams) through HAProxy for LOAD_S seconds. While all 3
   are up, each replica gets at least 20% of what HAProxy sent (its stats, per server); then one replica is killed
   with SIGKILL (its restart policy starts it again, and it must rejoin), later replicas are rolled ROLLS times
   (SIGTERM, drain, start again; each must exit 0 and rejoin). 0 failed REST requests, 0 lost gRPC predictions;
   retries are counted and reported. Beside them, from just after the SIGKILL to the end, a grpc_load that never
   retries (--retry-for 0) goes through a HAProxy frontend with no health checks at all: a plain load balancer and
   a plain client must see no failure either, through the killed replica's restart and the rolls (a replica takes
   no call before its models are loaded). And from once the killed replica is back (a call in flight at a SIGKILL
   is lost without a retry somewhere) to the end, through the rolls, REST (wrk) and gRPC (grpc_load, 4 clients,
   --retry-for 0) go through nginx: passive, one upstream connection per call, retrying only what it can, with
   clients that never retry. 0 failed calls there too: a graceful drain loses nothing. A simulation's Session
   (examples/fleet_session, 8 scenes at 10 Hz) runs through HAProxy from the start and another through nginx with
   the nginx clients: each resumes on another replica when its replica is killed or drained, loses no forecast,
   and answers exactly what an undisturbed run of the same session (afterwards, all replicas up) answers.

Prints every figure and writes them to target/deploy-test/summary.json. Run from the repository root, with the
image built (`make image`) and the debug grpc_load example built; the Makefile target does both.
"""

import csv
import importlib.util
import io
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IMAGE = os.environ.get("IMAGE", "pedcast:latest")
# A project name of this run's own (containers, network, volumes): a second run beside this one, or what a run cut
# off left behind, is another project.
PROJECT = f"pedcast-deploytest-{os.getpid()}"
ROLLS = int(os.environ.get("ROLLS", "5"))
# The load must outlast the SIGKILL's rejoin and the rolls, and how long those take follows the machine: a fixed
# 140 s was outlasted by the rolls in the CI run of bcae864, on a machine slower than this one, where they took
# about 95 s. So unless LOAD_S is given, it is set from how long the lone container took to be ready (load_seconds).
LOAD_S = float(os.environ.get("LOAD_S", "140"))
LOAD_S_GIVEN = "LOAD_S" in os.environ
MAX_IMAGE_MB = 200
SEED = 7
with open(os.path.join(ROOT, "scripts/ort-version")) as _f:
    ORT_VERSION = _f.read().strip()
OUT = os.path.join(ROOT, "target/deploy-test")
failures = []
summary = {}


def log(msg):
    print(f"[deploy-test {time.strftime('%H:%M:%S')}] {msg}", flush=True)


def check(ok, what):
    log(("ok    " if ok else "FAIL  ") + what)
    if not ok:
        failures.append(what)
    return ok


def engine_settings():
    """ENGINE, CONTAINERS_CONF and the compose command, as docker/engine.sh picks them."""
    script = 'source docker/engine.sh && printf "%s\\n%s\\n%s\\n" "$ENGINE" "${CONTAINERS_CONF:-}" "${COMPOSE[*]}"'
    out = subprocess.run(["bash", "-c", script], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    engine, conf, compose = (out.split("\n") + ["", "", ""])[:3]
    if conf:
        os.environ["CONTAINERS_CONF"] = conf
    compose = os.environ.get("PEDCAST_COMPOSE", compose).split()
    if not compose:
        sys.exit("no compose command: install podman-compose (docker/requirements.txt) or docker compose")
    return engine, compose


ENGINE, COMPOSE = engine_settings()


def run(*args, check_rc=True, **kw):
    proc = subprocess.run(list(args), capture_output=True, text=True, check=False, **kw)
    if check_rc and proc.returncode != 0:
        raise RuntimeError(f"{' '.join(args)} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    return proc


def inspect(name, fmt, kind="container"):
    return run(ENGINE, kind, "inspect", "--format", fmt, name).stdout.strip()


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_subnet():
    """A 10.89.X /24 (as compose.yaml's PEDCAST_SUBNET, "10.89.X") that no network of the engine has and no route of
    this machine covers: the stack's fixed replica addresses (for nginx) then clash with nothing, a stale network of
    a run cut off included. Picked at random among the free ones, so that two runs starting at once rarely pick the
    same one (and if they do, the second's `compose up` fails on the subnet, loudly)."""
    import ipaddress
    import random
    taken = []
    for name in run(ENGINE, "network", "ls", "--format", "{{.Name}}").stdout.split():
        info = json.loads(run(ENGINE, "network", "inspect", name).stdout or "[]")
        for net in info:
            subnets = [s.get("subnet") or s.get("Subnet") for s in net.get("subnets") or []]
            subnets += [c.get("Subnet") for c in (net.get("IPAM") or {}).get("Config") or []]
            taken += [ipaddress.ip_network(s, strict=False) for s in subnets if s]
    routes = run("ip", "-o", "route", check_rc=False).stdout.split("\n")
    taken += [ipaddress.ip_network(r.split()[0], strict=False) for r in routes if r and r.split()[0][0].isdigit()]
    free = [f"10.89.{x}" for x in range(1, 255) if not any(ipaddress.ip_network(f"10.89.{x}.0/24").overlaps(t) for t in taken)]
    if not free:
        sys.exit("no free 10.89.X.0/24 subnet for the compose stack: remove stale networks (podman network prune)")
    return random.choice(free)


def http(method, url, body=None, timeout=10):
    req = urllib.request.Request(url, data=body, method=method, headers={"content-type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            return resp.status, resp.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


def wait_until(what, limit_s, ok):
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        try:
            if ok():
                return True
        except OSError:
            pass
        time.sleep(0.2)
    return check(False, f"{what} within {limit_s:.0f} s")


def ready(port):
    return http("GET", f"http://127.0.0.1:{port}/readyz", timeout=2)[0] == 200


def load_fleet_sim():
    spec = importlib.util.spec_from_file_location("fleet_sim", os.path.join(ROOT, "examples/fleet_sim.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def grpc_request(pb, scene, model):
    from google.protobuf import json_format

    frames = [{"t": f["t"], "agents": [{**a, "type": "AGENT_TYPE_" + a["type"].upper()} for a in f["agents"]]} for f in scene["frames"]]
    msg = {"request_id": f"equal-{model}", "model": model, "num_samples": scene.get("num_samples", 20), "seed": SEED, "frames": frames}
    return json_format.ParseDict(msg, pb.PredictRequest())


def answers(http_port, grpc_port, models, scene, pb, rpc):
    """Every model's REST body and serialized gRPC answer for `scene` with SEED."""
    import grpc

    rest, grpc_answers = {}, {}
    channel = grpc.insecure_channel(f"127.0.0.1:{grpc_port}")
    stub = rpc.PredictorStub(channel)
    for model in models:
        body = json.dumps({**scene, "model": model, "seed": SEED}).encode()
        status, answer = http("POST", f"http://127.0.0.1:{http_port}/v1/predict", body)
        rest[model] = (status, answer)
        grpc_answers[model] = stub.Predict(grpc_request(pb, scene, model), timeout=30).SerializeToString(deterministic=True)
    channel.close()
    return rest, grpc_answers


def wrk(url, seconds, connections, body_file):
    """wrk's own figures, as the JSON that docker/wrk-predict.lua's done() prints."""
    env = {**os.environ, "BODY": body_file}
    proc = run("wrk", "-t1", f"-c{connections}", f"-d{seconds:.0f}s", "--timeout", "10s", "-s", os.path.join(ROOT, "docker/wrk-predict.lua"), url, env=env)
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")][-1]
    return json.loads(line)


# --- 1. one container ---------------------------------------------------------------------------------------


def single_container(scene, body_file):
    global LOAD_S
    pb, rpc = load_fleet_sim().load_stubs(os.path.join(ROOT, "proto"))
    size_mb = int(inspect(IMAGE, "{{.Size}}", "image")) / 1e6
    summary["image_mb"] = round(size_mb, 1)
    check(size_mb <= MAX_IMAGE_MB, f"image {IMAGE} is {size_mb:.1f} MB (≤ {MAX_IMAGE_MB} MB)")
    image = json.loads(run(ENGINE, "image", "inspect", IMAGE).stdout)[0]
    config = image["Config"]
    check(config.get("User") == "10001:10001", f"image user {config.get('User')!r} is non-root 10001:10001")
    # docker keeps it in Config, podman beside it
    healthcheck = config.get("Healthcheck") or image.get("Healthcheck") or {}
    check(healthcheck.get("Test", [None])[-1:] == ["probe"], f"image carries the HEALTHCHECK `pedcast probe` ({healthcheck.get('Test')})")
    revision = run("git", "rev-parse", "HEAD", cwd=ROOT, check_rc=False).stdout.strip() or "unknown"
    check(config.get("Labels", {}).get("org.opencontainers.image.revision") == revision, "image label org.opencontainers.image.revision is HEAD")

    host_http, host_grpc, c_http, c_grpc = free_port(), free_port(), free_port(), free_port()
    host = subprocess.Popen(
        [os.path.join(ROOT, "target/release/pedcast"), "serve", "--http-addr", f"127.0.0.1:{host_http}", "--grpc-addr", f"127.0.0.1:{host_grpc}",
         "--models-dir", os.path.join(ROOT, "models"), "--ort-lib", os.path.join(ROOT, f".ort/libonnxruntime.so.{ORT_VERSION}")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    name = f"{PROJECT}-solo"
    run(ENGINE, "rm", "-f", name, check_rc=False)
    try:
        started = time.monotonic()
        run(ENGINE, "run", "-d", "--name", name, "--read-only", "--cap-drop", "ALL", "--security-opt", "no-new-privileges",
            "-p", f"127.0.0.1:{c_http}:8080", "-p", f"127.0.0.1:{c_grpc}:50051", IMAGE)
        if not wait_until("the container ready", 90, lambda: ready(c_http)):
            log(run(ENGINE, "logs", name, check_rc=False).stderr[-3000:])
            return
        summary["container_ready_s"] = round(time.monotonic() - started, 2)
        log(f"container ready {summary['container_ready_s']} s after `{ENGINE} run`")
        if not LOAD_S_GIVEN:
            LOAD_S = load_seconds(summary["container_ready_s"])
        summary["load_s"] = LOAD_S
        log(f"the load through the load balancers will last {LOAD_S:.0f} s (LOAD_S{' as given' if LOAD_S_GIVEN else ', from the ready time'})")
        wait_until("the host binary ready", 90, lambda: ready(host_http))

        models = [m["name"] for m in json.loads(http("GET", f"http://127.0.0.1:{c_http}/v1/models")[1])["models"]]
        mine_rest, mine_grpc = answers(c_http, c_grpc, models, scene, pb, rpc)
        host_rest, host_grpc_answers = answers(host_http, host_grpc, models, scene, pb, rpc)
        for model in models:
            check(mine_rest[model][0] == 200 and mine_rest[model] == host_rest[model], f"REST answer of {model} from the container equals the host binary's byte for byte")
            check(mine_grpc[model] == host_grpc_answers[model], f"gRPC answer of {model} from the container equals the host binary's byte for byte")

        status = run(ENGINE, "exec", name, "cat", "/proc/1/status").stdout
        uid = re.search(r"^Uid:\s+(\d+)", status, re.MULTILINE).group(1)
        cap_eff = re.search(r"^CapEff:\s+(\w+)", status, re.MULTILINE).group(1)
        check(uid == "10001", f"the server runs as uid {uid} (non-root 10001)")
        check(int(cap_eff, 16) == 0, f"the server has no effective capabilities (CapEff {cap_eff})")
        root_mount = [m.split() for m in run(ENGINE, "exec", name, "cat", "/proc/1/mounts").stdout.splitlines() if m.split()[1:2] == ["/"]]
        check(bool(root_mount) and "ro" in root_mount[-1][3].split(","), f"its root filesystem is mounted read-only ({root_mount[-1][3].split(',')[0] if root_mount else 'no / mount'})")
        check(healthy(name), "its HEALTHCHECK (pedcast probe) reports healthy")

        direct = wrk(f"http://127.0.0.1:{c_http}", 10, 8, body_file)
        summary["direct_rest"] = direct
        log(f"REST direct to one container (wrk -c8 10 s): {direct['rps']:.0f} answers/s, p99 {direct['p99_ms']:.1f} ms, errors {direct['errors']}")

        t = time.monotonic()
        run(ENGINE, "stop", "-t", "30", name)
        stop_s = time.monotonic() - t
        code = inspect(name, "{{.State.ExitCode}}")
        summary["container_stop_s"] = round(stop_s, 2)
        check(code == "0" and stop_s < 30, f"`{ENGINE} stop` exits it with status {code} in {stop_s:.2f} s (0, within the 30 s drain timeout)")
    finally:
        run(ENGINE, "rm", "-f", name, check_rc=False)
        host.terminate()
        host.wait(30)


def load_seconds(ready_s):
    """The load's length for a replica that takes `ready_s` to be ready alone. Under the load a rejoin took 2.7 times
    that here (14 s against 5.2 s, 20 models) and a drain 3 s; the 8 s of shares, the SIGKILL's rejoin and the rolls
    get half as much again for a slower or busier machine, and never less than 140 s."""
    return max(140.0, round(1.5 * (10 + (ROLLS + 1) * (3 + 2.7 * ready_s))))


def healthy(name):
    if ENGINE == "podman":
        # No systemd here to run the timed checks: run the image's check now, as podman's timer would.
        return run(ENGINE, "healthcheck", "run", name, check_rc=False).returncode == 0
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if inspect(name, "{{.State.Health.Status}}") == "healthy":
            return True
        time.sleep(1)
    return False


# --- 2. the compose stack -----------------------------------------------------------------------------------


REPLICAS = ["pedcast-1", "pedcast-2", "pedcast-3"]


class Stack:
    def __init__(self):
        self.rest, self.grpc, self.stats, self.grpc_unchecked = free_port(), free_port(), free_port(), free_port()
        self.nginx_rest, self.nginx_grpc = free_port(), free_port()
        self.subnet = free_subnet()
        self.env = {**os.environ, "PEDCAST_SUBNET": self.subnet, "PEDCAST_LB_REST_PORT": str(self.rest), "PEDCAST_LB_GRPC_PORT": str(self.grpc), "PEDCAST_LB_STATS_PORT": str(self.stats),
                    "PEDCAST_LB_GRPC_UNCHECKED_PORT": str(self.grpc_unchecked), "PEDCAST_NGINX_REST_PORT": str(self.nginx_rest),
                    "PEDCAST_NGINX_GRPC_PORT": str(self.nginx_grpc), "PEDCAST_IMAGE": IMAGE}

    def compose(self, *args, check_rc=True):
        return run(*COMPOSE, "-p", PROJECT, "-f", os.path.join(ROOT, "docker/compose.yaml"), *args, env=self.env, check_rc=check_rc)

    def container(self, service):
        """The container of a service, by the compose labels both podman-compose and docker compose set."""
        names = run(ENGINE, "ps", "-a", "--filter", f"label=com.docker.compose.project={PROJECT}", "--filter", f"label=com.docker.compose.service={service}", "--format", "{{.Names}}").stdout.split()
        return names[0]

    def stats_rows(self):
        """HAProxy's stats, one dict per frontend, backend and server row."""
        with urllib.request.urlopen(f"http://127.0.0.1:{self.stats}/stats;csv", timeout=5) as resp:
            text = resp.read().decode().lstrip("# ")
        return list(csv.DictReader(io.StringIO(text)))

    def servers(self):
        """HAProxy's per-server rows: {(backend, server): row}."""
        return {(r["pxname"], r["svname"]): r for r in self.stats_rows() if r["svname"] not in ("FRONTEND", "BACKEND")}

    def backend_rows(self):
        return {r["pxname"]: r for r in self.stats_rows() if r["svname"] == "BACKEND"}

    def up(self, replica):
        rows = self.servers()
        return all(rows[(b, replica)]["status"] == "UP" for b in ("pedcast_rest", "pedcast_grpc"))


def answered(rows):
    """2xx answers per (backend, server) as HAProxy counted them."""
    return {k: int(r["hrsp_2xx"] or 0) for k, r in rows.items()}


def compose_stack(body_file):
    stack = Stack()
    stack.compose("down", "-t", "1", check_rc=False)
    try:
        log(f"compose up ({' '.join(COMPOSE)}), project {PROJECT}, subnet {stack.subnet}.0/24: REST :{stack.rest}, gRPC :{stack.grpc}, HAProxy stats :{stack.stats}; nginx REST :{stack.nginx_rest}, gRPC :{stack.nginx_grpc}")
        stack.compose("up", "-d", "--build")
        if not wait_until("all 3 replicas UP at the load balancer", 120, lambda: all(stack.up(r) for r in REPLICAS)):
            return
        # Side by side with the single container's figure above: the same wrk run, through the LB, nothing else.
        alone = wrk(f"http://127.0.0.1:{stack.rest}", 10, 8, body_file)
        summary["lb_rest_alone"] = alone
        log(f"REST through the LB, 3 replicas, no other load (wrk -c8 10 s): {alone['rps']:.0f} answers/s, p99 {alone['p99_ms']:.1f} ms, errors {alone['errors']}")
        check(alone["non_2xx"] == 0 and sum(alone["errors"].values()) == 0, "REST through the LB with all replicas up: no errors")
        loads = start_loads(stack, body_file)
        time.sleep(1.5)
        before = answered(stack.servers())
        time.sleep(8)
        after = answered(stack.servers())
        for backend in ("pedcast_rest", "pedcast_grpc"):
            sent = {r: after[(backend, r)] - before[(backend, r)] for r in REPLICAS}
            total = sum(sent.values()) or 1
            shares = {r: round(n / total, 3) for r, n in sent.items()}
            summary.setdefault("shares_all_up", {})[backend] = shares
            check(all(s >= 0.2 for s in shares.values()), f"{backend}: with all 3 up, each replica got ≥ 20% of {total} answers: {shares}")

        victim = stack.container("pedcast-2")
        pid = int(inspect(victim, "{{.State.Pid}}"))
        restarts = int(inspect(victim, "{{.RestartCount}}") or 0)
        log(f"SIGKILL pedcast-2 (pid {pid} on this host)")
        killed_at = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        time.sleep(0.2)
        loads["grpc_load_no_retry_unchecked_lb"] = start_plain_client(stack, LOAD_S - (time.monotonic() - loads["started_at"]) - 1)
        wait_until("HAProxy to take the killed replica out", 10, lambda: not stack.up("pedcast-2"))
        if wait_until("the killed replica to be restarted by its restart policy and rejoin", 60,
                      lambda: int(inspect(victim, "{{.RestartCount}}") or 0) > restarts and stack.up("pedcast-2")):
            summary["killed_rejoined_s"] = round(time.monotonic() - killed_at, 2)
            log(f"pedcast-2 restarted and back in the load balancer {summary['killed_rejoined_s']} s after SIGKILL")

        wait_until("nginx to answer", 30, lambda: ready(stack.nginx_rest))
        nginx_s = LOAD_S - (time.monotonic() - loads["started_at"]) - 1
        nginx_until = time.monotonic() + nginx_s
        loads.update(start_nginx_clients(stack, nginx_s, body_file))
        roll(stack, ROLLS)
        check(time.monotonic() < nginx_until, f"the {ROLLS} rolls ended within the load through nginx (raise LOAD_S above {LOAD_S:.0f} if not)")

        results = finish_loads(loads)
        final = stack.servers()
        summary["lb_answers"] = {f"{b}/{s}": n for (b, s), n in answered(final).items()}
        summary["lb_retries"] = {b: {"retries": int(r["wretr"] or 0), "redispatches": int(r["wredis"] or 0)} for b, r in stack.backend_rows().items() if b.startswith("pedcast")}
        report_loads(results)
        undisturbed_sessions(stack, results)
    finally:
        try:
            # HAProxy's log line per request (timers, retries, the server that answered), kept for a look afterwards
            with open(os.path.join(OUT, "lb.log"), "w") as f:
                f.write(run(ENGINE, "logs", stack.container("lb"), check_rc=False).stdout)
            # nginx's upstream errors and warnings (to stderr): a reset after a call was sent shows here
            nginx_log = run(ENGINE, "logs", stack.container("nginx"), check_rc=False).stderr
            with open(os.path.join(OUT, "nginx.log"), "w") as f:
                f.write(nginx_log)
            resets = [ln for ln in nginx_log.splitlines() if "while reading response header from upstream" in ln or "prematurely closed" in ln]
            summary["nginx_upstream_resets"] = len(resets)
            log(f"nginx: {len(resets)} upstream connections reset or closed before their answer (retried or not: see target/deploy-test/nginx.log)")
        except (IndexError, RuntimeError):
            pass
        if failures:
            for service in REPLICAS + ["lb", "nginx"]:
                try:
                    name = stack.container(service)
                    lines = run(ENGINE, "logs", name, check_rc=False).stderr.splitlines()
                    # the access log of every request would bury what matters
                    lines = [ln for ln in lines if "finished processing request" not in ln]
                    if service == "nginx":
                        # a failed connect is retried on another replica: what nginx could not retry is the rest
                        lines = [ln for ln in lines if "while connecting to upstream" not in ln]
                    log(f"--- logs of {name} ---\n" + "\n".join(lines[-30:]))
                except (IndexError, RuntimeError):
                    pass
        stack.compose("down", "-t", "30", check_rc=False)


def wrk_in_thread(url, seconds, connections, body_file, into, key):
    """wrk in a thread of its own: its figures into `into[key]`, or its failure into `into[key + "_error"]`."""

    def run_wrk():
        try:
            into[key] = wrk(url, seconds, connections, body_file)
        except Exception as e:  # noqa: BLE001 - reported as a failure below
            into[key + "_error"] = str(e)

    thread = threading.Thread(target=run_wrk)
    thread.start()
    return thread


def grpc_load(port, seconds, concurrency, *extra):
    """examples/grpc_load, unary, on the typical scene, its JSON figures on stdout."""
    return subprocess.Popen(
        [os.path.join(ROOT, "target/debug/examples/grpc_load"), "--addr", f"http://127.0.0.1:{port}", "--scene", os.path.join(ROOT, "examples/typical.json"),
         "--mode", "unary", "--concurrency", str(concurrency), "--duration", f"{seconds:.0f}", "--warmup", "0", *extra, "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def start_loads(stack, body_file):
    """REST (wrk), gRPC unary (grpc_load) and gRPC streams (fleet_sim.py) through the LB, for LOAD_S seconds."""
    loads = {}
    thread = wrk_in_thread(f"http://127.0.0.1:{stack.rest}", LOAD_S, 8, body_file, loads, "rest")
    unary = grpc_load(stack.grpc, LOAD_S, 4)
    fleet = subprocess.Popen(
        [sys.executable, os.path.join(ROOT, "examples/fleet_sim.py"), "--target", f"127.0.0.1:{stack.grpc}", "--scenes", "4", "--ticks", f"{LOAD_S / 0.4:.0f}", "--tick-every", "0.4", "--json"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    session = fleet_session(stack.grpc, session_ticks_lb(), "session-lb")
    return {"thread": thread, "loads": loads, "grpc_load": unary, "fleet_sim": fleet, "fleet_session": session, "started_at": time.monotonic()}


def roll(stack, times):
    """Rolls replicas one after another (pedcast-3, -1, -2, ...): stop (SIGTERM, drain), start, back in HAProxy."""
    summary["rolls"] = []
    for i in range(times):
        service = ("pedcast-3", "pedcast-1", "pedcast-2")[i % 3]
        name = stack.container(service)
        log(f"roll {i + 1}/{times}: {service}: stop (SIGTERM, drain), start")
        t = time.monotonic()
        run(ENGINE, "stop", "-t", "30", name)
        stop_s = round(time.monotonic() - t, 2)
        code = inspect(name, "{{.State.ExitCode}}")
        check(code == "0", f"roll {i + 1}: {service} drained and exited {code} in {stop_s} s")
        run(ENGINE, "start", name)
        if wait_until(f"roll {i + 1}: {service} to rejoin", 60, lambda s=service: stack.up(s)):
            summary["rolls"].append({"replica": service, "stop_s": stop_s, "rejoined_s": round(time.monotonic() - t, 2)})


def start_nginx_clients(stack, seconds, body_file):
    """REST (wrk) and gRPC (grpc_load, --retry-for 0) through nginx, for `seconds`: clients that never retry."""
    out = {}
    thread = wrk_in_thread(f"http://127.0.0.1:{stack.nginx_rest}", seconds, 4, body_file, out, "rest_nginx")
    session = fleet_session(stack.nginx_grpc, session_ticks_nginx(seconds), "session-nginx")
    return {"nginx_thread": thread, "nginx_loads": out, "grpc_load_no_retry_nginx": grpc_load(stack.nginx_grpc, seconds, 4, "--retry-for", "0"), "fleet_session_nginx": session}


# examples/fleet_session: SESSION_SCENES scenes at 10 Hz in one Session, a forecast per scene every 0.4 s, resumed on
# another replica whenever its stream breaks (a SIGKILL, a roll's drain).
SESSION_SCENES = 8


def session_ticks_lb():
    return int((LOAD_S - 3) * 10)



def session_ticks_nginx(seconds):
    return int((seconds - 2) * 10)


def fleet_session(port, ticks, name, paced=True):
    """A simulation's session through the load balancer at `port`, its forecasts' digests in OUT/name.digests."""
    cmd = [os.path.join(ROOT, "target/debug/examples/fleet_session"), "--addr", f"http://127.0.0.1:{port}", "--scenes", str(SESSION_SCENES),
           "--pedestrians", "6", "--vehicles", "3", "--ticks", str(ticks), "--seed", str(SEED), "--digests", os.path.join(OUT, f"{name}.digests")]
    return subprocess.Popen(cmd + (["--pace"] if paced else []), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def undisturbed_sessions(stack, results):
    """Each session load again, unpaced, through HAProxy with every replica up: the same forecasts, the same bytes."""
    for key, name, ticks in (("fleet_session", "session-lb", session_ticks_lb()), ("fleet_session_nginx", "session-nginx", results["fleet_session_nginx"].get("ticks"))):
        if not ticks:
            continue
        calm_run = fleet_session(stack.grpc, ticks, f"{name}-undisturbed", paced=False)
        _, err = calm_run.communicate(timeout=300)
        if not check(calm_run.returncode == 0, f"{key}: the undisturbed run ended 0 ({err[-500:]})"):
            continue
        if not os.path.exists(os.path.join(OUT, f"{name}.digests")):
            continue  # the client failed, and said so above
        with open(os.path.join(OUT, f"{name}.digests")) as a, open(os.path.join(OUT, f"{name}-undisturbed.digests")) as b:
            disturbed, calm = a.read(), b.read()
        r = results[key]
        check(r.get("resumes", 0) >= 1, f"{key}: its session was broken and resumed ({r.get('resumes')} resumes)")
        check(disturbed == calm and r.get("forecasts", 0) > 0,
              f"{key}: its {r.get('forecasts')} forecasts are those of an undisturbed run ({len(calm.splitlines())} digests compared)")


def start_plain_client(stack, seconds):
    """No retries at all (--retry-for 0), through the frontend without health checks: a plain LB and a plain client.
    Started just after the SIGKILL: the calls in flight at a SIGKILL can be lost without a retry somewhere, but from
    then on, through the killed replica's restart and the rolls, a replica must take no call it cannot answer."""
    return grpc_load(stack.grpc_unchecked, seconds, 2, "--retry-for", "0")


def finish_loads(started):
    started["thread"].join(LOAD_S + 60)
    started["nginx_thread"].join(LOAD_S + 60)
    results = {**started["loads"], **started["nginx_loads"]}
    for key in GRPC_LOADS:
        out, err = started[key].communicate(timeout=LOAD_S + 120)
        lines = [ln for ln in out.splitlines() if ln.strip().startswith("{")]
        results[key] = json.loads(lines[-1]) if lines else {"exit_status": started[key].returncode, "stderr": err[-2000:]}
        results[key]["exit_status"] = started[key].returncode
        # grpc_load says why each lost call was lost
        results[key]["lost_because"] = [ln for ln in err.splitlines() if ln.startswith("lost:")][:5]
    return results


GRPC_LOADS = ("grpc_load", "grpc_load_no_retry_unchecked_lb", "fleet_sim", "grpc_load_no_retry_nginx", "fleet_session", "fleet_session_nginx")


def failed_rest(w):
    """What a wrk run through a balancer got wrong, for its check's line (empty when nothing)."""
    if w["non_2xx"] == 0 and sum(w["errors"].values()) == 0:
        return ""
    return f"; FAILED: {w['requests']} answers, non-2xx {w.get('non_2xx_by_status')} (the first: {w.get('first_non_2xx', '')[:200]!r}), socket errors {w['errors']}"


def report_loads(results):
    summary["load"] = results
    rest = results.get("rest")
    if not check(rest is not None, f"wrk ran through the LB ({results.get('rest_error', '')})"):
        return
    log(f"REST through the LB (wrk -c8 {LOAD_S:.0f} s): {rest['requests']} answers, {rest['rps']:.0f}/s, p99 {rest['p99_ms']:.1f} ms, non-2xx {rest['non_2xx']}, socket errors {rest['errors']}")
    check(rest["requests"] > 0 and rest["non_2xx"] == 0 and sum(rest["errors"].values()) == 0, f"0 failed REST requests through the LB across the kill and the rolls{failed_rest(rest)}")
    nginx = results.get("rest_nginx")
    if check(nginx is not None, f"wrk ran through nginx ({results.get('rest_nginx_error', '')})"):
        log(f"REST through nginx (wrk -c4, no retries): {nginx['requests']} answers, {nginx['rps']:.0f}/s, p99 {nginx['p99_ms']:.1f} ms, non-2xx {nginx['non_2xx']}, socket errors {nginx['errors']}")
        check(nginx["requests"] > 0 and nginx["non_2xx"] == 0 and sum(nginx["errors"].values()) == 0,
              f"0 failed REST requests through nginx across {ROLLS} rolls{failed_rest(nginx)}")
    for key in GRPC_LOADS:
        r = results[key]
        log(f"{key}: {json.dumps({k: r.get(k) for k in ('ok', 'answers', 'requests', 'forecasts', 'errors', 'lost', 'lost_because', 'retries', 'reconnects', 'resumes', 'p99_ms', 'exit_status', 'stderr') if r.get(k) not in (None, [])})}")
        ok = r.get("exit_status") == 0 and r.get("lost") == 0 and not r.get("errors")
        # a failure says why in the check's own line: CI keeps the head and the tail of the output, not the middle
        why = "" if ok else f"; FAILED: exit {r.get('exit_status')}, {r.get('lost')} lost, {r.get('errors')} errors, because {r.get('lost_because')} {r.get('stderr', '')[-300:]}"
        check(ok, f"{key}: 0 lost predictions, 0 errors (retries {r.get('retries')}, resumes {r.get('resumes')}{why})")
    # nginx ends a client connection after keepalive_requests calls with a GOAWAY (1000 by default; nginx.conf
    # raises it): a client that never retries must see one connection carry more than that, and lose nothing.
    r = results["grpc_load_no_retry_nginx"]
    most = r.get("most_calls_on_one_connection") or 0
    summary["nginx_most_calls_on_one_connection"] = most
    check(most > 1000 and r.get("retries") == 0 and r.get("lost") == 0,
          f"grpc_load_no_retry_nginx: one client connection through nginx carried {most} unary calls (> 1000, past nginx's default keep-alive limit), with 0 retries and 0 lost")


def main():
    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(ROOT, "examples/typical.json")) as f:
        scene = json.load(f)
    body_file = os.path.join(OUT, "typical-seeded.json")
    with open(body_file, "w") as f:
        json.dump({**scene, "seed": SEED}, f)
    log(f"engine {ENGINE}, compose {' '.join(COMPOSE)}, image {IMAGE}")
    single_container(scene, body_file)
    compose_stack(body_file)
    summary["failures"] = failures
    with open(os.path.join(OUT, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    log(f"summary in {os.path.relpath(os.path.join(OUT, 'summary.json'), ROOT)}")
    if failures:
        log(f"{len(failures)} check(s) failed:\n  " + "\n  ".join(failures))
        return 1
    log("all checks passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
