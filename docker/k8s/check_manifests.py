"""What a schema cannot say about docker/k8s: the drain arithmetic, probes on ports and paths pedcast serves,
Services and the budget selecting the Deployment's pods, kustomization.yaml listing every manifest.

Usage: check_manifests.py DIR  (exit 1 with one line per broken rule; check.sh runs it, and runs it on a broken
copy to see it fail). Needs PyYAML (in .venv-k8s).
"""

import sys
from pathlib import Path

import yaml

# What pedcast serves (src/http/mod.rs routes, src/config.rs defaults): REST on 8080 with /readyz (200 once the
# models are loaded, 503 while draining) and /healthz; gRPC on 50051.
REST_PORT = 8080
GRPC_PORT = 50051
READY_PATH = "/readyz"
LIVE_PATH = "/healthz"
# Seconds the process may take to exit after the drain timeout; the grace period must leave at least this.
MIN_MARGIN_S = 5
# A container is ready 8.7-9.3 s after start on 2 cores (make deploy-test); the startup probe must allow several
# times that.
MIN_STARTUP_BUDGET_S = 30
SELECTOR_LABELS = ("app.kubernetes.io/name", "app.kubernetes.io/instance")


class Checker:
    def __init__(self) -> None:
        self.failures: list[str] = []
        self.passed = 0

    def expect(self, ok: bool, what: str) -> None:
        if ok:
            self.passed += 1
        else:
            self.failures.append(what)


def load(directory: Path) -> tuple[dict, dict[str, list[dict]]]:
    kustomization = yaml.safe_load((directory / "kustomization.yaml").read_text())
    by_kind: dict[str, list[dict]] = {}
    for name in kustomization.get("resources", []):
        for doc in yaml.safe_load_all((directory / name).read_text()):
            if doc:
                doc["_file"] = name
                by_kind.setdefault(doc["kind"], []).append(doc)
    return kustomization, by_kind


def port_number(container: dict, port) -> int | None:
    """A probe's or Service's port, by number or by the container port's name."""
    if isinstance(port, int):
        return port
    for p in container.get("ports", []):
        if p.get("name") == port:
            return p["containerPort"]
    return None


def addr_port(env: dict[str, str], name: str, default: int) -> int:
    value = env.get(name)
    return default if value is None else int(value.rsplit(":", 1)[1])


