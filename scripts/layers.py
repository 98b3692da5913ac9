#!/usr/bin/env python3
"""The layer check: imports run one way, top to bottom, and nothing imports in a circle.

    python3 scripts/layers.py                # check src/ and training/ against the layers and docs/architecture.md's table
    python3 scripts/layers.py --readme       # print the layers table of docs/architecture.md (what the check compares)
    python3 scripts/layers.py --root DIR     # check another checkout (tests/it/layers.rs: a copy with a cycle)

Each tree's modules are nodes: a Rust file (`src/predict/schedule.rs` is `predict::schedule`, a `mod.rs` its
folder), a Python module of `training/pedcast_train` or of the client `clients/python/src/pedcast_client` (checked
for cycles only; its `__init__` is the node `pedcast_client`, and `pedcast_client.x` imports count as `.x`).
An edge is any path into another module of the same tree:
`crate::a::b` (in `use` trees too, braces and all), `super::x`, `pedcast::a` (the binary), `from .a import b`,
`from . import a` (also inside functions and under `if TYPE_CHECKING:`: a type-only import back is a circle too).
A module's top-level unit is its first segment (`predict`).

It fails on:
- a cycle among modules (files), within a unit too: `http/mod.rs` using `http/v2.rs` which uses `http/mod.rs`;
- an edge from a unit to a unit in a higher layer, or to another unit of its own layer (units side by side do not
  know each other), unless the layer is a `shared` one (the vocabulary at the bottom);
- a unit that no layer lists (a new module must be placed), or a layers table in docs/architecture.md that is not
  the one printed here.

Standard library only: it runs before anything is installed.
"""

from __future__ import annotations

import ast
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# (layer, units, what it owns), top to bottom. `shared`: its units may import each other (acyclically).
RUST_LAYERS: list[tuple[str, list[str], str, bool]] = [
    ("commands", ["main", "cli", "config", "app", "eval", "probe"], "the `pedcast` commands, their flags, and `app::serve`, which composes a server (the seam `main` and the tests use)", True),
    ("adapters", ["http", "grpc"], "REST (axum) and gRPC (tonic), each with its Open Inference Protocol routes: translation only", False),
    ("serving", ["serve"], "what both transports share: connections and their rules, TLS, API keys, bodies received under one budget, the drain, reload, telemetry, the request metrics", False),
    ("wire", ["wire"], "the core's types as each transport spells them: JSON (the answer writer, the lenient scene readers, the error envelope, the batch body), protobuf both ways, the Open Inference Protocol's metadata; the only layer below the adapters that knows serde_json, tonic or prost", False),
    ("core", ["predict"], "the transport-independent core: the Predictor API, the admission of requests and every other gate (`schedule`), batching, inference and assembly, raw tensors", False),
    ("engine", ["engine"], "the Engine trait, the model registry and ONNX Runtime (sessions, loading, the contract check, deadlines, the heap)", False),
    ("vocabulary", ["synth", "validate", "sampling", "modes", "joint", "conflicts", "scene", "error", "contract", "metrics"], "the core's types and rules: scenes, validation (every rule on a request), errors, the contract, modes and Gaussians of samples, conflicts with vehicles' futures, metric names", True),
]

# The encodings' crates, which only the wire and the layers above it may name (serde's derives are not an
# encoding: the core derives them freely).
WIRE_CRATES = ("serde_json", "tonic", "prost")
# Below the wire, the places that may still name one, and why: reading the project's own files is not a wire.
WIRE_ALLOWED = {
    ("engine::batching", "serde_json"): "reads models/batching.json, the project's own file",
    ("engine::checks", "serde_json"): "reads models/checks.json, the project's own file",
    ("engine::contract_check", "serde_json"): "reads the metadata pedcast.conflict_calibration, the project's own JSON",
}

PY_LAYERS: list[tuple[str, list[str], str, bool]] = [
    ("commands", ["seeds", "folds", "report", "threads", "fast_export", "neighbourhood", "plan_modes", "conflict_calibration", "ellipse_scales"], "runs over seeds and folds, the report, measurements, the conflicts' calibration and the ellipses' scales", True),
    ("pipeline", ["train", "export", "temperatures", "evaluate", "parity", "chunking", "rawcost", "checkpoint"], "training, export to ONNX, evaluation, parity", True),
    ("models", ["models"], "one module per model family, and their inference forms", True),
    ("foundations", ["data", "contract", "metrics", "modes", "geometry", "interactions", "neighbour_input"], "the data and its windows, the contract, metrics, geometry, the neighbours a file is given", True),
]


def rust_modules(src: Path) -> dict[str, Path]:
    mods: dict[str, Path] = {}
    for path in sorted(src.rglob("*.rs")):
        rel = path.relative_to(src).with_suffix("")
        parts = list(rel.parts)
        if parts == ["lib"]:
            continue
        if parts[-1] == "mod":
            parts = parts[:-1]
        mods["::".join(parts)] = path
    return mods


TESTS = re.compile(r"^#\[cfg\(test\)\]\s*(?:pub(?:\(crate\))?\s+)?mod\s+\w+\s*\{", re.MULTILINE)


