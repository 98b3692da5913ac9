"""The Open Inference Protocol (KServe V2) of a running pedcast, through the real tritonclient (HTTP and gRPC).

For every models/*.onnx: the server lists it (repository index), describes it (model metadata: the contract's five
inputs and `pred`, FP32, -1 for the dynamic axes, compared with the graph as onnxruntime reads it) and runs it on
numpy tensors (HTTP with JSON data, HTTP with binary tensors, gRPC with raw contents): each answer must equal, bit
for bit, what onnxruntime computes from the same file on the same tensors (the server runs one intra-op thread;
so does the reference). Then the refusals: wrong shapes, datatypes, non-finite values, unknown models, each with
its status. Run by tests/it/v2.rs; prints one line per model and a last JSON line with the totals; exits 1 on the
first failure (an AssertionError says what differs).
"""

import argparse
import importlib
import json
import pathlib
import sys

import numpy as np
import onnxruntime as ort
import tritonclient.grpc as grpcclient
import tritonclient.http as httpclient
from tritonclient.utils import InferenceServerException, np_to_triton_dtype

# the reference of the neighbours a file with pedcast.neighbour_input is given (numpy only)
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[2] / "training"))
_neighbours = importlib.import_module("pedcast_train.neighbour_input")
NEIGHBOUR_INPUTS, feeds_with_neighbours = _neighbours.NEIGHBOUR_INPUTS, _neighbours.feeds_with_neighbours

INPUTS = ["ped_obs", "ped_mask", "veh_obs", "veh_mask", "noise"]
PLAN_INPUTS = ["veh_future", "veh_future_mask"]  # contract v1.3, of a model that reads plans


def tensors(rng, b, n, m, s, k, plans=False):
    """Contract inputs of B plausible scenes: walkers and vehicles near the origin, one padded pedestrian, one
    vehicle step unobserved, standard normal noise; with `plans`, every vehicle's plan but the last one's, which
    has none, and the first plan with a gap."""
    start = rng.uniform(-10, 10, size=(b, n, 1, 2))
    vel = rng.uniform(-1.5, 1.5, size=(b, n, 1, 2))
    steps = np.arange(-7, 1).reshape(1, 1, 8, 1) * 0.4
    ped_obs = (start + vel * steps + rng.normal(0, 0.02, size=(b, n, 8, 2))).astype(np.float32)
    ped_mask = np.ones((b, n), np.float32)
    ped_mask[-1, -1] = 0.0
    vstart = rng.uniform(-20, 20, size=(b, m, 1, 2))
    vvel = rng.uniform(-8, 8, size=(b, m, 1, 2))
    veh_obs = (vstart + vvel * steps).astype(np.float32)
    veh_mask = np.ones((b, m, 8), np.float32)
    veh_mask[0, 0, 0] = 0.0
    noise = rng.standard_normal((b, s, n, k)).astype(np.float32)
    x = {"ped_obs": ped_obs, "ped_mask": ped_mask, "veh_obs": veh_obs, "veh_mask": veh_mask, "noise": noise}
    if plans:
        ahead = np.arange(1, 13).reshape(1, 1, 12, 1) * 0.4
        x["veh_future"] = (vstart + vvel * ahead + rng.normal(0, 0.5, size=(b, m, 12, 2))).astype(np.float32)
        mask = np.ones((b, m, 12), np.float32)
        mask[:, -1] = 0.0
        mask[0, 0, 5:8] = 0.0
        x["veh_future_mask"] = mask
    return x


def reference(path):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def http_inputs(x, binary):
    out = []
    for name in x:
        t = httpclient.InferInput(name, list(x[name].shape), np_to_triton_dtype(x[name].dtype))
        t.set_data_from_numpy(x[name], binary_data=binary)
        out.append(t)
    return out


def grpc_inputs(x):
    out = []
    for name in x:
        t = grpcclient.InferInput(name, list(x[name].shape), np_to_triton_dtype(x[name].dtype))
        t.set_data_from_numpy(x[name])
        out.append(t)
    return out


def same(got, want, what):
    assert got is not None, f"{what}: no pred in the answer"
    assert got.dtype == np.float32, f"{what}: dtype {got.dtype}"
    assert got.shape == want.shape, f"{what}: shape {got.shape}, onnxruntime {want.shape}"
    diff = float(np.max(np.abs(got.astype(np.float64) - want.astype(np.float64))))
    assert np.array_equal(got, want), f"{what}: differs from onnxruntime by up to {diff} m"
    return diff


def refused(call, status, words, what):
    """`call` must raise InferenceServerException with this status whose message contains every one of `words`."""
    try:
        call()
    except InferenceServerException as e:
        assert e.status() == status, f"{what}: status {e.status()!r}, expected {status!r}: {e.message()}"
        for w in words:
            assert w in e.message(), f"{what}: {w!r} not in the message {e.message()!r}"
        return e.message()
    raise AssertionError(f"{what}: accepted, expected {status}")


