"""Run the pairwise MLPs of an exported graph in chunks of pairs, when there are many pairs (issue 10).

    python -m pedcast_train.chunking OLD.onnx=NEW.onnx ...   # the same answers? (export --no-blocks makes OLD)

`interactions.pair_mlp` computes an MLP over every pair of a scene as a chain of Gemm nodes, channels first:
Gemm(W1, X, b1) -> Relu -> Gemm(W2, ., b2) -> ... with X [F, P], P the number of pairs (N² × T for the social
weights). In a crowded scene (150 pedestrians: P = 157,500) every hidden activation of that chain is a 20 MB
matrix, written to memory by one GEMM and read back by the next (in blocks, the same GEMMs take 0.62-0.76× the
time: models/MODELS.md, "E"). This pass rewrites each such chain as

    If(P > BLOCKS × MIN_BLOCK) then: Split X into BLOCKS column blocks, the chain on each, Concat   else: the chain

so that a block's activations stay in the cache between layers, and no large matrix is allocated (the peak memory
of a crowded run drops too). Every output column is still computed from its own input column by the same weights
and the same kernels: the answers are the same (tests/test_fast_export.py). Small scenes take the `else`
branch, the original nodes.
"""
from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

# 32 blocks: crowded si-pvi-conv (P = 157,500 social pairs) in blocks of 4,922 pairs, whose 32-channel activations
# (630 KB) fit in a core's 1 MiB L2. Measured (issue 10; `pedcast_train.rawcost --compare`, scripts/memory-probe.py,
# and scripts/peak-rss.sh, 3 rounds alternating): 64 blocks were 6% slower in the crowded scene, 16 level in the
# raw run but 4-6% slower under load; a Scan over blocks of 4,096 pairs (one copy of the chain's nodes, not 32) was
# 5-8% slower and raised the peak under load to 279-291 MB, against 199-237 MB with 32 blocks and 248-260 MB
# without, though it added only 7 MB to an idle server with the 17 files, where the 32 copies add 31 MB. Scenes of
# at most BLOCKS × MIN_BLOCK pairs run the original nodes (the typical scene's 1,008 social pairs among them), so
# that small scenes pay only for the If.
BLOCKS = 32
MIN_BLOCK = 1024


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


def chunk_chain(graph: onnx.GraphProto, chain: list[onnx.NodeProto], index: int, blocks: int = BLOCKS,
                min_block: int = MIN_BLOCK) -> None:
    """Replace `chain` in `graph` by If(P > blocks × min_block, the chain on each of `blocks` column blocks of X,
    the chain itself)."""
    if min_block < blocks:
        raise ValueError("min_block < blocks: the last block could be empty")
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

    # Blocks of width w = ceil(P / blocks), the last one P - (blocks - 1) w wide (> 0 for P > blocks²: the If).
    split = [
        helper.make_node("Shape", [x], [n("shape")]),  # [F, P]
        _const(n("one"), [1]), _const(n("two"), [2]), _const(n("k"), [blocks]), _const(n("k_minus1"), [blocks - 1]),
        helper.make_node("Slice", [n("shape"), n("one"), n("two")], [n("P")]),
        helper.make_node("Add", [n("P"), n("k_minus1")], [n("P_round")]),
        helper.make_node("Div", [n("P_round"), n("k")], [n("width")]),
        helper.make_node("Expand", [n("width"), n("k_minus1")], [n("widths")]),
        helper.make_node("Mul", [n("width"), n("k_minus1")], [n("head")]),
        helper.make_node("Sub", [n("P"), n("head")], [n("last")]),
        helper.make_node("Concat", [n("widths"), n("last")], [n("sizes")], axis=0),
        helper.make_node("Split", [x, n("sizes")], [n(f"x{i}") for i in range(blocks)], axis=1),
    ]
    for i in range(blocks):
        split += copy_chain(n(f"block{i}"), n(f"x{i}"), n(f"y{i}"))
    split.append(helper.make_node("Concat", [n(f"y{i}") for i in range(blocks)], [n("y_blocks")], axis=1))
    then_graph = helper.make_graph(split, n("blocks"), [],
                                   [helper.make_tensor_value_info(n("y_blocks"), TensorProto.FLOAT, None)])
    else_graph = helper.make_graph(copy_chain(n("whole"), x, n("y_whole")), n("whole"), [],
                                   [helper.make_tensor_value_info(n("y_whole"), TensorProto.FLOAT, None)])
    graph.initializer.extend([numpy_helper.from_array(np.array(blocks * min_block, np.int64), n("threshold")),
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


def chunk_pair_mlps(proto: onnx.ModelProto, blocks: int = BLOCKS, min_block: int = MIN_BLOCK) -> int:
    """Rewrite every pairwise MLP chain of `proto` (see the module docstring); returns how many."""
    chains = find_chains(proto.graph)
    for index, chain in enumerate(chains):
        chunk_chain(proto.graph, chain, index, blocks, min_block)
    return len(chains)


def main(argv: list[str] | None = None) -> int:
    """Print max |Δpred| between files with and without blocks (OLD=NEW pairs) on the contract test scenes and the
    typical and crowded benchmark scenes, with fixed noise; exit 1 if any differs by more than 1e-6 m."""
    import argparse

    import onnxruntime as ort

    # here, not at the top (rawcost imports onnxruntime too): export.py imports this module, and exporting needs
    # neither
    from .rawcost import contract_scenes, feeds_for, noise_dim, scene_feeds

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
            a, b = (s.run(["pred"], feeds_for(s, feeds))[0] for s in (old, new))
            d = float(np.abs(a - b).max())
            diffs[label] = max(diffs.get(label, 0.0), d)
        worst = max(worst, *diffs.values())
        print(f"{pair}: max |Δpred| " + ", ".join(f"{k} {v:.2e} m" for k, v in diffs.items()), flush=True)
    return 1 if worst > 1e-6 else 0


if __name__ == "__main__":
    raise SystemExit(main())