def without_tests(text: str) -> str:
    """The file before its inline test module (the last item of a file, by this project's habit)."""
    m = TESTS.search(text)
    return text[: m.start()] if m else text


MAX_CODE_LINES = 450


def oversized(src: Path, root: Path) -> list[str]:
    out = []
    for path in sorted(src.rglob("*.rs")):
        n = len(without_tests(path.read_text()).splitlines())
        if n > MAX_CODE_LINES:
            out.append(f"src: {path.relative_to(root)} has {n} lines of code, over {MAX_CODE_LINES} (inline tests not counted): split it by job")
    return out


def strip_rust(text: str) -> str:
    """Comments and string literals out, so that a path in a doc comment or a message is not an import."""
    text = re.sub(r"//[^\n]*", "", text)
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.DOTALL)
    text = re.sub(r'r#*"(?:.|\n)*?"#*', '""', text)
    return re.sub(r'"(?:\\.|[^"\\])*"', '""', text)


def use_paths(tree: str, prefix: list[str]) -> list[list[str]]:
    """`a::{b, c::{d, e}}` → [a::b, a::c::d, a::c::e]."""
    tree = tree.strip()
    out: list[list[str]] = []
    depth, start, items = 0, 0, []
    brace = tree.find("{")
    if brace < 0:
        path = [p.strip() for p in tree.split(" as ")[0].split("::") if p.strip()]
        return [prefix + path]
    head = [p.strip() for p in tree[:brace].split("::") if p.strip()]
    inner = tree[brace + 1 : tree.rfind("}")]
    for i, ch in enumerate(inner):
        if ch == "{":
            depth += 1
        elif ch == "}":
            depth -= 1
        elif ch == "," and depth == 0:
            items.append(inner[start:i])
            start = i + 1
    items.append(inner[start:])
    for item in items:
        if item.strip():
            out.extend(use_paths(item, prefix + head))
    return out


def rust_edges(mods: dict[str, Path], src: Path) -> dict[str, set[str]]:
    names = set(mods)
    edges: dict[str, set[str]] = {m: set() for m in mods}

    def resolve(segments: list[str]) -> str | None:
        for n in range(len(segments), 0, -1):
            cand = "::".join(segments[:n])
            if cand in names:
                return cand
        return None

    for mod, path in mods.items():
        text = strip_rust(without_tests(path.read_text()))
        # `super` is the parent module, for `a/mod.rs` and `a.rs` alike (the module `a`).
        here = mod.split("::")
        parent = here[:-1]
        paths: list[list[str]] = []
        for m in re.finditer(r"\buse\s+([^;]+);", text):
            paths.extend(use_paths(m.group(1), []))
        for m in re.finditer(r"\b(crate|super|pedcast)((?:::[A-Za-z_][A-Za-z0-9_]*)+)", text):
            paths.append([m.group(1)] + [p for p in m.group(2).split("::") if p])
        for m in re.finditer(r"(?<![:\w])([a-z_][a-z0-9_]*)((?:::[A-Za-z_][A-Za-z0-9_]*)+)", text):
            paths.append([m.group(1)] + [p for p in m.group(2).split("::") if p])
        for p in paths:
            if not p:
                continue
            if p[0] in ("crate", "pedcast"):
                target = resolve(p[1:])
            elif p[0] == "super":
                base = list(parent)
                rest = p[1:]
                while rest and rest[0] == "super":
                    base, rest = base[:-1], rest[1:]
                target = resolve(base + rest)
            elif p[0] == "self":
                target = resolve(here + p[1:])
            elif "::".join(here + p[:1]) in names:
                # `use child::X` and `child::f()`: a path relative to this module, into a child of it.
                target = resolve(here + p)
            else:
                continue
            # A parent using its child is an edge too (`mod child;` itself is not): with the child's `super::` back
            # up, the two are a circle, as two files side by side would be.
            if target and target != mod:
                edges[mod].add(target)
    return edges