def check(directory: Path) -> Checker:
    c = Checker()
    kustomization, by_kind = load(directory)

    listed = set(kustomization.get("resources", []))
    present = {p.name for p in directory.glob("*.yaml") if p.name != "kustomization.yaml"}
    c.expect(
        listed == present, f"kustomization.yaml resources {sorted(listed)} != the manifests here {sorted(present)}"
    )
    for kind, count in (("Deployment", 1), ("Service", 3), ("PodDisruptionBudget", 1), ("HorizontalPodAutoscaler", 1)):
        c.expect(len(by_kind.get(kind, [])) == count, f"want {count} {kind}, found {len(by_kind.get(kind, []))}")
    for docs in by_kind.values():
        for doc in docs:
            labels = doc["metadata"].get("labels", {})
            c.expect(all(k in labels for k in SELECTOR_LABELS), f"{doc['_file']}: labels {SELECTOR_LABELS} missing")
    if len(by_kind.get("Deployment", [])) != 1:
        return c

    dep = by_kind["Deployment"][0]
    spec = dep["spec"]
    pod = spec["template"]["spec"]
    pod_labels = spec["template"]["metadata"]["labels"]
    containers = {x["name"]: x for x in pod["containers"]}
    c.expect("pedcast" in containers, "deployment.yaml: no container named pedcast")
    if "pedcast" not in containers:
        return c
    ctr = containers["pedcast"]
    env = {e["name"]: e["value"] for e in ctr.get("env", []) if "value" in e}

    c.expect(
        spec["selector"]["matchLabels"].items() <= pod_labels.items(),
        "deployment.yaml: selector does not match the pod labels",
    )
    ru = spec.get("strategy", {}).get("rollingUpdate", {})
    c.expect(
        ru.get("maxUnavailable") == 0 and ru.get("maxSurge") == 1,
        f"deployment.yaml: rollingUpdate {ru}, want maxUnavailable 0 / maxSurge 1",
    )

    # The drain: SIGTERM -> delay (still serving) -> listeners close -> up to timeout for requests in flight -> exit 0.
    grace = pod.get("terminationGracePeriodSeconds", 30)
    delay = float(env.get("PEDCAST_DRAIN_DELAY_S", 0))
    timeout = float(env.get("PEDCAST_DRAIN_TIMEOUT_S", 30))
    c.expect(
        delay > 0,
        "deployment.yaml: PEDCAST_DRAIN_DELAY_S unset or 0: "
        "no time for the endpoints to drop the pod before the listeners close",
    )
    c.expect(
        grace >= delay + timeout + MIN_MARGIN_S,
        f"deployment.yaml: terminationGracePeriodSeconds {grace} < "
        f"drain delay {delay:g} + drain timeout {timeout:g} + margin {MIN_MARGIN_S}",
    )
    preStop = ctr.get("lifecycle", {}).get("preStop")
    if preStop is not None:
        # The image has no shell: only the kubelet's sleep action (Kubernetes >= 1.30) can run; it adds to the time.
        c.expect(
            set(preStop) == {"sleep"},
            f"deployment.yaml: preStop {preStop}: the image has no shell, only a sleep action works",
        )
        c.expect(
            grace >= preStop.get("sleep", {}).get("seconds", 0) + delay + timeout + MIN_MARGIN_S,
            "deployment.yaml: grace too short with the preStop sleep",
        )

    http_port = addr_port(env, "PEDCAST_HTTP_ADDR", REST_PORT)
    grpc_port = addr_port(env, "PEDCAST_GRPC_ADDR", GRPC_PORT)
    c.expect(
        http_port == REST_PORT and grpc_port == GRPC_PORT,
        f"deployment.yaml: listens on {http_port}/{grpc_port}, want {REST_PORT}/{GRPC_PORT}",
    )
    declared = {p["containerPort"] for p in ctr.get("ports", [])}
    c.expect(
        declared == {http_port, grpc_port},
        f"deployment.yaml: containerPorts {sorted(declared)} != the listen ports {http_port}, {grpc_port}",
    )

    def probe_ok(kind: str, path: str) -> dict:
        probe = ctr.get(kind)
        c.expect(probe is not None, f"deployment.yaml: no {kind}")
        if probe is None:
            return {}
        if "grpc" in probe:
            c.expect(
                probe["grpc"].get("port") == grpc_port,
                f"deployment.yaml: {kind} gRPC port {probe['grpc'].get('port')} != {grpc_port}",
            )
        else:
            get = probe.get("httpGet", {})
            port = port_number(ctr, get.get("port"))
            c.expect(
                port == http_port, f"deployment.yaml: {kind} port {get.get('port')!r} is not the REST port {http_port}"
            )
            c.expect(get.get("path") == path, f"deployment.yaml: {kind} path {get.get('path')!r}, want {path}")
        return probe

    def budget(probe: dict) -> int:
        return probe.get("periodSeconds", 10) * probe.get("failureThreshold", 3)

    startup = probe_ok("startupProbe", READY_PATH)
    probe_ok("readinessProbe", READY_PATH)
    liveness = probe_ok("livenessProbe", LIVE_PATH)
    if startup:
        c.expect(
            budget(startup) >= MIN_STARTUP_BUDGET_S,
            f"deployment.yaml: startupProbe allows {budget(startup)} s, "
            f"want >= {MIN_STARTUP_BUDGET_S} s for the models to load",
        )
    if liveness:
        # After the listeners close, /healthz fails; the liveness probe must not restart the pod before the drain ends.
        c.expect(
            budget(liveness) > timeout,
            f"deployment.yaml: livenessProbe restarts after {budget(liveness)} s of failures, "
            f"within the {timeout:g} s drain timeout",
        )

    psc = pod.get("securityContext", {})
    csc = ctr.get("securityContext", {})
    c.expect(
        psc.get("runAsNonRoot") is True or csc.get("runAsNonRoot") is True, "deployment.yaml: runAsNonRoot not set"
    )
    c.expect(
        csc.get("runAsUser", psc.get("runAsUser")) == 10001, "deployment.yaml: runAsUser is not the image's uid 10001"
    )
    c.expect(csc.get("readOnlyRootFilesystem") is True, "deployment.yaml: readOnlyRootFilesystem not true")
    c.expect(csc.get("allowPrivilegeEscalation") is False, "deployment.yaml: allowPrivilegeEscalation not false")
    c.expect(
        csc.get("capabilities", {}).get("drop") == ["ALL"] and not csc.get("capabilities", {}).get("add"),
        "deployment.yaml: capabilities must drop ALL and add none",
    )
    seccomp = csc.get("seccompProfile", psc.get("seccompProfile", {}))
    c.expect(seccomp.get("type") == "RuntimeDefault", "deployment.yaml: seccompProfile not RuntimeDefault")

    res = ctr.get("resources", {})
    c.expect(
        {"cpu", "memory"} <= set(res.get("requests", {})) and {"cpu", "memory"} <= set(res.get("limits", {})),
        "deployment.yaml: cpu/memory requests and limits wanted",
    )
    pool = env.get("PEDCAST_POOL_SIZE")
    cpu_limit = str(res.get("limits", {}).get("cpu", ""))
    if pool is not None and cpu_limit.isdigit():
        c.expect(int(pool) <= int(cpu_limit), f"deployment.yaml: PEDCAST_POOL_SIZE {pool} > CPU limit {cpu_limit}")
    c.expect(
        bool(pod.get("topologySpreadConstraints") or pod.get("affinity", {}).get("podAntiAffinity")),
        "deployment.yaml: no spreading over nodes",
    )

    # Services: select these pods, target declared ports.
    services = {s["metadata"]["name"]: s for s in by_kind.get("Service", [])}
    for svc in services.values():
        sel = svc["spec"].get("selector", {})
        c.expect(
            bool(sel) and sel.items() <= pod_labels.items(), f"{svc['_file']}: selector {sel} does not select the pods"
        )
        for p in svc["spec"]["ports"]:
            c.expect(
                port_number(ctr, p.get("targetPort", p["port"])) in declared,
                f"{svc['_file']}: targetPort {p.get('targetPort')!r} is no container port",
            )
    rest = [s for s in services.values() if any(p["port"] == REST_PORT for p in s["spec"]["ports"])]
    grpc = [s for s in services.values() if any(p["port"] == GRPC_PORT for p in s["spec"]["ports"])]
    c.expect(len(rest) == 1 and rest[0]["spec"].get("clusterIP") != "None", "want one ClusterIP Service on 8080")
    c.expect(
        sorted(s["spec"].get("clusterIP") == "None" for s in grpc) == [False, True],
        "want two gRPC Services on 50051, one headless (clusterIP: None)",
    )
    for s in grpc:
        protos = {p.get("appProtocol") for p in s["spec"]["ports"]}
        c.expect(
            protos <= {"grpc", "kubernetes.io/h2c", "kubernetes.io/h2"},
            f"{s['_file']}: appProtocol {protos} is not gRPC's",
        )

    replicas = spec.get("replicas", 1)
    for pdb in by_kind.get("PodDisruptionBudget", []):
        sel = pdb["spec"]["selector"]["matchLabels"]
        c.expect(sel.items() <= pod_labels.items(), f"{pdb['_file']}: selector does not select the pods")
        # A budget that allows no eviction at the minimum replica count would block every node drain.
        allowed = pdb["spec"].get("maxUnavailable", replicas - pdb["spec"].get("minAvailable", 0))
        c.expect(
            isinstance(allowed, int) and 1 <= allowed < replicas,
            f"{pdb['_file']}: allows {allowed} of {replicas} pods down",
        )
    for hpa in by_kind.get("HorizontalPodAutoscaler", []):
        ref = hpa["spec"]["scaleTargetRef"]
        c.expect(
            ref["kind"] == "Deployment" and ref["name"] == dep["metadata"]["name"],
            f"{hpa['_file']}: scaleTargetRef {ref} is not the Deployment",
        )
        lo, hi = hpa["spec"].get("minReplicas", 1), hpa["spec"]["maxReplicas"]
        c.expect(
            lo == replicas and lo < hi,
            f"{hpa['_file']}: minReplicas {lo} / maxReplicas {hi} vs Deployment replicas {replicas}",
        )
        cpu = [m for m in hpa["spec"].get("metrics", []) if m.get("resource", {}).get("name") == "cpu"]
        c.expect(
            bool(cpu) and "cpu" in res.get("requests", {}),
            f"{hpa['_file']}: CPU utilization needs a CPU metric and a CPU request",
        )
    return c


def main() -> int:
    directory = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).parent)
    c = check(directory)
    for f in c.failures:
        print(f"FAIL {f}")
    print(f"check_manifests: {c.passed} passed, {len(c.failures)} failed ({directory})")
    return 1 if c.failures else 0


if __name__ == "__main__":
    sys.exit(main())
