"""Re-export shipped models as faster graphs with the same weights and the same answers (issue 10, part 4).

    python -m pedcast_train.fast_export ../models/si-pvi-conv.onnx            # writes ../models/si-pvi-conv.onnx
    python -m pedcast_train.fast_export ../models/*.onnx --out-dir /tmp/fast  # writes beside, replaces nothing

`training/runs/` (the checkpoints) is not kept, so the weights are read back from each shipped file: the named
initializers are the PyTorch parameters themselves; an anonymous `onnx::MatMul_*` one is the transposed weight of
the nn.Linear whose bias the MatMul's Add adds (or, for a bias-free layer, the only bias-free weight of that
shape); `onnx::PRelu_*` ones are the PReLU weights in the order the module lists them. The model is rebuilt from
the registry under its `pedcast.model` name, loaded (every parameter must be found, with its shape), exported with
the model classes' current (fast) formulation by `export.export`, and the new file is checked against the old one
on the contract test scenes (training/tests/test_contract.py) and the typical and crowded benchmark scenes, with
fixed noise: max |Δpred| must be at most 1e-5 m, or nothing is written. All metadata props of the old file are
copied. The conv family's fast form is its training class itself (interactions.pair_mlp, conv.py); the
sequential family's is an inference form (models/fast.py, `fast_form`), tested against the training classes in
tests/test_fast_export.py.

The input must be a file in its first export (the training form's graph, as every file was before issue 10): the
files this writes fold constants into their weights and cannot be read back by it (re-run it on the old file,
`git show <commit>:models/<name>.onnx`). Since issue 11 every shipped file is exported from its checkpoint
(`training/seed-records/`) by `export.py`, which writes the fast form itself: this module is for files that exist
only as ONNX.
"""
from __future__ import annotations

import argparse
import re
import tempfile
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import numpy_helper

from . import models
from .contract import INPUTS, OUTPUT, ContractModel
from .export import export
from .models.fast import fast_form
from .rawcost import contract_scenes, feeds_for, scene_feeds

TOLERANCE_M = 1e-5
# Far from the origin float32 itself is coarser than that: forecasts reach ~30 m on the contract scenes, where
# neighbouring float32 values are 3.8e-6 m apart, and the old files agree with their own PyTorch modules only to a
# few such steps (si-pvi-conv-vel: 7.6e-6 m on a contract scene). So on the contract and typical scenes each output
# must be within TOLERANCE_M or ULPS float32 steps of the old value, whichever is larger. On the crowded scene (150
# pedestrians, 40 vehicles, forecasts up to ~80 m and sums over 150 neighbours and 40 vehicles) the yardstick is how
# far the old file is from its own PyTorch module there (si-pvi-conv: 3.8e-5 m): the new file must be within twice
# that, or TOLERANCE_M. The printed numbers are the plain max |Δpred| in metres.
ULPS = 8


def initializers(proto: onnx.ModelProto) -> dict[str, np.ndarray]:
    return {t.name: numpy_helper.to_array(t) for t in proto.graph.initializer}


def weights_from_onnx(proto: onnx.ModelProto, model: torch.nn.Module) -> dict[str, torch.Tensor]:
    """The model's state dict read back from an exported file of the same model (see the module docstring)."""
    inits = initializers(proto)
    wanted = dict(model.state_dict())
    found: dict[str, np.ndarray] = {name: inits[name] for name in wanted if name in inits}
    consumers: dict[str, list[onnx.NodeProto]] = {}
    for node in proto.graph.node:
        for i in node.input:
            consumers.setdefault(i, []).append(node)
    unbiased: list[np.ndarray] = []
    for node in proto.graph.node:
        if node.op_type != "MatMul" or node.input[1] not in inits or not node.input[1].startswith("onnx::MatMul_"):
            continue
        w = inits[node.input[1]]
        adds = [c for c in consumers.get(node.output[0], []) if c.op_type == "Add"]
        bias = [i for c in adds for i in c.input if i.endswith(".bias") and i in inits]
        if bias:
            name = bias[0][: -len(".bias")] + ".weight"
            if name in found and not np.array_equal(found[name], w.T):
                raise ValueError(f"{name}: two different MatMul weights")
            found[name] = w.T
        else:
            unbiased.append(w.T)
    for name, t in wanted.items():  # bias-free Linear layers: the only unclaimed weight of that shape
        if name not in found and name.endswith(".weight") and t.dim() == 2:
            match = [w for w in unbiased if tuple(w.shape) == tuple(t.shape)]
            if len(match) == 1:
                found[name] = match[0]
    prelus = sorted((n for n in inits if n.startswith("onnx::PRelu_")), key=lambda n: int(re.sub(r"\D", "", n)))
    prelu_params = [f"{m}.weight" for m, mod in model.named_modules() if isinstance(mod, torch.nn.PReLU)]
    if len(prelus) != len(prelu_params):
        raise ValueError(f"{len(prelus)} PRelu initializers for {len(prelu_params)} PReLU modules")
    for name, init in zip(prelu_params, prelus, strict=True):
        found.setdefault(name, inits[init].reshape(-1))
    missing = [n for n in wanted if n not in found and not n.startswith("discriminator.")]
    if missing:
        raise ValueError(f"weights not found in the file: {missing}")
    out = {}
    for name, t in wanted.items():
        if name not in found:  # social-gan's discriminator is not exported; it keeps its (unused) init
            out[name] = t
            continue
        w = torch.from_numpy(np.array(found[name])).to(t.dtype)
        if tuple(w.shape) != tuple(t.shape):
            w = w.reshape(t.shape) if w.numel() == t.numel() else w
        if tuple(w.shape) != tuple(t.shape):
            raise ValueError(f"{name}: file has {tuple(w.shape)}, the model {tuple(t.shape)}")
        out[name] = w
    return out


