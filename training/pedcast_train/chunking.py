"""Run the pairwise MLPs of an exported graph in chunks of pairs, when there are many pairs (issue 10).

    python -m pedcast_train.chunking OLD.onnx=NEW.onnx ...   # the same answers? (export --no-blocks makes OLD)

`interactions.pair_mlp` computes an MLP over every pair of a scene as a chain of Gemm nodes, channels first:
Gemm(W1, X, b1) -> Relu -> Gemm(W2, ., b2) -> ... with X [F, P], P the number of pairs (N² × T for the social
weights). In a crowded scene (150 pedestrians: P = 157,500) every hidden activation of that chain is a 20 MB
matrix, written to memory by one GEMM and read back by the next, and the GEMMs (K = 32) wait on memory rather than
compute. This pass rewrites each such chain as

    If(P > THRESHOLD) then: Scan the chain over column blocks of X of at most BLOCK pairs   else: the chain

so that a block's activations stay in the cache between layers, and no large matrix is allocated (the peak memory
of a crowded run drops too). Every output column is still computed from its own input column by the same weights
and the same kernels: the answers are the same (tests/test_fast_export.py). Small scenes take the `else`
branch, the original nodes.
"""
from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

# Blocks of at most 4,096 pairs: crowded si-pvi-conv (P = 157,500 social pairs) in 39 blocks whose 32-channel
# activations (512 KiB) stay in a core's 1 MiB L2 between the layers. Measured with `pedcast_train.rawcost
# --compare` and scripts/memory-probe.py (issue 10): blocks of 1,024 to 8,192 pairs were within 5% of each other;
# 32 blocks by Split (32 copies of the chain's nodes instead of one Scan body) were 5-8% faster in crowded scenes
# but added 31 MB to an idle server's RSS over the 17 files (16 blocks: 17 MB), against 7 MB for the Scan.
# Scenes of at most THRESHOLD pairs run the chain whole: their activations fit in the caches anyway.
BLOCK = 4096
THRESHOLD = 32768


def _consumers(graph: onnx.GraphProto) -> dict[str, list[onnx.NodeProto]]:
    out: dict[str, list[onnx.NodeProto]] = {}
    for node in graph.node:
        for name in node.input:
            out.setdefault(name, []).append(node)
    return out


def _is_pair_gemm(node: onnx.NodeProto, inits: set[str], source: str | None = None) -> bool:
    """Gemm(W, X, b) with W and b weights, X an activation (the channels-first layout of pair_mlp)."""
    if node.op_type != "Gemm" or len(node.input) != 3:
        return False
    attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
    if attrs.get("transA", 0) or attrs.get("transB", 0) or attrs.get("alpha", 1.0) != 1.0:
        return False
    a, b, c = node.input
    return a in inits and c in inits and b not in inits and (source is None or b == source)


def find_chains(graph: onnx.GraphProto) -> list[list[onnx.NodeProto]]:
    """Each pairwise MLP: a pair Gemm on an activation, then (Relu, pair Gemm) pairs, and maybe a last Relu, every
    intermediate output consumed by the next node only."""
    inits = {t.name for t in graph.initializer}
    consumers = _consumers(graph)
    produced_by_gemm = {o for n in graph.node if n.op_type == "Gemm" for o in n.output}
    chains = []
    for node in graph.node:
        if not _is_pair_gemm(node, inits) or node.input[1] in produced_by_gemm:
            continue
        if any(node in c for c in chains):
            continue
        chain = [node]
        while True:
            nxt = consumers.get(chain[-1].output[0], [])
            if len(nxt) != 1 or nxt[0].op_type != "Relu":
                break
            relu = nxt[0]
            after = consumers.get(relu.output[0], [])
            if len(after) == 1 and _is_pair_gemm(after[0], inits, relu.output[0]):
                chain += [relu, after[0]]
            else:
                chain.append(relu)
                break
        if sum(n.op_type == "Gemm" for n in chain) >= 2:
            chains.append(chain)
    return chains


def _const(name: str, values: list[int]) -> onnx.NodeProto:
    return helper.make_node("Constant", [], [name], value=helper.make_tensor(name, TensorProto.INT64, [len(values)],
                                                                             values))


