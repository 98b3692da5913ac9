"""Export a model to ONNX under contract v1, with its metadata, and check parity with PyTorch.

    python -m pedcast_train.export --model linear --out ../models/linear.onnx
    python -m pedcast_train.export --checkpoint runs/dut/si-pvi-conv/best.pt --out ../models/si-pvi-conv.onnx

The training record (`run.json` beside the checkpoint) is copied to `<out>.run.json`, where the model card
generator (`pedcast_train.report`) finds the command, epochs and wall time.
"""
from __future__ import annotations

import argparse
import json
import shutil
import warnings
from pathlib import Path

import onnx
import torch

from . import models, temperatures
from .checkpoint import load_checkpoint
from .chunking import chunk_pair_mlps
from .contract import (
    DYNAMIC_AXES,
    NEIGHBOUR_DYNAMIC_AXES,
    OUTPUT,
    PLAN_DYNAMIC_AXES,
    PRED_LEN,
    ContractModel,
    example_inputs,
    example_plans,
    inputs_of,
    metadata,
    tie,
)
from .interactions import example_neighbours, given_neighbours
from .models.fast import fast_form
from .parity import check_parity

OPSET = 17
# the TorchScript exporter handles these small graphs with dynamic axes reliably; its deprecation is noted
warnings.filterwarnings("ignore", message="You are using the legacy TorchScript-based ONNX export")


def export(model: ContractModel, out: Path, trained_on: str, blocks: bool = True) -> None:
    """`model` as a contract v1 file at `out`, its pairwise MLPs run in column blocks in large scenes (chunking.py)
    unless `blocks` is false."""
    model.eval()
    out.parent.mkdir(parents=True, exist_ok=True)
    args = example_inputs(k=model.noise_dim)
    names, axes = list(inputs_of(model)), DYNAMIC_AXES
    if model.uses_plans:  # contract v1.3: the plans after the five
        args, axes = args + example_plans(args[2], args[3]), axes | PLAN_DYNAMIC_AXES
    graph: torch.nn.Module = model
    if model.neighbour_input:  # contract v1.3: the neighbours last
        args, axes = args + example_neighbours(model, args), axes | NEIGHBOUR_DYNAMIC_AXES
        graph = GivenNeighbours(model)
    torch.onnx.export(graph, args, str(out), input_names=names, output_names=[OUTPUT],
                      dynamic_axes=axes, opset_version=OPSET, dynamo=False)
    proto = onnx.load(str(out))
    present = [i.name for i in proto.graph.input]
    if present != names:
        raise RuntimeError(f"{out}: graph inputs are {present}, the contract needs {names}: tie every "
                           f"input into the graph (contract.tie)")
    pin_output_shape(proto)
    if blocks:
        chunk_pair_mlps(proto)
    del proto.metadata_props[:]
    for key, value in metadata(model, trained_on).items():
        proto.metadata_props.add(key=key, value=value)
    if model.name in models.USE_FOR:
        proto.metadata_props.add(key="pedcast.use_for", value=models.USE_FOR[model.name])
    if model.name in temperatures.load():
        temperatures.set_calibration(proto, temperatures.load()[model.name])
    proto.producer_name = "pedcast-training"
    onnx.checker.check_model(proto)
    onnx.save(proto, str(out))


class GivenNeighbours(torch.nn.Module):
    """A model whose selections read the last two inputs (interactions.given_neighbours): the graph of a file with
    `pedcast.neighbour_input`."""

    def __init__(self, model: ContractModel):
        super().__init__()
        self.model = model

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        *rest, ped_neighbours, veh_neighbours = inputs
        with given_neighbours(ped_neighbours, veh_neighbours):
            pred = self.model(*rest)
        return pred + tie(ped_neighbours.to(pred.dtype)) + tie(veh_neighbours.to(pred.dtype))


def pin_output_shape(proto: onnx.ModelProto) -> None:
    """`pred`'s step and coordinate axes as the static 12 and 2 of the contract: the exporter can leave them as
    symbols (`Addpred_dim_3`) when the last op is an Add of two dynamic shapes."""
    dims = next(o for o in proto.graph.output if o.name == OUTPUT).type.tensor_type.shape.dim
    for axis, size in ((3, PRED_LEN), (4, 2)):
        dims[axis].Clear()
        dims[axis].dim_value = size


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--model", help="an untrained model by name (only `linear` makes sense)")
    src.add_argument("--checkpoint", type=Path)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--name", help="file stem and pedcast.model (default: the model's name)")
    p.add_argument("--trained-on", help="pedcast.trained_on (default: from the run record, or 'none')")
    p.add_argument("--no-blocks", action="store_true",
                   help="the pairwise MLPs whole in every scene (chunking.py: in blocks in large scenes)")
    args = p.parse_args(argv)

    record = None
    if args.checkpoint:
        model = load_checkpoint(args.checkpoint)[0]
        # A run directory's run.json, or the record kept beside a checkpoint (seed-records/MODEL-seedS.run.json).
        beside = (args.checkpoint.with_suffix(".run.json"), args.checkpoint.parent / "run.json")
        run = next((r for r in beside if r.exists()), None)
        record = json.loads(run.read_text()) if run else None
    else:
        model = models.build(args.model)
    if args.name:
        model.name = args.name
    default = f"{record['data'].replace('/', '-')}-{record.get('train_part', 'train')}" if record else "none"
    trained_on = args.trained_on or default
    # The graph shipped is the inference form (models/fast.py; the model itself for most families), held to the
    # training model by the parity check, so that a file exported from a checkpoint is the file shipped.
    export(fast_form(model), args.out, trained_on, blocks=not args.no_blocks)
    worst = check_parity(model, args.out)
    if record is not None:
        shutil.copyfile(run, args.out.with_suffix(".run.json"))
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes), ONNX vs PyTorch max |diff| {worst:.2e} m")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
