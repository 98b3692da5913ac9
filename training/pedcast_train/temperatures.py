"""The modes' calibration (issue 26): the service answers a mode's probability as the softmax over a pedestrian's
modes of ln(share) / T + w * ln(1 + d), share the samples' share of the mode and d the distance in metres from its
endpoint to that of the mode of the largest share (src/modes.rs, `calibrated`). T (`pedcast.mode_temperature`) and
w (`pedcast.mode_distance_weight`) are fitted per model on DUT select (`scripts/modes_report.py --fit`: of the grid
points that raise the log loss of the mode that ends closest on none of select's clips, the one of lowest log loss
over select), kept in mode_calibration.json beside this file, written into every export (export.py) and, for the
shipped files, in place (carrying their entries of models/batching.json over to the new file versions):

    python -m pedcast_train.temperatures --models ../models
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import onnx

FILE = Path(__file__).with_name("mode_calibration.json")
KEY = "pedcast.mode_temperature"
DISTANCE_KEY = "pedcast.mode_distance_weight"


def load() -> dict[str, dict[str, float]]:
    """The fitted calibrations by model name, each {"temperature": T, "distance_weight": w}; none before a fit."""
    return json.loads(FILE.read_text()) if FILE.exists() else {}


def set_meta(proto: onnx.ModelProto, key: str, value: float | str) -> None:
    """`value` as the file's `key` (a number as its shortest text), in place of any it had, so that writing the
    value a file has leaves its bytes, and so its version, as they were."""
    text = value if isinstance(value, str) else f"{value:g}"
    kept = [p for p in proto.metadata_props if p.key == key]
    for extra in kept[1:]:
        proto.metadata_props.remove(extra)
    if kept:
        kept[0].value = text
    else:
        proto.metadata_props.add(key=key, value=text)


def set_temperature(proto: onnx.ModelProto, temperature: float) -> None:
    set_meta(proto, KEY, temperature)


def set_calibration(proto: onnx.ModelProto, calibration: dict[str, float]) -> None:
    """Both keys of a fitted calibration."""
    set_meta(proto, KEY, calibration["temperature"])
    set_meta(proto, DISTANCE_KEY, calibration["distance_weight"])


def version_of(data: bytes) -> str:
    """A file's version as the service names it: the first 12 hex digits of its sha256 (src/engine/onnx.rs)."""
    return hashlib.sha256(data).hexdigest()[:12]


def carry_batching_entries(batching: Path, name: str, old: str, new: str) -> int:
    """The batching table's entries for `name` at file version `old` (models/batching.json, one table per kind of
    CPU), moved to `new`: a calibration changes the file's metadata only, not the graph that ONNX Runtime runs and
    that the table's measurement is of, so an entry measured on the old file holds for the new one. Returns how many
    entries moved."""
    if not batching.exists() or old == new:
        return 0
    doc = json.loads(batching.read_text())
    tables = doc["tables"] if "tables" in doc else [doc]
    moved = 0
    for table in tables:
        entry = table.get("models", {}).get(name)
        if entry and entry.get("version") == old:
            entry["version"] = new
            moved += 1
    if moved:
        batching.write_text(json.dumps(doc, indent=2) + "\n")
    return moved


def write_metadata(models: Path, values: dict[str, dict[str, float | str]]) -> dict[str, int]:
    """Each `values[name]` (metadata key -> value) into the file `models/name.onnx`, where there is one, in place,
    the batching table's entries carried over (the graph is untouched); returns, per file written, how many entries
    moved."""
    moved = {}
    for path in sorted(models.glob("*.onnx")):
        if path.stem not in values:
            continue
        before = version_of(path.read_bytes())
        proto = onnx.load(str(path))
        graph = proto.graph.SerializeToString(deterministic=True)
        for key, value in values[path.stem].items():
            set_meta(proto, key, value)
        assert proto.graph.SerializeToString(deterministic=True) == graph, "a calibration changes the metadata only"
        onnx.save(proto, str(path))
        moved[path.stem] = carry_batching_entries(models / "batching.json", path.stem, before,
                                                  version_of(path.read_bytes()))
    return moved


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", type=Path, required=True, help="the folder of contract files to update in place")
    args = p.parse_args(argv)
    fitted = load()
    values = {name: {KEY: c["temperature"], DISTANCE_KEY: c["distance_weight"]} for name, c in fitted.items()}
    for name, moved in write_metadata(args.models, values).items():
        c = fitted[name]
        said = f"{name}.onnx: {KEY} = {c['temperature']:g}, {DISTANCE_KEY} = {c['distance_weight']:g}"
        print(f"{said} ({moved} batching entries carried over)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