def check_metadata(meta, session, name, grpc):
    """The server's model metadata against the graph: names, FP32, and each static axis; dynamic ones are -1."""
    if grpc:
        meta = json.loads(json.dumps({"name": meta.name, "versions": list(meta.versions), "platform": meta.platform,
                                      "inputs": [{"name": t.name, "datatype": t.datatype, "shape": list(t.shape)} for t in meta.inputs],
                                      "outputs": [{"name": t.name, "datatype": t.datatype, "shape": list(t.shape)} for t in meta.outputs]}))
    assert meta["name"] == name, meta
    assert meta["platform"] == "onnxruntime_onnx", meta
    assert len(meta["versions"]) == 1 and len(meta["versions"][0]) == 12, meta
    # a file given its neighbours (contract v1.3): the server fills them, so a client sends (and sees) the others
    sent = [g for g in session.get_inputs() if g.name not in NEIGHBOUR_INPUTS]
    for served, graph in ((meta["inputs"], sent), (meta["outputs"], session.get_outputs())):
        assert [t["name"] for t in served] == [g.name for g in graph], (served, [g.name for g in graph])
        for t, g in zip(served, graph):
            assert t["datatype"] == "FP32" and g.type == "tensor(float)", (t, g.type)
            want = [d if isinstance(d, int) else -1 for d in g.shape]
            shape = [int(d) for d in t["shape"]]
            assert shape == want, f"{name} {t['name']}: served shape {shape}, graph {g.shape}"
    return meta


def check_model(h, g, path, rng):
    name = path.stem
    session = reference(path)
    k = session.get_inputs()[4].shape[3]
    assert h.is_model_ready(name) and g.is_model_ready(name), name
    meta = check_metadata(h.get_model_metadata(name), session, name, grpc=False)
    gmeta = check_metadata(g.get_model_metadata(name), session, name, grpc=True)
    assert meta == gmeta, (meta, gmeta)
    version = meta["versions"][0]
    diffs = []
    graph_inputs = [i.name for i in session.get_inputs()]
    assert graph_inputs[:5] == INPUTS, graph_inputs
    reads_plans = graph_inputs[5:] == PLAN_INPUTS
    for b, n, m, s in ((1, 4, 2, 5), (2, 3, 1, 3)):
        x = tensors(rng, b, n, m, s, k, plans=reads_plans)
        want = session.run(["pred"], feeds_with_neighbours(session, x))[0]
        assert want.shape == (b, s, n, 12, 2)
        # HTTP, JSON data in and out
        r = h.infer(name, http_inputs(x, binary=False), outputs=[httpclient.InferRequestedOutput("pred", binary_data=False)], request_id="json-1")
        resp = r.get_response()
        assert resp["model_name"] == name and resp["model_version"] == version and resp["id"] == "json-1", resp
        assert "data" in resp["outputs"][0], "JSON data was asked for"
        diffs.append(same(r.as_numpy("pred"), want, f"{name} HTTP JSON B={b}"))
        # HTTP, binary tensors in and out (tritonclient's default), with the version pinned
        r = h.infer(name, http_inputs(x, binary=True), model_version=version)
        assert r.get_response()["outputs"][0]["parameters"]["binary_data_size"] == want.size * 4
        diffs.append(same(r.as_numpy("pred"), want, f"{name} HTTP binary B={b}"))
        # gRPC, raw_input_contents in, raw_output_contents out
        r = g.infer(name, grpc_inputs(x), outputs=[grpcclient.InferRequestedOutput("pred")], request_id="grpc-1")
        assert r.get_response().model_name == name and r.get_response().id == "grpc-1"
        diffs.append(same(r.as_numpy("pred"), want, f"{name} gRPC B={b}"))
    print(f"{name}: K={k}, metadata ok, 6 runs equal to onnxruntime (max |diff| {max(diffs)})", flush=True)
    return k


