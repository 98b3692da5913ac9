"""The modes' temperatures (`pedcast.mode_temperature`, issue 26): the service answers a mode's probability as the
samples' share to the power 1/T, normalized. T is fitted per model on DUT select (`scripts/modes_report.py --fit`,
lowest log loss of the mode that ends closest), kept in mode_temperatures.json beside this file, written into every
export (export.py) and, for the shipped files, in place:

    python -m pedcast_train.temperatures --models ../models
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import onnx

FILE = Path(__file__).with_name("mode_temperatures.json")
KEY = "pedcast.mode_temperature"


def load() -> dict[str, float]:
    """The fitted temperatures by model name; none before a fit."""
    return json.loads(FILE.read_text()) if FILE.exists() else {}


def set_temperature(proto: onnx.ModelProto, temperature: float) -> None:
    """`temperature` as the file's `pedcast.mode_temperature`, replacing any it had."""
    kept = [(p.key, p.value) for p in proto.metadata_props if p.key != KEY]
    del proto.metadata_props[:]
    for key, value in kept:
        proto.metadata_props.add(key=key, value=value)
    proto.metadata_props.add(key=KEY, value=f"{temperature:g}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", type=Path, required=True, help="the folder of contract files to update in place")
    args = p.parse_args(argv)
    temperatures = load()
    for path in sorted(args.models.glob("*.onnx")):
        if path.stem not in temperatures:
            continue
        proto = onnx.load(str(path))
        set_temperature(proto, temperatures[path.stem])
        onnx.save(proto, str(path))
        print(f"{path.name}: {KEY} = {temperatures[path.stem]:g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
