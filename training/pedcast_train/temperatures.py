"""The modes' calibration (issue 26): the service answers a mode's probability as the softmax over a pedestrian's
modes of ln(share) / T + w * ln(1 + d), share the samples' share of the mode and d the distance in metres from its
endpoint to that of the mode of the largest share (src/modes.rs, `calibrated`). T (`pedcast.mode_temperature`) and
w (`pedcast.mode_distance_weight`) are fitted per model on DUT select (`scripts/modes_report.py --fit`, the grid
point of lowest log loss of the mode that ends closest), kept in mode_calibration.json beside this file, written
into every export (export.py) and, for the shipped files, in place:

    python -m pedcast_train.temperatures --models ../models
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import onnx

FILE = Path(__file__).with_name("mode_calibration.json")
KEY = "pedcast.mode_temperature"
DISTANCE_KEY = "pedcast.mode_distance_weight"


def load() -> dict[str, dict[str, float]]:
    """The fitted calibrations by model name, each {"temperature": T, "distance_weight": w}; none before a fit."""
    return json.loads(FILE.read_text()) if FILE.exists() else {}


def set_meta(proto: onnx.ModelProto, key: str, value: float) -> None:
    """`value` as the file's `key`, replacing any it had."""
    kept = [(p.key, p.value) for p in proto.metadata_props if p.key != key]
    del proto.metadata_props[:]
    for k, v in kept:
        proto.metadata_props.add(key=k, value=v)
    proto.metadata_props.add(key=key, value=f"{value:g}")


def set_temperature(proto: onnx.ModelProto, temperature: float) -> None:
    set_meta(proto, KEY, temperature)


def set_calibration(proto: onnx.ModelProto, calibration: dict[str, float]) -> None:
    """Both keys of a fitted calibration."""
    set_meta(proto, KEY, calibration["temperature"])
    set_meta(proto, DISTANCE_KEY, calibration["distance_weight"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", type=Path, required=True, help="the folder of contract files to update in place")
    args = p.parse_args(argv)
    fitted = load()
    for path in sorted(args.models.glob("*.onnx")):
        if path.stem not in fitted:
            continue
        proto = onnx.load(str(path))
        set_calibration(proto, fitted[path.stem])
        onnx.save(proto, str(path))
        c = fitted[path.stem]
        print(f"{path.name}: {KEY} = {c['temperature']:g}, {DISTANCE_KEY} = {c['distance_weight']:g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