def check_errors(h, g, name, k, rng):
    x = tensors(rng, 1, 3, 2, 4, k)

    def both(mutate, words, what, http_status="400", grpc_status="StatusCode.INVALID_ARGUMENT", binary=True):
        y = {key: v.copy() for key, v in x.items()}
        mutate(y)
        refused(lambda: h.infer(name, http_inputs(y, binary=binary)), http_status, words, f"HTTP {what}")
        refused(lambda: g.infer(name, grpc_inputs(y)), grpc_status, words, f"gRPC {what}")

    def short_history(y):
        y["ped_obs"] = y["ped_obs"][:, :, :7, :].copy()

    def other_n(y):
        y["ped_mask"] = np.ones((1, 4), np.float32)

    def wrong_k(y):
        y["noise"] = np.zeros((1, 4, 3, k + 1), np.float32)

    def nan(y):
        y["veh_obs"][0, 1, 3, 0] = np.nan

    def inf(y):
        y["noise"][0, 0, 0, 0] = np.inf

    def fp64(y):
        y["ped_obs"] = y["ped_obs"].astype(np.float64)

    def half_mask(y):
        y["ped_mask"][0, 0] = 0.5

    both(short_history, ["ped_obs", "[1, 3, 7, 2]", "[B, N, 8, 2]"], "8 steps")
    both(other_n, ["ped_mask", "[1, 4]", "[1, 3]"], "N mismatch")
    both(wrong_k, ["noise", f"[1, 4, 3, {k}]"], "K mismatch")
    both(nan, ["veh_obs[0, 1, 3, 0] is NaN", "finite"], "NaN")
    both(inf, ["noise[0, 0, 0, 0] is inf", "finite"], "inf")
    both(fp64, ["ped_obs", "FP64", "FP32"], "FP64")
    both(half_mask, ["ped_mask[0, 0] is 0.5", "0 or 1"], "mask 0.5", binary=False)
    # a missing input
    refused(lambda: h.infer(name, http_inputs(x, binary=True)[:4]), "400", ["noise", "missing"], "HTTP missing input")
    refused(lambda: g.infer(name, grpc_inputs(x)[:4]), "StatusCode.INVALID_ARGUMENT", ["noise", "missing"], "gRPC missing input")
    # an unknown model and an unknown version
    refused(lambda: h.infer("no-such-model", http_inputs(x, binary=True)), "404", ["unknown model", "no-such-model"], "HTTP unknown model")
    refused(lambda: g.infer("no-such-model", grpc_inputs(x)), "StatusCode.NOT_FOUND", ["unknown model"], "gRPC unknown model")
    refused(lambda: h.get_model_metadata("no-such-model"), "404", ["unknown model"], "HTTP metadata of an unknown model")
    refused(lambda: g.get_model_metadata("no-such-model"), "StatusCode.NOT_FOUND", ["unknown model"], "gRPC metadata of an unknown model")
    refused(lambda: h.infer(name, http_inputs(x, binary=True), model_version="ffffffff"), "404", ["version"], "HTTP unknown version")
    assert not h.is_model_ready("no-such-model") and not g.is_model_ready("no-such-model")
    # an output the model does not have
    refused(lambda: h.infer(name, http_inputs(x, binary=True), outputs=[httpclient.InferRequestedOutput("mean")]), "400", ["no output"], "HTTP unknown output")
    # over the pair limit (--max-scene-pairs): 512 pedestrians, each looking at 512 others and a vehicle, as a
    # scene would be refused; before any inference
    big = {"ped_obs": np.zeros((1, 512, 8, 2), np.float32), "ped_mask": np.ones((1, 512), np.float32), "veh_obs": np.zeros((1, 1, 8, 2), np.float32),
           "veh_mask": np.ones((1, 1, 8), np.float32), "noise": np.zeros((1, 1, 512, k), np.float32)}
    refused(lambda: g.infer(name, grpc_inputs(big)), "StatusCode.INVALID_ARGUMENT", ["pairs", "limit"], "gRPC over the pair limit")
    return refused(lambda: h.infer(name, http_inputs(big, binary=True)), "422", ["pairs", "limit"], "HTTP over the pair limit")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--http", required=True, help="host:port of the REST listener")
    ap.add_argument("--grpc", required=True, help="host:port of the gRPC listener")
    ap.add_argument("--models", required=True, type=pathlib.Path)
    ap.add_argument("--social-model", default="si-pvi-conv", help="a social, vehicle-aware model for the cost limit")
    args = ap.parse_args()
    h = httpclient.InferenceServerClient(url=args.http, network_timeout=120.0)
    g = grpcclient.InferenceServerClient(url=args.grpc)
    assert h.is_server_live() and h.is_server_ready(), "HTTP live/ready"
    assert g.is_server_live() and g.is_server_ready(), "gRPC live/ready"
    hm, gm = h.get_server_metadata(), g.get_server_metadata(as_json=True)
    assert hm["name"] == gm["name"] == "pedcast" and hm["version"] == gm["version"], (hm, gm)
    assert "binary_tensor_data" in hm["extensions"], hm
    files = sorted(args.models.glob("*.onnx"))
    assert files, "no models"
    names = sorted(f.stem for f in files)
    for index in (h.get_model_repository_index(), g.get_model_repository_index(as_json=True).get("models", [])):
        assert sorted(m["name"] for m in index) == names, (index, names)
        assert all(m["state"] == "READY" for m in index), index
    print(f"server: pedcast {hm['version']}, extensions {hm['extensions']}; both indexes list the {len(names)} models", flush=True)
    rng = np.random.default_rng(15)
    ks = {f.stem: check_model(h, g, f, rng) for f in files}
    limit_message = check_errors(h, g, args.social_model, ks[args.social_model], rng)
    print(f"refusals ok; over the limit: {limit_message}", flush=True)
    print(json.dumps({"models": len(files), "runs": 6 * len(files), "equal": True}))


if __name__ == "__main__":
    try:
        main()
    except AssertionError as e:
        print(f"FAILED: {e}", file=sys.stderr)
        sys.exit(1)