def chunk_chain(graph: onnx.GraphProto, chain: list[onnx.NodeProto], index: int, block: int = BLOCK,
                threshold: int = THRESHOLD) -> None:
    """Replace `chain` in `graph` by If(P > threshold, a Scan of the chain over column blocks of X of at most
    `block` pairs, the chain itself)."""
    x, y = chain[0].input[1], chain[-1].output[0]
    n = lambda s: f"pair_blocks{index}/{s}"  # noqa: E731

    def copy_chain(prefix: str, src: str, dst: str) -> list[onnx.NodeProto]:
        """Copies of the chain's nodes reading `src` and writing `dst` (the weights are the outer graph's)."""
        nodes, cur = [], src
        for k, node in enumerate(chain):
            out = dst if k == len(chain) - 1 else f"{prefix}/{k}"
            copy = onnx.NodeProto()
            copy.CopyFrom(node)
            copy.name = f"{prefix}/{node.op_type}{k}"
            copy.input[1 if node.op_type == "Gemm" else 0] = cur
            del copy.output[:]
            copy.output.append(out)
            nodes.append(copy)
            cur = out
        return nodes

    # n = ceil(P / block) blocks of w = ceil(P / n) <= block pairs: X padded by n w - P < n zero columns to
    # [F, n, w], scanned block by block, the outputs [n, out, w] put back in pair order and cut to P.
    body = helper.make_graph(copy_chain(n("block"), n("x_block"), n("y_block")), n("scan_body"),
                             [helper.make_tensor_value_info(n("x_block"), TensorProto.FLOAT, None)],
                             [helper.make_tensor_value_info(n("y_block"), TensorProto.FLOAT, None)])
    blocks = [
        helper.make_node("Shape", [x], [n("shape")]),  # [F, P]
        _const(n("zero"), [0]), _const(n("one"), [1]), _const(n("two"), [2]), _const(n("block_max"), [block]),
        _const(n("minus1"), [-1]),
        helper.make_node("Slice", [n("shape"), n("one"), n("two")], [n("P")]),
        helper.make_node("Slice", [n("shape"), n("zero"), n("one")], [n("F")]),
        helper.make_node("Add", [n("P"), n("block_max")], [n("P_up")]),
        helper.make_node("Sub", [n("P_up"), n("one")], [n("P_up1")]),
        helper.make_node("Div", [n("P_up1"), n("block_max")], [n("count")]),  # n = ceil(P / block)
        helper.make_node("Add", [n("P"), n("count")], [n("P_upn")]),
        helper.make_node("Sub", [n("P_upn"), n("one")], [n("P_upn1")]),
        helper.make_node("Div", [n("P_upn1"), n("count")], [n("width")]),  # w = ceil(P / n)
        helper.make_node("Mul", [n("count"), n("width")], [n("padded")]),
        helper.make_node("Sub", [n("padded"), n("P")], [n("extra")]),
        helper.make_node("Concat", [n("zero"), n("zero"), n("zero"), n("extra")], [n("pads")], axis=0),
        helper.make_node("Pad", [x, n("pads")], [n("x_padded")]),  # [F, n w]
        helper.make_node("Concat", [n("F"), n("count"), n("width")], [n("x_shape")], axis=0),
        helper.make_node("Reshape", [n("x_padded"), n("x_shape")], [n("x_3d")]),
        helper.make_node("Transpose", [n("x_3d")], [n("x_blocks")], perm=[1, 0, 2]),  # [n, F, w]
        helper.make_node("Scan", [n("x_blocks")], [n("y_blocks")], num_scan_inputs=1, body=body),  # [n, out, w]
        helper.make_node("Transpose", [n("y_blocks")], [n("y_3d")], perm=[1, 0, 2]),  # [out, n, w]
        helper.make_node("Concat", [n("minus1"), n("padded")], [n("y_shape")], axis=0),
        helper.make_node("Reshape", [n("y_3d"), n("y_shape")], [n("y_padded")]),
        helper.make_node("Slice", [n("y_padded"), n("zero"), n("P"), n("one")], [n("y_cut")]),
    ]
    then_graph = helper.make_graph(blocks, n("blocks"), [],
                                   [helper.make_tensor_value_info(n("y_cut"), TensorProto.FLOAT, None)])
    else_graph = helper.make_graph(copy_chain(n("whole"), x, n("y_whole")), n("whole"), [],
                                   [helper.make_tensor_value_info(n("y_whole"), TensorProto.FLOAT, None)])
    graph.initializer.extend([numpy_helper.from_array(np.array(threshold, np.int64), n("threshold")),
                              numpy_helper.from_array(np.array(1, np.int64), n("axis1"))])
    guard = [
        helper.make_node("Shape", [x], [n("outer_shape")]),
        helper.make_node("Gather", [n("outer_shape"), n("axis1")], [n("outer_P")], axis=0),
        helper.make_node("Greater", [n("outer_P"), n("threshold")], [n("many")]),
        helper.make_node("If", [n("many")], [y], then_branch=then_graph, else_branch=else_graph),
    ]
    position = min(i for i, node in enumerate(graph.node) if node in chain)
    for node in chain:
        graph.node.remove(node)
    for k, node in enumerate(guard):
        graph.node.insert(position + k, node)


def chunk_pair_mlps(proto: onnx.ModelProto, block: int = BLOCK, threshold: int = THRESHOLD) -> int:
    """Rewrite every pairwise MLP chain of `proto` (see the module docstring); returns how many."""
    chains = find_chains(proto.graph)
    for index, chain in enumerate(chains):
        chunk_chain(proto.graph, chain, index, block, threshold)
    return len(chains)


def main(argv: list[str] | None = None) -> int:
    """Print max |Δpred| between files with and without blocks (OLD=NEW pairs) on the contract test scenes and the
    typical and crowded benchmark scenes, with fixed noise; exit 1 if any differs by more than 1e-6 m."""
    import argparse

    import onnxruntime as ort

    from .fast_export import contract_scenes
    from .rawcost import noise_dim, scene_feeds

    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("pairs", nargs="+", metavar="OLD=NEW")
    args = p.parse_args(argv)
    worst = 0.0
    for pair in args.pairs:
        old, new = (ort.InferenceSession(f, providers=["CPUExecutionProvider"]) for f in pair.split("=", 1))
        k = noise_dim(old)
        diffs = {}
        for label, feeds in ([("contract", f) for f in contract_scenes(k)]
                             + [(s, scene_feeds(s, k)) for s in ("typical", "crowded")]):
            d = float(np.abs(old.run(["pred"], feeds)[0] - new.run(["pred"], feeds)[0]).max())
            diffs[label] = max(diffs.get(label, 0.0), d)
        worst = max(worst, *diffs.values())
        print(f"{pair}: max |Δpred| " + ", ".join(f"{k} {v:.2e} m" for k, v in diffs.items()), flush=True)
    return 1 if worst > 1e-6 else 0


if __name__ == "__main__":
    raise SystemExit(main())
