#!/usr/bin/env python3
"""Mean displacement of the forecast means at +4.8 s over a scene's pedestrians, per model: a quick sanity check
that a model follows the pedestrians' headings (docs/models.md, "Models and training").

    python3 scripts/mean-drift.py SCENE.json MODEL [MODEL ...] [--bin target/release/pedcast] [--seed 1]
"""

import argparse
import json
import statistics
import subprocess
import sys


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("scene")
    ap.add_argument("models", nargs="+")
    ap.add_argument("--bin", default="target/release/pedcast")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    scene = json.load(open(a.scene))
    last = {}
    for frame in scene["frames"]:
        for agent in frame["agents"]:
            if agent["type"] == "pedestrian":
                last[json.dumps(agent["id"])] = (agent["x"], agent["y"])
    for model in a.models:
        out = subprocess.run([a.bin, "predict", a.scene, "--model", model, "--seed", str(a.seed)], capture_output=True, text=True, check=True)
        forecast = json.loads(out.stdout)
        dx = [p["mean"][-1][0] - last[json.dumps(p["id"])][0] for p in forecast["pedestrians"]]
        dy = [p["mean"][-1][1] - last[json.dumps(p["id"])][1] for p in forecast["pedestrians"]]
        print(f"{model:24s} mean dx {statistics.mean(dx):+.2f} m, dy {statistics.mean(dy):+.2f} m at +4.8 s over {len(dx)} pedestrians")
    return 0


if __name__ == "__main__":
    sys.exit(main())