def py_edges(pkg: Path, name: str | None = None) -> dict[str, set[str]]:
    """With `name` (the package's import name), the package's own `__init__` is a module named `name` (a module
    doing `from . import Client` imports it), and `from name.a import b` / `import name.a` are edges like `.a`."""
    mods: dict[str, Path] = {}
    for path in sorted(pkg.rglob("*.py")):
        rel = path.relative_to(pkg).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if parts:
            mods[".".join(parts)] = path
        elif name:
            mods[name] = path
    edges: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        is_pkg = path.name == "__init__.py"
        here = [] if mod == name else mod.split(".") if is_pkg else mod.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if name and isinstance(node, ast.Import):
                targets.extend(a.name.split(".")[1:] for a in node.names if a.name.split(".")[0] == name)
            elif name and isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] == name:
                inner = (node.module or "").split(".")[1:]
                targets.extend([inner] if inner else [])
                targets.extend(inner + [a.name] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level > 0:
                base = here[: len(here) - (node.level - 1)] if node.level > 1 else here
                if node.module:
                    targets.append(base + node.module.split("."))
                else:
                    targets.extend(base + [a.name] for a in node.names)
                if node.module:
                    targets.extend(base + node.module.split(".") + [a.name] for a in node.names)
            for t in targets:
                for n in range(len(t), -1, -1):
                    cand = ".".join(t[:n]) if n else name
                    if cand in mods:
                        if cand != mod:
                            edges[mod].add(cand)
                        break
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component of more than one module (Tarjan), as a sorted list."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in sorted(edges):
        if v not in index:
            visit(v)
    return found


def check_layers(tree: str, edges: dict[str, set[str]], layers, sep: str) -> list[str]:
    problems: list[str] = []
    rank: dict[str, int] = {}
    shared: dict[int, bool] = {}
    for i, (_, units, _, is_shared) in enumerate(layers):
        shared[i] = is_shared
        for u in units:
            rank[u] = i
    unit = lambda m: m.split(sep)[0]
    for m in sorted(edges):
        if unit(m) not in rank:
            problems.append(f"{tree}: module {m} is in no layer: add its unit {unit(m)!r} to scripts/layers.py and docs/architecture.md")
    for m in sorted(edges):
        for t in sorted(edges[m]):
            a, b = unit(m), unit(t)
            if a == b or a not in rank or b not in rank:
                continue
            if rank[b] < rank[a]:
                problems.append(f"{tree}: {m} imports {t}, a higher layer ({layers[rank[b]][0]} above {layers[rank[a]][0]})")
            elif rank[b] == rank[a] and not shared[rank[a]]:
                problems.append(f"{tree}: {m} imports {t}, beside it in the layer {layers[rank[a]][0]}")
    for comp in cycles(edges):
        problems.append(f"{tree}: import cycle among {', '.join(comp)}")
    return problems


def wire_crates_below(mods: dict[str, Path], layers) -> list[str]:
    """A module below the wire that names serde_json, tonic or prost (outside its tests and WIRE_ALLOWED)."""
    names = [n for n, *_ in layers]
    below = {u for layer in layers[names.index("wire") + 1 :] for u in layer[1]}
    out = []
    for mod, path in mods.items():
        if mod.split("::")[0] not in below:
            continue
        text = strip_rust(without_tests(path.read_text()))
        for crate in WIRE_CRATES:
            if re.search(rf"\b{crate}::", text) and (mod, crate) not in WIRE_ALLOWED:
                out.append(f"src: {mod} names {crate}, an encoding: below the wire layer only the core's types and rules live (move it to src/wire/)")
    return out


def readme_table() -> str:
    lines = []
    for tree, layers, fmt in (("src/", RUST_LAYERS, "`{}`"), ("training/pedcast_train/", PY_LAYERS, "`{}`")):
        lines.append(f"| {tree} layer, top to bottom | modules | what it owns |")
        lines.append("|---|---|---|")
        for name, units, owns, is_shared in layers:
            mods = ", ".join(fmt.format(u) for u in units)
            lines.append(f"| {name}{' (may import each other)' if is_shared else ''} | {mods} | {owns} |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


# The Python client's package: no layers of its own, but no import circles (a module importing one that imports it
# back, TYPE_CHECKING imports included).
CLIENT_PKG = "clients/python/src/pedcast_client"

# The page that shows the layers table (the flag kept its name from when the README held it).
ARCHITECTURE = "docs/architecture.md"
BEGIN, END = "<!-- layers:begin (scripts/layers.py --readme) -->", "<!-- layers:end -->"


def main() -> int:
    args = sys.argv[1:]
    if args == ["--readme"]:
        print(readme_table(), end="")
        return 0
    root = Path(args[1]) if args[:1] == ["--root"] and len(args) == 2 else ROOT
    if args and root is ROOT:
        print(__doc__)
        return 2
    src, pkg = root / "src", root / "training" / "pedcast_train"
    problems = check_layers("src", rust_edges(rust_modules(src), src), RUST_LAYERS, "::") + oversized(src, root)
    problems += wire_crates_below(rust_modules(src), RUST_LAYERS)
    problems += check_layers("training", py_edges(pkg), PY_LAYERS, ".")
    client = root / CLIENT_PKG
    if not (client / "__init__.py").is_file():
        problems.append(f"clients/python: no package at {CLIENT_PKG}")
    problems += [f"clients/python: import cycle among {', '.join(comp)}" for comp in cycles(py_edges(client, "pedcast_client"))]
    page = (root / ARCHITECTURE).read_text()
    if BEGIN not in page or END not in page:
        problems.append(f"{ARCHITECTURE}: no layers table between {BEGIN} and {END}")
    elif page.split(BEGIN, 1)[1].split(END, 1)[0].strip() != readme_table().strip():
        problems.append(f"{ARCHITECTURE}: the layers table differs from scripts/layers.py: paste `python3 scripts/layers.py --readme` in")
    for p in problems:
        print(p)
    if problems:
        print(f"layer check: {len(problems)} problem(s)")
        return 1
    print("layer check: imports run one way in src/ and training/, no cycles (nor in clients/python)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
