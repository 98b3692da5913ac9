"""Run the pairwise MLPs of an exported graph in chunks of pairs, when there are many pairs (issue 10).

`interactions.pair_mlp` computes an MLP over every pair of a scene as a chain of Gemm nodes, channels first:
Gemm(W1, X, b1) -> Relu -> Gemm(W2, ., b2) -> ... with X [F, P], P the number of pairs (N² × T for the social
weights). In a crowded scene (150 pedestrians: P = 157,500) every hidden activation of that chain is a 20 MB
matrix, written to memory by one GEMM and read back by the next, and the GEMMs (K = 32) wait on memory rather than
compute. This pass rewrites each such chain as

    If(P > CHUNK) then: Scan over ceil(P / CHUNK) column blocks of X, the chain on each block   else: the chain

so that a block's activations stay in the cache between layers, and no large matrix is allocated (the peak memory
of a crowded run drops too). The blocks are of equal size ceil(P / n) (X padded by fewer than n zero columns,
their outputs cut off again), and every output column is computed from its own input column by the same
weights, as before. Small scenes take the `else` branch: the original nodes.
"""
from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

CHUNK = 4096  # pairs per block: a 32-channel activation block is 512 KiB, an EPYC core's L2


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


def chunk_chain(graph: onnx.GraphProto, chain: list[onnx.NodeProto], index: int, chunk: int = CHUNK) -> None:
    """Replace `chain` in `graph` by If(P > chunk, Scan over column blocks, the chain itself)."""
    x, y = chain[0].input[1], chain[-1].output[0]
    p = f"pair_chunks{index}"
    n = lambda s: f"{p}/{s}"  # noqa: E731

    def body_chain(prefix: str, src: str, dst: str) -> list[onnx.NodeProto]:
        """Copies of the chain's nodes reading `src` and writing `dst` (weights from the outer graph)."""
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

    # Scan body: one block [F, chunk] -> [out, chunk].
    scan_body = helper.make_graph(body_chain(n("block"), n("x_block"), n("y_block")), n("scan_body"),
                                  [helper.make_tensor_value_info(n("x_block"), TensorProto.FLOAT, None)],
                                  [helper.make_tensor_value_info(n("y_block"), TensorProto.FLOAT, None)])
    chunked = [
        helper.make_node("Shape", [x], [n("shape")]),  # [F, P]
        _const(n("one"), [1]), _const(n("two"), [2]), _const(n("zero"), [0]), _const(n("chunk"), [chunk]),
        _const(n("minus1"), [-1]),
        helper.make_node("Slice", [n("shape"), n("one"), n("two")], [n("P")]),
        helper.make_node("Slice", [n("shape"), n("zero"), n("one")], [n("F")]),
        helper.make_node("Add", [n("P"), n("chunk")], [n("P_plus")]),
        helper.make_node("Sub", [n("P_plus"), n("one")], [n("P_round")]),
        helper.make_node("Div", [n("P_round"), n("chunk")], [n("blocks")]),  # ceil(P / chunk)
        helper.make_node("Add", [n("P"), n("blocks")], [n("P_plus_n")]),
        helper.make_node("Sub", [n("P_plus_n"), n("one")], [n("P_round_n")]),
        helper.make_node("Div", [n("P_round_n"), n("blocks")], [n("width")]),  # ceil(P / blocks) <= chunk
        helper.make_node("Mul", [n("blocks"), n("width")], [n("padded")]),
        helper.make_node("Sub", [n("padded"), n("P")], [n("extra")]),
        helper.make_node("Concat", [n("zero"), n("zero"), n("zero"), n("extra")], [n("pads")], axis=0),
        helper.make_node("Pad", [x, n("pads")], [n("x_padded")]),  # [F, blocks * width]
        helper.make_node("Concat", [n("F"), n("blocks"), n("width")], [n("x_shape")], axis=0),
        helper.make_node("Reshape", [n("x_padded"), n("x_shape")], [n("x_3d")]),
        helper.make_node("Transpose", [n("x_3d")], [n("x_blocks")], perm=[1, 0, 2]),  # [blocks, F, width]
        helper.make_node("Scan", [n("x_blocks")], [n("y_blocks")], num_scan_inputs=1, body=scan_body),
        helper.make_node("Transpose", [n("y_blocks")], [n("y_3d")], perm=[1, 0, 2]),  # [out, blocks, width]
        helper.make_node("Concat", [n("minus1"), n("padded")], [n("y_shape")], axis=0),
        helper.make_node("Reshape", [n("y_3d"), n("y_shape")], [n("y_padded")]),
        helper.make_node("Slice", [n("y_padded"), n("zero"), n("P"), n("one")], [n("y_then")]),
    ]
    then_graph = helper.make_graph(chunked, n("then"), [],
                                   [helper.make_tensor_value_info(n("y_then"), TensorProto.FLOAT, None)])
    else_graph = helper.make_graph(body_chain(n("whole"), x, n("y_else")), n("else"), [],
                                   [helper.make_tensor_value_info(n("y_else"), TensorProto.FLOAT, None)])
    graph.initializer.extend([numpy_helper.from_array(np.array(chunk, np.int64), n("threshold")),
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


def chunk_pair_mlps(proto: onnx.ModelProto, chunk: int = CHUNK) -> int:
    """Rewrite every pairwise MLP chain of `proto` (see the module docstring); returns how many."""
    chains = find_chains(proto.graph)
    for index, chain in enumerate(chains):
        chunk_chain(proto.graph, chain, index, chunk)
    return len(chains)