def load_shipped(path: Path) -> tuple[ContractModel, dict[str, str]]:
    """The PyTorch model of a shipped file, with its weights, and the file's metadata props."""
    proto = onnx.load(str(path))
    meta = {p.key: p.value for p in proto.metadata_props}
    model = models.build(meta["pedcast.model"])
    model.load_state_dict(weights_from_onnx(proto, model))
    model.eval()
    return model, meta


def differences(old: Path, new: Path, model: ContractModel) -> tuple[float, float, float, bool]:
    """Max |pred_new - pred_old| in metres over the contract scenes and the typical scene, and on the crowded
    scene (fixed noise); max |pred_old - PyTorch| on the crowded scene; and whether all are within the bounds."""
    sessions = [ort.InferenceSession(str(p), providers=["CPUExecutionProvider"]) for p in (old, new)]
    k = int(sessions[0].get_inputs()[INPUTS.index("noise")].shape[-1])
    worst, ok = 0.0, True
    for f in contract_scenes(k) + [scene_feeds("typical", k)]:
        a, b = (s.run([OUTPUT], feeds_for(s, f))[0] for s in sessions)
        if a.shape != b.shape:
            raise AssertionError(f"{new}: pred shape {b.shape} != {a.shape}")
        diff = np.abs(a - b)
        ok = ok and bool((diff <= np.maximum(TOLERANCE_M, ULPS * np.spacing(np.abs(a)))).all())
        worst = max(worst, float(diff.max()))
    f = scene_feeds("crowded", k)
    a, b = (s.run([OUTPUT], feeds_for(s, f))[0] for s in sessions)
    with torch.no_grad():
        ref = model(*(torch.from_numpy(f[name]) for name in INPUTS)).numpy()
    crowded, yardstick = float(np.abs(a - b).max()), float(np.abs(a - ref).max())
    ok = ok and crowded <= max(TOLERANCE_M, 2 * yardstick)
    return worst, crowded, yardstick, ok


def fast_export(old: Path, out: Path) -> tuple[float, float, float]:
    """Re-export `old` as `out` (may be the same path); returns max |Δpred| on the contract and typical scenes
    and on the crowded scene; raises (writing nothing) above the bounds."""
    model, meta = load_shipped(old)
    if model.uses_plans:  # contract v1.3 files are exported from their checkpoints, in the fast form already
        raise ValueError(f"{old} reads plans (contract v1.3): export it from its checkpoint with export.py")
    old_proto = onnx.load(str(old))
    with tempfile.TemporaryDirectory() as tmp:
        new = Path(tmp) / old.name
        export(fast_form(model), new, meta["pedcast.trained_on"])
        proto = onnx.load(str(new))
        del proto.metadata_props[:]
        for p in old_proto.metadata_props:  # all of them, in their order, whatever export wrote
            proto.metadata_props.add(key=p.key, value=p.value)
        onnx.checker.check_model(proto)
        onnx.save(proto, str(new))
        worst, crowded, yardstick, ok = differences(old, new, model)
        if not ok:
            raise AssertionError(f"{old}: the re-exported graph differs by up to {worst:.3g} m (crowded scene: "
                                 f"{crowded:.3g} m, old file vs PyTorch there {yardstick:.3g} m): beyond the bounds")
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(new.read_bytes())
    return worst, crowded, yardstick


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", type=Path)
    p.add_argument("--out-dir", type=Path, help="write here instead of replacing the files")
    args = p.parse_args(argv)
    for f in args.files:
        out = args.out_dir / f.name if args.out_dir else f
        worst, crowded, yardstick = fast_export(f, out)
        print(f"{f} -> {out}: max |Δpred| {worst:.2e} m (contract + typical scenes), {crowded:.2e} m (crowded; "
              f"old file vs PyTorch there: {yardstick:.2e} m), {out.stat().st_size} bytes", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
